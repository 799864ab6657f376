//! Safety properties of the hand application over random command and sensor sequences
//! (proptest), on a simulated clock, with the real node:
//! - the force limit the controller applies never exceeds the tuned maximum of the grip mode
//!   (checked through the drive's current cap: at any duty the stall current gives no more);
//! - in a fault state the drive is zero, except for an opening release;
//! - after the master's heartbeat stops, the drive is zero within one tick of the loss.

use myohand_device::hand::{Hand, HandHooks, Sensors};
use myohand_device::{CanFrame, Event, Node, RamNvm};
use myohand_od::table::{command, fault, state};
use proptest::prelude::*;

const ID: u8 = 16;

fn counts_finger(deg: f32) -> u16 {
    ((deg - 40.0) / 0.1).clamp(0.0, 1023.0) as u16
}

#[derive(Debug, Clone)]
struct Step {
    code: u8,
    speed: u16,
    force_dn: u16,
    current_counts: u16,
    battery_counts: u16,
    finger_deg: f32,
    thumb_counts: u16,
    dt_ms: u64,
}

fn step() -> impl Strategy<Value = Step> {
    (
        0u8..6,
        0u16..=1000,
        0u16..1500,
        0u16..400,
        prop_oneof![Just(860u16), 600u16..900],
        prop_oneof![40.0f32..90.0, Just(87.0)],
        prop_oneof![Just(50u16), Just(950), 0u16..1023],
        prop_oneof![Just(1u64), 1u64..20],
    )
        .prop_map(|(code, speed, force_dn, current_counts, battery_counts, finger_deg, thumb_counts, dt_ms)| {
            Step { code, speed, force_dn, current_counts, battery_counts, finger_deg, thumb_counts, dt_ms }
        })
}

struct Run {
    node: Node<RamNvm>,
    hand: Hand,
    now_us: u64,
}

impl Run {
    fn new() -> Run {
        let mut node = Node::new(ID, RamNvm::default(), 0);
        let hand = Hand::new(&node);
        node.handle_frame(0, &CanFrame::new(0, &[0x01, ID]).unwrap(), &mut HandHooks);
        node.handle_frame(0, &CanFrame::new(0x701, &[0x05]).unwrap(), &mut HandHooks);
        let mut r = Run { node, hand, now_us: 0 };
        r.pump();
        r
    }
    fn pump(&mut self) -> Vec<Event> {
        let mut evs = vec![];
        while let Some(e) = self.node.poll_event() {
            self.hand.on_event(self.now_us, &e, &mut self.node);
            evs.push(e);
        }
        while self.node.poll_transmit().is_some() {}
        evs
    }
    fn command(&mut self, s: &Step) {
        let sp = s.speed.to_le_bytes();
        let f = s.force_dn.to_le_bytes();
        let frame = CanFrame::new(0x210, &[s.code, sp[0], sp[1], 0, 2, f[0], f[1]]).unwrap();
        self.node.handle_frame(self.now_us, &frame, &mut HandHooks);
        self.pump();
    }
    fn tick(&mut self, s: &Step) -> (i16, Vec<Event>) {
        self.now_us += s.dt_ms * 1000;
        self.node.handle_timeout(self.now_us);
        let evs = self.pump();
        let sensors = Sensors {
            current_counts: s.current_counts,
            battery_counts: s.battery_counts,
            finger_counts: counts_finger(s.finger_deg),
            thumb_counts: s.thumb_counts,
            temperature_counts: 43,
            emg_close: 0,
            emg_open: 0,
        };
        let d = self.hand.tick(self.now_us, &sensors, &mut self.node);
        (d.duty_permille, evs)
    }
}

