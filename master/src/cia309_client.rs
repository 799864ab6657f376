//! A blocking client of the CiA 309-3 ASCII gateway (this crate's `myohand-gateway`, or
//! CANopenLinux's `canopend`): SDO reads and writes typed by the dictionary, NMT commands.
//! The CLI's `--gateway HOST:PORT` runs on it.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use myohand_od::DataType;
use myohand_wire::AbortCode;

use crate::sdo_client::SdoError;

/// Why the gateway could not be used.
#[derive(Debug, thiserror::Error)]
pub enum AsciiError {
    #[error("cannot reach the gateway at {addr}: {err} (is `myohand-gateway` running there?)")]
    Connect { addr: String, err: std::io::Error },
    #[error("the gateway refused the request: {0}")]
    Refused(String),
    #[error("the gateway's connection failed: {0}")]
    Io(#[from] std::io::Error),
}

/// A session with the gateway.
pub struct AsciiClient {
    stream: TcpStream,
    reader: BufReader<TcpStream>,
    seq: u32,
    /// The node SDO transfers go to.
    pub node: u8,
    timeout_ms: u64,
    addr: String,
    token: Option<String>,
}

/// The dictionary type of an entry, for the request's type field: the hand's own, else by
/// the data's size (`u32` for reads of unknown entries).
fn type_of(index: u16, sub: u8, len: Option<usize>) -> DataType {
    if let Ok(e) = myohand_od::entry(index, sub) {
        return e.sub.data_type;
    }
    match len {
        Some(1) => DataType::Unsigned8,
        Some(2) => DataType::Unsigned16,
        Some(4) | None => DataType::Unsigned32,
        Some(_) => DataType::VisibleString,
    }
}

impl AsciiClient {
    /// Connects; with a token, authenticates first (`auth TOKEN`).
    pub fn connect(addr: &str, node: u8, token: Option<&str>) -> Result<AsciiClient, AsciiError> {
        let stream = TcpStream::connect(addr).map_err(|err| AsciiError::Connect { addr: addr.into(), err })?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(Duration::from_secs(10)))?;
        let reader = BufReader::new(stream.try_clone()?);
        let mut c = AsciiClient {
            stream,
            reader,
            seq: 0,
            node,
            timeout_ms: 1000,
            addr: addr.into(),
            token: token.map(str::to_string),
        };
        if let Some(t) = token {
            let a = c.request(&format!("auth {t}"))?;
            if a != "OK" {
                return Err(AsciiError::Refused(format!("the token was not accepted ({a})")));
            }
        }
        Ok(c)
    }

    /// Another session with the same gateway, token and SDO timeout (transfers to different
    /// nodes run in parallel in the gateway, one per session at a time).
    pub fn fork(&self) -> Result<AsciiClient, AsciiError> {
        let mut c = AsciiClient::connect(&self.addr, self.node, self.token.as_deref())?;
        if self.timeout_ms != 1000 {
            c.set_sdo_timeout(self.timeout_ms)?;
        }
        Ok(c)
    }

    /// The nodes the gateway has heard and their states (`operational`, `pre-operational`,
    /// `stopped`, `booting`, or `lost` once its heartbeat stopped): its `_nodes` command.
    pub fn nodes(&mut self) -> Result<Vec<(u8, String)>, AsciiError> {
        let a = self.request("_nodes")?;
        if a.starts_with("ERROR") {
            return Err(AsciiError::Refused(a));
        }
        a.split_whitespace()
            .map(|w| {
                let (n, st) = w.split_once(':').ok_or_else(|| AsciiError::Refused(format!("`{w}` in `{a}`")))?;
                let n = n.parse().map_err(|_| AsciiError::Refused(format!("`{w}` in `{a}`")))?;
                Ok((n, st.to_string()))
            })
            .collect()
    }

