//! The latency budget from the bus (or the EMG) to the motor, exact on the deterministic
//! in-process bus: the real firmware (node + hand application) ticking at 1 kHz on the
//! simulated clock, the plant's drive as the motor's input. Each path's worst case over
//! every phase of the control tick is held to its bound (issue 13):
//!
//! | path | bound |
//! |---|---|
//! | RPDO1 command received -> the motor's duty changes | 1 tick + 100 us |
//! | EMG level changes -> the duty changes | 2 ms |
//! | master heartbeat lost, command timeout -> duty 0 | 1 tick after the deadline |
//! | stall -> duty 0 | 1 tick after the condition has held for its tuned detection time |
//!
//! The force limit's stop acts in the tick whose estimate reaches it (device/src/hand/mod.rs,
//! `force_stop`); its reaction is held, on the plant's true force, by `force_limit.rs`.
//!
//! The times are the simulated clock's: the firmware's own computing time is zero here
//! (the emulated Cortex-M tier measures it). `cargo test -p myohand-sim --test latency --
//! --nocapture` prints the figures.

mod rig;
use myohand_od::table::{command as cmd, fault};
use myohand_sim::plant::{Object, PlantParams};
use myohand_sim::sim::Probe;
use rig::*;

const TICK_US: u64 = 1000;

/// The figures BENCHMARKS.md quotes, held exactly (the clock is simulated): a change, better
/// or worse, is a change of the firmware's timing to explain there.
fn pinned(what: &str, got: u64, quoted: u64) {
    assert_eq!(got, quoted, "{what}: {got} us, BENCHMARKS.md quotes {quoted} us");
}

/// The motor stopped at `stopped`, not before `deadline` and within a tick of it; the
/// reaction pinned at the `quoted` figure.
fn within_a_tick_of(what: &str, stopped: u64, deadline: u64, quoted: u64) {
    assert!(stopped >= deadline, "{what}: stopped at {stopped} us, before the deadline {deadline} us");
    let after = stopped - deadline;
    assert!(after <= TICK_US, "{what}: stopped {after} us after it");
    pinned(&format!("{what} -> duty 0"), after, quoted);
    println!("{what} -> duty 0: {after} us (bound {TICK_US} us)");
}

/// A rig with a probe on the bus: it sees every frame at the instant the hand does (the end
/// of its transmission).
fn rig_with_probe() -> (Rig, usize) {
    let mut r = Rig::new();
    let probe = r.sim.add(Box::new(Probe::default()));
    r.start();
    (r, probe)
}

fn received(r: &mut Rig, probe: usize, id: u16) -> Vec<u64> {
    r.sim.get::<Probe>(probe).unwrap().received.iter().filter(|(_, f)| f.id() == id).map(|(t, _)| *t).collect()
}

/// Runs 1 us at a time until `pred` holds; the time it first holds.
fn run_until(r: &mut Rig, limit_us: u64, mut pred: impl FnMut(&mut Rig) -> bool) -> Option<u64> {
    let end = r.now_us() + limit_us;
    while r.now_us() < end {
        if pred(r) {
            return Some(r.now_us());
        }
        let t = r.now_us() + 1;
        r.sim.run_until(t);
    }
    None
}

/// The phase of the tick at which a command is sent, every 50 us of it.
fn phases() -> impl Iterator<Item = u64> {
    (0..TICK_US).step_by(50)
}

#[test]
fn an_rpdo_command_reaches_the_motor_within_a_tick_and_100_us() {
    let mut worst = 0;
    for phase in phases() {
        let (mut r, probe) = rig_with_probe();
        // Align to a tick, then the phase.
        let t0 = (r.now_us() / TICK_US + 2) * TICK_US + phase;
        r.sim.run_until(t0);
        assert_eq!(r.duty(), 0);
        r.command(cmd::CLOSE, 1000, 0, 0);
        let changed = run_until(&mut r, 5 * TICK_US, |r| r.duty() != 0).expect("the duty changes");
        let got = *received(&mut r, probe, 0x210).last().expect("the RPDO on the bus");
        let latency = changed - got;
        worst = worst.max(latency);
        assert!(latency <= TICK_US + 100, "phase {phase} us: {latency} us from the RPDO to the duty");
    }
    pinned("RPDO1 -> duty, worst", worst, 986);
    println!(
        "RPDO1 received -> duty changes: worst {worst} us over every 50 us of the tick (bound {} us)",
        TICK_US + 100
    );
}

#[test]
fn an_emg_change_reaches_the_motor_within_2_ms() {
    let mut worst = 0;
    for phase in phases() {
        let (mut r, _) = rig_with_probe();
        r.unlock();
        r.sdo_write(0x2200, 1, &[1]).unwrap(); // EMG is the command source
        let t0 = (r.now_us() / TICK_US + 5) * TICK_US + phase;
        r.sim.run_until(t0);
        assert_eq!(r.duty(), 0);
        r.hand().plant.emg = (900, 0); // a strong close contraction, from this instant
        let changed = run_until(&mut r, 5 * TICK_US, |r| r.duty() != 0).expect("the duty changes");
        let latency = changed - t0;
        worst = worst.max(latency);
        assert!(latency <= 2000, "phase {phase} us: {latency} us from the EMG to the duty");
    }
    pinned("EMG -> duty, worst", worst, 1000);
    println!("EMG level -> duty changes (dead zone, scaling and slew included): worst {worst} us (bound 2000 us)");
}