/// The stall current at this duty, as a grip force (N), by the drive-train constants and the
/// opposed cable hand's kinematics at this finger angle.
fn stall_force_n(duty: i16, battery_counts: u16, finger_deg: f32) -> f32 {
    use myohand_kinematics::{CableHand, GripMode, Mechanism};
    let h = CableHand::paper(GripMode::Opposed);
    let (lo, hi) = h.finger_range();
    let fpn = h.state((finger_deg.to_radians() as f64).clamp(lo, hi)).unwrap().grip_force_n(1.0) as f32;
    let vbat = battery_counts as f32 * 9.775e-3;
    let i = duty as f32 / 1000.0 * vbat / 0.65;
    0.009 * (i - 0.05).max(0.0) * 336.0 * 0.345 * 0.87 * fpn
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(if std::env::var("MYOHAND_FUZZ").is_ok() { 20_000 } else { 300 }))]

    #[test]
    fn in_a_fault_state_the_drive_is_zero_except_an_opening_release(steps in proptest::collection::vec(step(), 1..150)) {
        let mut r = Run::new();
        for s in &steps {
            r.command(s);
            let (duty, _) = r.tick(s);
            let st = r.node.get(0x2001, 1) as u8;
            let faults = r.node.get(0x2001, 9);
            if st == state::FAULT || faults & !(fault::STALL | fault::MASTER_LOST) != 0 {
                let releasing = (s.code == command::RELEASE || s.code == command::OPEN) && faults & fault::SENSOR == 0;
                prop_assert!(duty <= 0, "faults {faults:x}: closing drive {duty}");
                if !releasing {
                    prop_assert_eq!(duty, 0, "faults {:x}", faults);
                }
            }
        }
    }

    #[test]
    fn the_applied_force_limit_never_exceeds_the_tuned_maximum_of_the_grip_mode(steps in proptest::collection::vec(step(), 1..150)) {
        let mut r = Run::new();
        for s in &steps {
            r.command(s);
            r.tick(s);
            let mode = r.node.get(0x2001, 2) as u8;
            let max = if mode == myohand_od::table::grip_mode::LATERAL { 30.0 } else { 40.0 };
            prop_assert!(r.hand.force_limit_n() <= max + 1e-3, "limit {} in mode {mode}", r.hand.force_limit_n());
        }
    }

    #[test]
    fn a_blocked_motor_cannot_exceed_the_tuned_maximum_force(
        steps in proptest::collection::vec(step(), 1..150),
        block_at in 0usize..150,
    ) {
        // A plausible finger (it moves with the drive, at most at the no-load speed) that an
        // object blocks from step `block_at` on: once blocked for longer than the speed
        // estimate's 10 ms filter, the stall current at the duty applied stays within the
        // opposed maximum (40 N), whatever the command asks.
        let mut r = Run::new();
        let mut finger = 87.0f32;
        let mut blocked_ms = 0u64;
        let mut last_duty = 0i16;
        for (i, s) in steps.iter().enumerate() {
            let mut s = s.clone();
            s.thumb_counts = 50;
            s.finger_deg = finger;
            if i >= block_at {
                // A blocked motor draws its stall current, duty x Vbat / R.
                let vbat = s.battery_counts as f32 * 9.775e-3;
                s.current_counts = ((last_duty.max(0) as f32 / 1000.0 * vbat / 0.65) / 34.912e-3).min(1023.0) as u16;
            }
            r.command(&s);
            let (duty, _) = r.tick(&s);
            last_duty = duty;
            let vbat = s.battery_counts as f32 * 9.775e-3;
            let noload_dps = (vbat / 0.009 / 336.0).to_degrees();
            if i < block_at {
                finger = (finger - duty as f32 / 1000.0 * noload_dps * s.dt_ms as f32 / 1000.0).clamp(43.0, 87.3);
            } else {
                blocked_ms += s.dt_ms;
                if blocked_ms > 30 && duty > 0 {
                    // 2 %: the current sense's 35 mA steps and the duty's per-mille rounding.
                    let f = stall_force_n(duty, s.battery_counts, finger);
                    prop_assert!(f <= 40.0 * 1.02, "duty {duty}: {f} N after {blocked_ms} ms blocked");
                }
            }
        }
    }

    #[test]
    fn the_drive_stops_within_one_tick_of_the_master_heartbeat_loss(steps in proptest::collection::vec(step(), 1..60)) {
        let mut r = Run::new();
        for s in steps.iter().take(steps.len() / 2) {
            r.node.handle_frame(r.now_us, &CanFrame::new(0x701, &[0x05]).unwrap(), &mut HandHooks);
            r.command(s);
            r.tick(s);
        }
        // The master falls silent; ticks of 1 ms from now on.
        let mut lost_at = None;
        for _ in 0..700 {
            let s = Step { dt_ms: 1, code: command::CLOSE, ..steps[0].clone() };
            let (duty, evs) = r.tick(&s);
            if evs.iter().any(|e| matches!(e, Event::HeartbeatLost { node: 1 })) {
                lost_at = Some(r.now_us);
            }
            if let Some(t) = lost_at {
                if r.now_us >= t {
                    prop_assert!(duty <= 0, "closing {duty} at {} after the loss at {t}", r.now_us);
                    prop_assert!(duty == 0 || s.code == command::RELEASE);
                }
            }
        }
    }
}

/// Found by the property above in CI: closing in a lateral grip, the thumb leaves lateral (a
/// thumb-snapped fault) and a release at speed 0 arrives in the same tick. The closing drive
/// used to ramp down through the fault (duty 1 left); it must stop at once.
#[test]
fn a_release_in_a_fault_state_stops_a_closing_drive_at_once() {
    let at = |code, speed, current_counts, finger_deg, thumb_counts, dt_ms| Step {
        code,
        speed,
        force_dn: 0,
        current_counts,
        battery_counts: 860,
        finger_deg,
        thumb_counts,
        dt_ms,
    };
    let steps = [
        at(command::CLOSE, 1, 0, 87.0, 50, 1),
        at(command::CLOSE, 1, 0, 87.0, 50, 12),
        at(command::CLOSE, 1, 0, 87.0, 50, 6),
        at(command::CLOSE, 6, 11, 87.0, 950, 13),
        at(command::RELEASE, 0, 0, 54.991215, 0, 1),
    ];
    let mut r = Run::new();
    let mut last = (0, 0);
    for s in &steps {
        r.command(s);
        last = (r.tick(s).0, r.node.get(0x2001, 9));
    }
    let (duty, faults) = last;
    assert_ne!(faults & fault::THUMB_SNAPPED, 0, "faults {faults:x}");
    assert_eq!(duty, 0, "faults {faults:x}: drive {duty}");
}
