//! A whole bus in a test: the simulated hand (firmware + plant) and a master, on the virtual
//! bus, deterministic and faster than real time.
#![allow(dead_code)]

use myohand_device::{CanFrame, RamNvm};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::{Master, Sim};

pub const HAND: u8 = 16;

pub struct Rig {
    pub sim: Sim,
    hand: usize,
    master: usize,
}

impl Rig {
    pub fn new() -> Rig {
        Rig::with_params(PlantParams::default())
    }

    pub fn with_params(p: PlantParams) -> Rig {
        let mut sim = Sim::new(1_000_000);
        let hand = sim.add(Box::new(SimHand::new(HAND, RamNvm::default(), p, 7)));
        let master = sim.add(Box::new(Master::new(1, Some(100))));
        let mut r = Rig { sim, hand, master };
        r.run_ms(50);
        r
    }

    pub fn hand_handle(&self) -> usize {
        self.hand
    }
    pub fn master_handle(&self) -> usize {
        self.master
    }

    pub fn hand(&mut self) -> &mut SimHand<RamNvm> {
        self.sim.get::<SimHand<RamNvm>>(self.hand).unwrap()
    }

    pub fn master(&mut self) -> &mut Master {
        self.sim.get::<Master>(self.master).unwrap()
    }

    pub fn now_us(&self) -> u64 {
        self.sim.now_us()
    }

    pub fn run_ms(&mut self, ms: u64) {
        let t = self.now_us() + ms * 1000;
        self.sim.run_until(t);
    }

    pub fn send(&mut self, id: u16, data: &[u8]) {
        let now = self.now_us();
        self.master().send_at(now, CanFrame::new(id, data).unwrap());
    }

    /// NMT start, then a few ms.
    pub fn start(&mut self) {
        self.send(0, &[0x01, HAND]);
        self.run_ms(5);
    }

    /// One grip command by RPDO1.
    pub fn command(&mut self, code: u8, speed: u16, aperture_dmm: u16, force_dn: u16) {
        let cmd = myohand_od::pdo::GripCommand { code, speed_permille: speed, aperture_dmm, force_dn };
        self.send(myohand_od::pdo::rpdo1_cob_id(16), &cmd.encode());
    }

    /// The command repeated every 100 ms for `ms` (a master streaming commands).
    pub fn stream(&mut self, code: u8, speed: u16, aperture_dmm: u16, force_dn: u16, ms: u64) {
        let mut left = ms;
        while left > 0 {
            self.command(code, speed, aperture_dmm, force_dn);
            let step = left.min(100);
            self.run_ms(step);
            left -= step;
        }
    }

    /// Expedited SDO download; Ok or the abort code.
    pub fn sdo_write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest, SdoResponse};
        let e = Expedited::sized(data).expect("1 to 4 bytes");
        let req = SdoRequest::InitiateDownload { at: Address::new(index, sub), download: Download::Expedited(e) };
        let before = self.master().frames_from(0x590).count();
        self.send(0x610, &req.encode());
        self.run_ms(3);
        let r = self.master().frames_from(0x590).nth(before).expect("SDO answer").1;
        match SdoResponse::decode(r.data()) {
            Ok(SdoResponse::DownloadInitiated { .. }) => Ok(()),
            Ok(SdoResponse::Abort { code, .. }) => Err(code.0),
            other => panic!("not a download answer: {other:?}"),
        }
    }

    pub fn unlock(&mut self) {
        self.sdo_write(0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes()).unwrap();
    }

    /// EMCY error codes received by the master, in order.
    pub fn emcy_codes(&mut self) -> Vec<u16> {
        let emcys =
            self.master().frames_from(0x090).filter_map(|(_, f)| myohand_wire::emcy::Emergency::decode(f.data()));
        emcys.map(|e| e.code).collect()
    }

    pub fn aperture_mm(&mut self) -> f64 {
        self.hand().plant.aperture_mm()
    }
    pub fn state(&mut self) -> u8 {
        self.hand().status(1) as u8
    }
    pub fn faults(&mut self) -> u32 {
        self.hand().status(9)
    }
    pub fn duty(&mut self) -> i16 {
        self.hand().drive.duty_permille
    }
}