    /// One request; the answer without its sequence number.
    pub fn request(&mut self, body: &str) -> Result<String, AsciiError> {
        self.seq = self.seq.wrapping_add(1);
        // One write per request: a formatted write would send each piece on its own.
        self.stream.write_all(format!("[{}] {body}\n", self.seq).as_bytes())?;
        let mut line = String::new();
        loop {
            line.clear();
            if self.reader.read_line(&mut line)? == 0 {
                return Err(AsciiError::Io(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    "the gateway closed",
                )));
            }
            let l = line.trim_end_matches(['\r', '\n']);
            // Answers to earlier requests (after a client-side timeout) are skipped; an
            // empty text value comes as `[n] ` (or `[n]`).
            let tag = format!("[{}]", self.seq);
            if l == tag {
                return Ok(String::new());
            }
            if let Some(rest) = l.strip_prefix(&format!("{tag} ")) {
                return Ok(rest.to_string());
            }
            if !l.starts_with('[') {
                return Ok(l.to_string());
            }
        }
    }

    /// The SDO timeout the gateway applies to this session.
    pub fn set_sdo_timeout(&mut self, ms: u64) -> Result<(), AsciiError> {
        let a = self.request(&format!("set sdo_timeout {ms}"))?;
        if a != "OK" {
            return Err(AsciiError::Refused(a));
        }
        self.timeout_ms = ms;
        Ok(())
    }

    pub fn timeout_ms(&self) -> u64 {
        self.timeout_ms
    }

    /// An NMT command (`start`, `stop`, `preop`, `reset node`, `reset comm`).
    pub fn nmt(&mut self, node: u8, command: &str) -> Result<(), AsciiError> {
        let a = self.request(&format!("{node} {command}"))?;
        if a == "OK" {
            Ok(())
        } else {
            Err(AsciiError::Refused(a))
        }
    }

    fn sdo_answer(a: &str) -> Result<&str, SdoError> {
        let Some(err) = a.strip_prefix("ERROR: ") else { return Ok(a) };
        let code = err.split_whitespace().next().unwrap_or("");
        if let Some(hex) = code.strip_prefix("0x") {
            if let Ok(c) = u32::from_str_radix(hex, 16) {
                return Err(SdoError::Aborted(AbortCode(c)));
            }
        }
        Err(match code {
            "103" => SdoError::Timeout(0),
            // The 309-3 text says `auth TOKEN`: a CLI user gives it another way.
            "102" => SdoError::Gateway(format!(
                "{err} (its token: --token or MYOHAND_GATEWAY_TOKEN; a gateway of this user on this machine is found by itself)"
            )),
            _ => SdoError::Gateway(err.to_string()),
        })
    }
}

impl crate::od_client::Sdo for AsciiClient {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let ty = type_of(index, sub, None);
        let a = self
            .request(&format!("{} read 0x{index:04X} {sub} {}", self.node, ty.short_name()))
            .map_err(|_| SdoError::Protocol("the gateway's connection failed"))?;
        let v = Self::sdo_answer(&a).map_err(|e| match e {
            SdoError::Timeout(_) => SdoError::Timeout(self.timeout_ms),
            e => e,
        })?;
        match ty.size_bytes() {
            None => Ok(crate::cia309::unquote_vs(v).into_bytes()),
            Some(n) => {
                // Decimal (ours), or hex as other 309-3 gateways may answer.
                let t = v.trim();
                let x: i64 = t
                    .parse()
                    .ok()
                    .or_else(|| crate::cia309::number(t).map(|u| u as i64))
                    .ok_or(SdoError::Protocol("the gateway's answer is not a number"))?;
                Ok((x as u32).to_le_bytes()[..n].to_vec())
            }
        }
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        let ty = type_of(index, sub, Some(data.len()));
        let value = match ty.size_bytes() {
            Some(n) if n == data.len() => {
                let mut b = [0u8; 4];
                b[..n].copy_from_slice(data);
                ty.from_raw_u32(u32::from_le_bytes(b)).to_string()
            }
            Some(_) => return Err(SdoError::Aborted(AbortCode(0x0607_0010))), // length mismatch
            None => {
                let text =
                    String::from_utf8(data.to_vec()).map_err(|_| SdoError::Protocol("text that is not UTF-8"))?;
                format!("\"{}\"", text.replace('"', "\"\""))
            }
        };
        let a = self
            .request(&format!("{} write 0x{index:04X} {sub} {} {value}", self.node, ty.short_name()))
            .map_err(|_| SdoError::Protocol("the gateway's connection failed"))?;
        Self::sdo_answer(&a).map_err(|e| match e {
            SdoError::Timeout(_) => SdoError::Timeout(self.timeout_ms),
            e => e,
        })?;
        Ok(())
    }
}
