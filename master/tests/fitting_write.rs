//! Writing a calibration's proposal to the real firmware (the simulated hand's node, with
//! its own checks): in an order it accepts whatever the thresholds were, all or nothing when
//! it refuses one.

use myohand_device::{CanFrame, RamNvm};
use myohand_master::fitting::{write_proposal, Proposal, Thresholds, WriteError};
use myohand_master::od_client::{Sdo, Value};
use myohand_master::sdo_client::{SdoClient, SdoError, Step};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::Device;

const KEY: u32 = myohand_od::table::FACTORY_KEY;

/// The hand's SDO server, reached frame by frame.
struct Hand {
    hand: SimHand<RamNvm>,
    sdo: SdoClient,
    now_us: u64,
    /// Refuse (as a locked hand would) the download to 0x2200 after this many more, once.
    refuse_download: Option<usize>,
}

impl Hand {
    fn new() -> Hand {
        let mut hand = SimHand::new(16, RamNvm::default(), PlantParams::default(), 1);
        hand.handle_timeout(0);
        while hand.poll_transmit().is_some() {}
        Hand { hand, sdo: SdoClient::new(16), now_us: 0, refuse_download: None }
    }

    fn run(&mut self, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
        let mut out = first;
        loop {
            self.now_us += 100;
            self.hand.handle_frame(self.now_us, &CanFrame::full(self.sdo.request_id(), out));
            let answer = std::iter::from_fn(|| self.hand.poll_transmit()).find(|f| f.id() == self.sdo.response_id());
            let a = answer.expect("the hand answers every SDO request");
            match self.sdo.handle_response(self.now_us, a.data()) {
                Step::Send(next) => out = next,
                Step::Done(r, _) => return r,
                other => panic!("{other:?}"),
            }
        }
    }
}

impl Sdo for Hand {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let f = self.sdo.upload(self.now_us, index, sub);
        self.run(f)
    }
    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        if index == 0x2200 {
            match self.refuse_download.as_mut() {
                Some(0) => {
                    self.refuse_download = None; // once
                    return Err(SdoError::Aborted(myohand_wire::AbortCode(0x0800_0020)));
                }
                Some(n) => *n -= 1,
                None => {}
            }
        }
        let f = self.sdo.download(self.now_us, index, sub, data);
        self.run(f).map(|_| ())
    }
}

fn thresholds(h: &mut Hand) -> Thresholds {
    Thresholds::read(h).unwrap()
}

#[test]
fn a_proposal_above_the_current_full_scales_or_below_the_current_dead_zones_is_written_whole() {
    let mut h = Hand::new();
    assert_eq!(thresholds(&mut h), Thresholds { dead_close: 80, full_close: 600, dead_open: 80, full_open: 500 });
    // Dead zones above today's full scales: written dead-zone-first, the hand refuses it.
    let high = Proposal { dead_zone_close: 700, dead_zone_open: 650, full_scale_close: 900, full_scale_open: 800 };
    assert_eq!(write_proposal(&mut h, KEY, &high).unwrap(), Thresholds::from(&high));
    // And back down below the dead zones just written.
    let low = Proposal { dead_zone_close: 30, dead_zone_open: 25, full_scale_close: 300, full_scale_open: 250 };
    write_proposal(&mut h, KEY, &low).unwrap();
    assert_eq!(thresholds(&mut h), Thresholds::from(&low));
    assert!(matches!(h.read(&myohand_od::by_name("emg.dead-zone.close").unwrap()), Ok(Value::Int(30))));
}

#[test]
fn a_refusal_half_way_puts_back_what_was_written() {
    let mut h = Hand::new();
    let before = thresholds(&mut h);
    h.refuse_download = Some(2); // the third write is refused
    let p = Proposal { dead_zone_close: 40, dead_zone_open: 30, full_scale_close: 340, full_scale_open: 300 };
    let e = write_proposal(&mut h, KEY, &p).unwrap_err();
    assert!(matches!(e, WriteError::Refused { .. }), "{e}");
    assert!(e.to_string().contains("nothing was changed"), "{e}");
    assert_eq!(thresholds(&mut h), before);
}

#[test]
fn a_wrong_key_writes_nothing() {
    let mut h = Hand::new();
    let before = thresholds(&mut h);
    let p = Proposal { dead_zone_close: 40, dead_zone_open: 30, full_scale_close: 340, full_scale_open: 300 };
    assert!(write_proposal(&mut h, KEY ^ 1, &p).is_err());
    assert_eq!(thresholds(&mut h), before);
}
