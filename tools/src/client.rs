//! The hand as the CLI talks to it: dictionary entries read and written by SDO, with every
//! failure in words.

use anyhow::{anyhow, bail, Context};
use myohand_device::CanFrame;
use myohand_gateway::sdo_client::{SdoClient, SdoError, Step};
use myohand_od::{DataType, EntryRef};

use crate::link::Link;

/// A value read from the hand.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Int(i64),
    Text(String),
}

impl Value {
    pub fn json(&self) -> serde_json::Value {
        match self {
            Value::Int(v) => (*v).into(),
            Value::Text(t) => t.clone().into(),
        }
    }
}

pub struct Client {
    pub link: Box<dyn Link>,
    pub node: u8,
    sdo: SdoClient,
}

impl Client {
    pub fn new(link: Box<dyn Link>, node: u8) -> Client {
        Client { link, node, sdo: SdoClient::new(node) }
    }

    /// Points the client at another node of the same link (its SDO channel and id).
    pub fn retarget(&mut self, node: u8) {
        let timeout = self.sdo.timeout_ms;
        self.node = node;
        self.sdo = SdoClient::new(node);
        self.sdo.timeout_ms = timeout;
    }

    pub fn timeout_ms(&self) -> u64 {
        self.sdo.timeout_ms
    }

    pub fn set_timeout_ms(&mut self, ms: u64) {
        self.sdo.timeout_ms = ms;
    }

    fn run(&mut self, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
        self.link.send(CanFrame::full(self.sdo.request_id(), first));
        loop {
            for (_, f) in self.link.wait(1) {
                if f.id() != self.sdo.response_id() {
                    continue;
                }
                match self.sdo.handle_response(self.link.now_us(), f.data()) {
                    Step::Send(next) => self.link.send(CanFrame::full(self.sdo.request_id(), next)),
                    Step::Done(r, abort) => {
                        if let Some(a) = abort {
                            self.link.send(CanFrame::full(self.sdo.request_id(), a));
                        }
                        return r;
                    }
                    Step::Ignore => {}
                }
            }
            if let Some(Step::Done(r, abort)) = self.sdo.handle_timeout(self.link.now_us()) {
                if let Some(a) = abort {
                    self.link.send(CanFrame::full(self.sdo.request_id(), a));
                }
                return r;
            }
        }
    }

    pub fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let f = self.sdo.upload(self.link.now_us(), index, sub);
        self.run(f)
    }

    pub fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        let f = self.sdo.download(self.link.now_us(), index, sub, data);
        self.run(f).map(|_| ())
    }

    /// Reads an entry and decodes it by its type.
    pub fn read(&mut self, e: &EntryRef) -> anyhow::Result<Value> {
        let bytes = self.upload(e.index(), e.subindex()).map_err(|err| explain(e, err))?;
        Ok(decode(e.sub.data_type, &bytes))
    }

    /// Writes a raw value (already checked against the entry's limits).
    pub fn write(&mut self, e: &EntryRef, raw: i64) -> anyhow::Result<()> {
        let n = e.sub.data_type.size_bytes().ok_or_else(|| anyhow!("{} is text", cli(e)))?;
        let bytes = (raw as u32).to_le_bytes();
        self.download(e.index(), e.subindex(), &bytes[..n]).map_err(|err| explain(e, err))
    }

    pub fn write_text(&mut self, e: &EntryRef, text: &str) -> anyhow::Result<()> {
        self.download(e.index(), e.subindex(), text.as_bytes()).map_err(|err| explain(e, err))
    }

    /// Enters the access key (0x2F00:1).
    pub fn unlock(&mut self, key: u32) -> anyhow::Result<()> {
        match self.download(0x2F00, 1, &key.to_le_bytes()) {
            Ok(()) => Ok(()),
            Err(SdoError::Aborted(c)) if c.0 == 0x0800_0020 => {
                bail!("the hand refused the access key (wrong key; attempts are counted)")
            }
            Err(e) => Err(e).context("unlocking"),
        }
    }

    /// Lets time pass on the link (simulated or real).
    pub fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        self.link.wait(ms)
    }
}

pub fn cli(e: &EntryRef) -> String {
    let mut buf = [0u8; 64];
    e.cli_name(&mut buf).to_string()
}

fn explain(e: &EntryRef, err: SdoError) -> anyhow::Error {
    anyhow!("{} (0x{:04X}:{}): {err}", cli(e), e.index(), e.subindex())
}

pub fn decode(t: DataType, bytes: &[u8]) -> Value {
    match t {
        DataType::VisibleString => Value::Text(String::from_utf8_lossy(bytes).trim_end_matches('\0').to_string()),
        _ => {
            let mut b = [0u8; 4];
            let n = bytes.len().min(4);
            b[..n].copy_from_slice(&bytes[..n]);
            Value::Int(t.from_raw_u32(u32::from_le_bytes(b)))
        }
    }
}
