//! A test bench around one node: a simulated clock, a master's SDO client in a few lines.
#![allow(dead_code)]

use myohand_device::node::{Event, Hooks, Node};
use myohand_device::{CanFrame, RamNvm};

pub const ID: u8 = 16;
pub const SDO_RX: u16 = 0x600 + ID as u16;
pub const SDO_TX: u16 = 0x580 + ID as u16;

pub struct Bench<H: Hooks = ()> {
    pub node: Node<RamNvm>,
    pub now_us: u64,
    pub hooks: H,
    pub sent: Vec<CanFrame>,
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
        let mut b = Bench { node: Node::new(ID, nvm, 0), now_us: 0, hooks, sent: vec![], events: vec![] };
        b.drain();
        b
    }

    pub fn drain(&mut self) {
        while let Some(f) = self.node.poll_transmit() {
            self.sent.push(f);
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
        let n = data.len();
        assert!((1..=4).contains(&n));
        let mut req = [0x23 | (((4 - n) as u8) << 2), index as u8, (index >> 8) as u8, sub, 0, 0, 0, 0];
        req[4..4 + n].copy_from_slice(data);
        let r = self.sdo(req);
        match r[0] {
            0x60 => Ok(()),
            0x80 => Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]])),
            other => panic!("unexpected SDO answer {other:02X}"),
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
        let r = self.sdo([0x40, index as u8, (index >> 8) as u8, sub, 0, 0, 0, 0]);
        match r[0] {
            0x80 => Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]])),
            b if b & 0xE3 == 0x43 => {
                let n = 4 - ((b >> 2) & 3) as usize;
                Ok(r[4..4 + n].to_vec())
            }
            0x41 => {
                let size = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize;
                let mut out = vec![];
                let mut t = 0u8;
                loop {
                    let s = self.sdo([0x60 | (t << 4), 0, 0, 0, 0, 0, 0, 0]);
                    assert_eq!(s[0] & 0x10, t << 4, "toggle");
                    let n = 7 - ((s[0] >> 1) & 7) as usize;
                    out.extend_from_slice(&s[1..1 + n]);
                    if s[0] & 1 != 0 {
                        break;
                    }
                    t ^= 1;
                }
                assert_eq!(out.len(), size);
                Ok(out)
            }
            other => panic!("unexpected SDO answer {other:02X}"),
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
