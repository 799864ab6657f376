//! The hand stays safe on a faulty bus: a babbling node, lost, corrupted and duplicated
//! frames (the fault injector, seeded: a failure replays exactly).

mod rig;
use myohand_bus::fault::Faults;
use myohand_od::table::{command as cmd, fault};
use myohand_sim::plant::Object;
use myohand_sim::sim::Babbler;
use rig::*;

#[test]
fn a_babbling_node_starves_the_masters_heartbeat_and_the_hand_stops_and_holds() {
    let mut r = Rig::new();
    r.unlock();
    // The heartbeat alone: the command timeout far beyond the test (off is refused while the
    // master is watched).
    r.sdo_write(0x2100, 5, &10_000u16.to_le_bytes()).unwrap();
    r.start();
    r.stream(cmd::CLOSE, 200, 0, 0, 300);
    assert!(r.duty() > 0);
    // A node floods identifier 0x001 for 2 s: it wins every arbitration.
    let t = r.now_us();
    r.sim.add(Box::new(Babbler::new(0x001, t, t + 2_000_000)));
    let frames_before = r.sim.bus.stats().frames;
    let hand_at = r.aperture_mm();
    r.run_ms(1200);
    assert_eq!(r.duty(), 0, "stopped: the master's heartbeat could not get through");
    assert_ne!(r.faults() & fault::MASTER_LOST, 0);
    assert!(r.sim.bus.stats().frames - frames_before > 5_000, "the bus was saturated");
    let held = r.aperture_mm();
    assert!(held < hand_at + 0.1, "held, not reopened");
    r.run_ms(300);
    assert!((r.aperture_mm() - held).abs() < 0.01, "holds while the babbler babbles");
    // The babbler stops, the master is heard again, a fresh command moves the hand.
    r.run_ms(1000);
    r.send(0, &[0x01, HAND]);
    r.stream(cmd::CLOSE, 300, 0, 0, 400);
    assert!(r.aperture_mm() < held - 1.0, "moves again");
}

#[test]
fn lost_corrupted_and_duplicated_master_frames_never_make_the_hand_unsafe() {
    for seed in 1..=4u64 {
        let mut r = Rig::new();
        r.start();
        r.hand().plant.set_object(Some(Object::soft(45.0, 20.0)));
        let m = r.master_handle();
        r.sim.set_faults(m, Faults { drop: 0.2, corrupt: 0.1, duplicate: 0.1, delay_us: 300, seed });
        r.hand().trace = Some(vec![]);
        for round in 0..6 {
            let code = if round % 2 == 0 { cmd::FORCE } else { cmd::RELEASE };
            // A master streaming every 50 ms; some frames never arrive.
            for _ in 0..20 {
                r.command(code, 1000, 0, 1500);
                r.run_ms(50);
            }
        }
        let peak = r.hand().trace.take().unwrap().iter().map(|p| p.force_n).fold(0.0, f64::max);
        assert!(peak <= 40.0, "seed {seed}: {peak} N over the maximum");
        let inj = r.sim.injector(m).unwrap();
        assert!(inj.dropped > 10 && inj.corrupted > 5 && inj.duplicated > 5, "seed {seed}: faults were injected");
        // Off the faulty bus, the hand answers as ever.
        r.sim.set_faults(m, Faults::default());
        assert!(r.sdo_write(0x1017, 0, &500u16.to_le_bytes()).is_ok());
    }
}