#[test]
fn the_master_lost_stops_the_motor_within_a_tick_of_the_deadline() {
    // The consumer's time for the master (0x1016:1, node 1) and its last heartbeat.
    let (mut r, probe) = rig_with_probe();
    let consumer_ms = (r.hand().node.of::<0x1016, 1>() & 0xFFFF) as u64;
    assert!(consumer_ms > 0, "a heartbeat consumer is configured for the master");
    r.stream(cmd::CLOSE, 200, 0, 0, 150);
    assert!(r.duty() > 0);
    // The master's heartbeats stop; the commands go on (a master whose NMT task died).
    r.master().heartbeat_us = None;
    let mut stopped = None;
    for _ in 0..20 {
        r.command(cmd::CLOSE, 200, 0, 0);
        stopped = run_until(&mut r, 50_000, |r| r.duty() == 0);
        if stopped.is_some() {
            break;
        }
    }
    let stopped = stopped.expect("the motor stops");
    let last_beat = *received(&mut r, probe, 0x701).last().expect("a heartbeat");
    assert_ne!(r.faults() & fault::MASTER_LOST, 0);
    within_a_tick_of("master heartbeat deadline", stopped, last_beat + consumer_ms * 1000, 942);
}

#[test]
fn a_command_timeout_stops_the_motor_within_a_tick_of_the_deadline() {
    let (mut r, probe) = rig_with_probe();
    let timeout_ms = r.hand().node.of::<0x2100, 5>() as u64;
    assert!(timeout_ms > 0, "the command timeout is on by default");
    // One command, then none: the hand moves, then stops at the timeout.
    r.command(cmd::CLOSE, 200, 0, 0);
    // (The rotor turning: the trip's test pulse before the closing barely moves it.)
    run_until(&mut r, 10_000, |r| r.hand().plant.motor_rad_s > 10.0).expect("moving");
    let last = *received(&mut r, probe, 0x210).last().unwrap();
    let stopped = run_until(&mut r, (timeout_ms + 50) * 1000, |r| r.duty() == 0).expect("the motor stops");
    assert_ne!(r.faults() & fault::COMMAND_TIMEOUT, 0);
    within_a_tick_of("command timeout deadline", stopped, last + timeout_ms * 1000, 887);
}

#[test]
fn a_stall_stops_the_motor_within_its_detection_time_and_a_tick() {
    // A force limit the motor cannot reach on a rigid object: the motor stalls against it.
    // The condition, from the detector's specification (0x2300): the ratio 1000 R I / (duty
    // V) and the current over their thresholds, held since then. The motor must be off by
    // the detection time and one tick after it began.
    // The condition on the readings the firmware gets: the plant's ADCs (floor to a count),
    // their noise off so that the readings are a function of the true values.
    let mut r = Rig::with_params(PlantParams { current_noise_counts: 0.0, ..PlantParams::default() });
    r.start();
    r.unlock();
    r.sdo_write(0x2100, 1, &1000u16.to_le_bytes()).unwrap();
    let count_a = r.hand().node.of::<0x2600, 1>() as f64 * 1e-6;
    let count_v = r.hand().node.of::<0x2600, 3>() as f64 * 1e-6;
    let get = |r: &mut Rig, sub: u8| r.hand().node.get(0x2300, sub).expect("a stall-detection sub") as f64;
    let (ratio_th, current_th, detect_ms) = (get(&mut r, 1), get(&mut r, 2) * 1e-3, get(&mut r, 3) as u64);
    let resistance = get(&mut r, 8) * 1e-3;
    r.hand().plant.set_object(Some(Object::soft(50.0, 1000.0)));
    let mut since = None;
    let mut off = None;
    for _ in 0..20 {
        r.command(cmd::CLOSE, 1000, 0, 0);
        off = run_until(&mut r, 50_000, |r| {
            let (duty, p) = (r.duty() as f64, &r.hand().plant);
            let current = (p.current_a.abs() / count_a).floor() * count_a;
            let vbat = (p.battery_v / count_v).floor() * count_v;
            let ratio = 1000.0 * resistance * current / (duty.abs().max(1.0) / 1000.0 * vbat);
            let stalled = duty > 0.0 && ratio > ratio_th && current > current_th;
            if stalled {
                since.get_or_insert(r.now_us());
            } else if duty != 0.0 {
                since = None;
            }
            since.is_some() && duty == 0.0
        });
        if off.is_some() {
            break;
        }
    }
    let (off, since) = (off.expect("the motor stops"), since.expect("the stall condition"));
    assert_ne!(r.faults() & fault::STALL, 0, "a stall, not another stop");
    let bound = (detect_ms + 1) * 1000;
    let took = off - since;
    assert!(took <= bound, "{took} us from the stall condition to duty 0 (detection {detect_ms} ms)");
    assert!(took + 1000 >= detect_ms * 1000, "{took} us: sooner than the detection time, another cause");
    pinned("stall condition -> duty 0", took, 50_000);
    println!(
        "stall condition -> duty 0: {took} us, the tuned detection time {detect_ms} ms included (bound {bound} us)"
    );
}
