//! The NMT master against the simulated hand on the virtual bus: it sees the boot-up,
//! starts the hand, watches its heartbeat, sees it go silent, and starts it again after a
//! reboot.

use myohand_device::{CanFrame, RamNvm};
use myohand_master::nmt_master::{MasterEvent, NmtMaster, State};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::{Device, Sim};

struct MasterDevice {
    m: NmtMaster,
    events: Vec<(u64, MasterEvent)>,
}

impl Device for MasterDevice {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.m.handle_frame(now_us, frame);
        while let Some(e) = self.m.poll_event() {
            self.events.push((now_us, e));
        }
    }
    fn handle_timeout(&mut self, now_us: u64) {
        self.m.handle_timeout(now_us);
        while let Some(e) = self.m.poll_event() {
            self.events.push((now_us, e));
        }
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.m.poll_transmit()
    }
    fn poll_timeout(&self) -> Option<u64> {
        Some(self.m.poll_timeout())
    }
}

#[test]
fn the_master_starts_a_booting_hand_watches_it_and_restarts_it_after_a_reboot() {
    let mut sim = Sim::new(1_000_000);
    // The master first, so that it hears the hand's boot-up.
    let master = sim.add(Box::new(MasterDevice { m: NmtMaster::new(1), events: vec![] }));
    let hand = sim.add(Box::new(SimHand::new(16, RamNvm::default(), PlantParams::default(), 1)));
    sim.run_until(2_000_000);
    let m = sim.get::<MasterDevice>(master).unwrap();
    assert!(m.events.iter().any(|(_, e)| *e == MasterEvent::Up { node: 16 }), "{:?}", m.events);
    assert_eq!(m.m.nodes()[&16].state, State::Operational, "auto-started");
    assert_eq!(sim.get::<SimHand<RamNvm>>(hand).unwrap().node.state(), operational());

    // The hand's controller goes bus-off: silent for longer than the timeout.
    let hand_ep = sim.endpoint(hand);
    sim.bus.set_bus_off(hand_ep, true);
    sim.run_until(6_000_000);
    let m = sim.get::<MasterDevice>(master).unwrap();
    assert!(m.events.iter().any(|(_, e)| *e == MasterEvent::Down { node: 16 }));
    assert!(!m.m.nodes()[&16].alive);

    // Back on the bus; then reset (a reboot): the master sees it and starts it again.
    sim.bus.set_bus_off(hand_ep, false);
    sim.get::<MasterDevice>(master).unwrap().m.command(0x81, 16).expect("a reset is never refused");
    sim.run_until(8_000_000);
    let m = sim.get::<MasterDevice>(master).unwrap();
    assert!(m.events.iter().any(|(_, e)| *e == MasterEvent::Rebooted { node: 16 }), "{:?}", m.events);
    assert!(m.m.nodes()[&16].alive && m.m.nodes()[&16].boots >= 1);
    assert_eq!(m.m.nodes()[&16].state, State::Operational);
}

fn operational() -> myohand_device::nmt::NmtState {
    myohand_device::nmt::NmtState::Operational
}
