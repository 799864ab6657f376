//! A test bench around one node: a simulated clock, a master's SDO client in a few lines.
#![allow(dead_code)]

use myohand_device::node::{Event, Hooks, Node};
use myohand_device::{CanFrame, RamNvm};
use myohand_wire::cob;
use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest, SdoResponse};

pub const ID: u8 = 16;
pub const SDO_RX: u16 = cob::sdo_rx(ID);
pub const SDO_TX: u16 = cob::sdo_tx(ID);

pub struct Bench<H: Hooks = ()> {
    pub node: Node<RamNvm>,
    pub now_us: u64,
    pub hooks: H,
    pub sent: Vec<CanFrame>,
    /// Every frame the node sent, in order (never cleared): what the bus heard.
    pub log: Vec<CanFrame>,
    pub events: Vec<Event>,
}

impl Bench<()> {
    pub fn new() -> Bench<()> {
        Bench::with_hooks(())
    }
}

impl<H: Hooks> Bench<H> {
    pub fn with_hooks(hooks: H) -> Bench<H> {
        Bench::with_nvm(hooks, RamNvm::default())
    }

    pub fn with_nvm(hooks: H, nvm: RamNvm) -> Bench<H> {
        let mut b = Bench { node: Node::new(ID, nvm, 0), now_us: 0, hooks, sent: vec![], log: vec![], events: vec![] };
        b.drain();
        b
    }

    pub fn drain(&mut self) {
        while let Some(f) = self.node.poll_transmit() {
            self.sent.push(f);
            self.log.push(f);
        }
        while let Some(e) = self.node.poll_event() {
            self.events.push(e);
        }
    }

    /// Sends a frame to the node and collects what it answers.
    pub fn rx(&mut self, id: u16, data: &[u8]) {
        let f = CanFrame::new(id, data).unwrap();
        self.node.handle_frame(self.now_us, &f, &mut self.hooks);
        self.node.handle_timeout(self.now_us);
        self.drain();
    }

    /// Advances the clock in 1 ms ticks.
    pub fn advance_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.now_us += 1000;
            self.node.handle_timeout(self.now_us);
            self.drain();
        }
    }

    pub fn take_sent(&mut self) -> Vec<CanFrame> {
        std::mem::take(&mut self.sent)
    }

    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    pub fn sent_on(&mut self, id: u16) -> Vec<Vec<u8>> {
        self.take_sent().into_iter().filter(|f| f.id() == id).map(|f| f.data().to_vec()).collect()
    }

    /// One SDO request; returns the single response (panics if not exactly one).
    pub fn sdo(&mut self, req: [u8; 8]) -> [u8; 8] {
        self.sent.clear();
        self.rx(SDO_RX, &req);
        let r = self.sent_on(SDO_TX);
        assert_eq!(r.len(), 1, "exactly one SDO answer to {req:02X?}, got {r:02X?}");
        r[0].clone().try_into().unwrap()
    }

    /// Expedited download with size; Ok or the abort code.
    pub fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let e = Expedited::sized(data).expect("1 to 4 bytes");
        let req = SdoRequest::InitiateDownload { at: Address::new(index, sub), download: Download::Expedited(e) };
        match SdoResponse::decode(&self.sdo(req.encode())) {
            Ok(SdoResponse::DownloadInitiated { .. }) => Ok(()),
            Ok(SdoResponse::Abort { code, .. }) => Err(code.0),
            other => panic!("unexpected SDO answer {other:?}"),
        }
    }

    pub fn write_u32(&mut self, index: u16, sub: u8, v: u32) -> Result<(), u32> {
        self.write(index, sub, &v.to_le_bytes())
    }
    pub fn write_u16(&mut self, index: u16, sub: u8, v: u16) -> Result<(), u32> {
        self.write(index, sub, &v.to_le_bytes())
    }
    pub fn write_u8(&mut self, index: u16, sub: u8, v: u8) -> Result<(), u32> {
        self.write(index, sub, &[v])
    }

    /// Expedited upload; Ok(bytes) or the abort code.
    pub fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        let r = self.sdo(SdoRequest::InitiateUpload { at: Address::new(index, sub) }.encode());
        match SdoResponse::decode(&r) {
            Ok(SdoResponse::Abort { code, .. }) => Err(code.0),
            Ok(SdoResponse::UploadExpedited { data, .. }) if data.size().is_some() => Ok(data.data().to_vec()),
            Ok(SdoResponse::UploadSegmented { size: Some(size), .. }) => {
                let mut out = vec![];
                let mut toggle = false;
                loop {
                    let s = SdoResponse::decode(&self.sdo(SdoRequest::UploadSegment { toggle }.encode()));
                    let Ok(SdoResponse::UploadSegment { toggle: t, chunk, last }) = s else {
                        panic!("not a segment: {s:?}")
                    };
                    assert_eq!(t, toggle, "toggle");
                    out.extend_from_slice(chunk.data());
                    if last {
                        break;
                    }
                    toggle = !toggle;
                }
                assert_eq!(out.len(), size as usize);
                Ok(out)
            }
            other => panic!("unexpected SDO answer {other:?}"),
        }
    }

    pub fn read_u32(&mut self, index: u16, sub: u8) -> u32 {
        let b = self.read(index, sub).unwrap();
        let mut a = [0u8; 4];
        a[..b.len()].copy_from_slice(&b);
        u32::from_le_bytes(a)
    }

    pub fn unlock(&mut self) {
        self.write_u32(0x2F00, 1, myohand_od::table::FACTORY_KEY).unwrap();
    }

    pub fn nmt(&mut self, cs: u8) {
        self.rx(0, &[cs, ID]);
    }
}
