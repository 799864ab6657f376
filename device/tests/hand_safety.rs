//! Safety properties of the hand application over random command and sensor sequences
//! (proptest), on a simulated clock, with the real node and a master whose heartbeat comes
//! every period until the property stops it:
//! - in a fault state the drive is zero, except for an opening release;
//! - without the current sense, a blocked motor's stall current (the motor's own equation)
//!   stays within the backstop over the tuned maximum;
//! - after the master's heartbeat stops, the drive is zero within one tick of the loss, and
//!   the loss is reported (the property fails if it never happened);
//! - a command timeout stops a moving drive within a tick, with its fault.
//!
//! The force limit itself is checked where the patient feels it, on the plant's true force:
//! `sim-bus/tests/force_limit.rs`.

use myohand_device::hand::{emcy_code, Drive, Hand, HandHooks, Sensors};
use myohand_device::{CanFrame, Event, Node, RamNvm};

mod common;
use common::{Bench, ID};
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_od::table::{command, fault, state};
use proptest::prelude::*;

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
        prop_oneof![8 => Just(860u16), 1 => 600u16..900],
        prop_oneof![3 => 40.0f32..90.0, 1 => Just(87.0)],
        prop_oneof![4 => Just(50u16), 4 => Just(950), 1 => 0u16..1023],
        prop_oneof![Just(1u64), 1u64..20],
    )
        .prop_map(|(code, speed, force_dn, current_counts, battery_counts, finger_deg, thumb_counts, dt_ms)| {
            Step { code, speed, force_dn, current_counts, battery_counts, finger_deg, thumb_counts, dt_ms }
        })
}

/// The hand on the device tests' bench (`common::Bench`), with an over-current trip that
/// fires as the bridge's comparator would.
struct Run {
    b: Bench<HandHooks>,
    hand: Hand,
    /// The temperature sensor's reading (43 counts: 21 degC at the default gain).
    temperature_counts: u16,
    /// The over-current trip's flag the next tick reads, and the last drive.
    tripped: bool,
    last_drive: Drive,
    /// The trip's comparator fired on the last drive: a sound one, for a drive from rest (the
    /// rotor still, the current the duty over the winding) above its threshold, as the trip's
    /// test pulse is.
    fired: bool,
}

impl Run {
    fn new() -> Run {
        Run::with(&[])
    }
    /// With settings written (with the key) before the master is first heard: those that
    /// turn a guard off are refused once it is watched (docs/safety.md, "Guards stay on").
    fn with(settings: &[(u16, u8, &[u8])]) -> Run {
        let mut b = Bench::with_hooks(HandHooks);
        let hand = Hand::new(&b.node);
        if !settings.is_empty() {
            b.unlock();
        }
        for &(index, sub, data) in settings {
            b.write(index, sub, data).unwrap_or_else(|code| panic!("0x{index:04X}:{sub} refused: 0x{code:08X}"));
        }
        b.rx(0, &[0x01, ID]);
        b.rx(0x701, &[0x05]);
        let mut r = Run { b, hand, temperature_counts: 43, tripped: false, last_drive: Drive::default(), fired: false };
        r.pump();
        r
    }
    /// The node's events to the application (and those it causes); its frames dropped.
    fn pump(&mut self) -> Vec<Event> {
        let mut evs = vec![];
        loop {
            self.b.drain();
            if self.b.events.is_empty() {
                break;
            }
            for e in std::mem::take(&mut self.b.events) {
                self.hand.on_event(self.b.now_us, &e, &mut self.b.node);
                evs.push(e);
            }
        }
        self.b.sent.clear();
        evs
    }
    /// The master's heartbeat (node 1), as it sends one every period.
    fn heartbeat(&mut self) {
        self.b.rx(0x701, &[0x05]);
        self.pump();
    }
    /// An expedited write the node accepts (a refusal fails the test).
    fn sdo_write(&mut self, index: u16, sub: u8, data: &[u8]) {
        self.b.write(index, sub, data).unwrap_or_else(|code| panic!("0x{index:04X}:{sub} refused: 0x{code:08X}"));
        self.pump();
    }
    fn set_command_timeout(&mut self, ms: u16) {
        self.sdo_write(0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
        self.sdo_write(0x2100, 5, &ms.to_le_bytes());
    }
    /// NMT reset node then start: the faults of the random prefix (sensor faults hold until
    /// a reset) are gone; the reset reloads the stored settings, so the timeout is set again.
    fn reset_faults_by_nmt(&mut self, sensors: &Step) {
        let timeout = self.b.node.of::<0x2100, 5>() as u16;
        self.b.rx(0, &[0x81, ID]);
        // The reset waits for the hand to stop and brake the motor (the rotor still), with the
        // sensors reading `sensors` (where the next move starts).
        let idle = Step { code: command::STOP, current_counts: 0, dt_ms: 1, ..sensors.clone() };
        while self.b.node.reset_pending() {
            self.tick(&idle);
        }
        self.b.rx(0, &[0x01, ID]);
        self.pump();
        self.set_command_timeout(timeout);
        self.heartbeat();
    }
    fn command(&mut self, s: &Step) {
        let cmd = GripCommand { code: s.code, speed_permille: s.speed, aperture_dmm: 512, force_dn: s.force_dn };
        self.b.rx(rpdo1_cob_id(ID), &cmd.encode());
        self.pump();
    }
    /// `ms` ticks of 1 ms with the master's heartbeat every 100 ms, the command `s` sent
    /// every `every_ms` (none: the stream has stopped), and the finger free to move (as the
    /// drive turns it with no load: 0.2 deg/ms at full duty, closing towards smaller angles)
    /// or blocked; the drive of every tick, and the events.
    fn run(&mut self, s: &mut Step, ms: u64, every_ms: Option<u64>, free: bool) -> (Vec<i16>, Vec<Event>) {
        let (mut duties, mut events) = (vec![], vec![]);
        for t in 0..ms {
            if t % 100 == 0 {
                self.heartbeat();
            }
            if every_ms.is_some_and(|e| t % e == 0) {
                self.command(s);
            }
            let (d, evs) = self.tick(s);
            if free {
                s.finger_deg -= d as f32 / 1000.0 * 0.2;
            }
            duties.push(d);
            events.extend(evs);
        }
        (duties, events)
    }
    fn faults(&self) -> u32 {
        self.b.node.of::<0x2001, 9>()
    }
    fn tick(&mut self, s: &Step) -> (i16, Vec<Event>) {
        self.b.now_us += s.dt_ms * 1000;
        self.b.node.handle_timeout(self.b.now_us);
        let evs = self.pump();
        let sensors = Sensors {
            current_counts: s.current_counts,
            battery_counts: s.battery_counts,
            finger_counts: counts_finger(s.finger_deg),
            thumb_counts: s.thumb_counts,
            temperature_counts: self.temperature_counts,
            emg_close: 0,
            emg_open: 0,
            tripped: self.tripped || self.fired,
        };
        let d = self.hand.tick(self.b.now_us, &sensors, &mut self.b.node);
        let from_rest_ma = d.duty_permille as f32 / 1000.0 * s.battery_counts as f32 * 9.775e-3 / 0.65 * 1000.0;
        self.fired =
            self.last_drive.duty_permille == 0 && d.trip_ma != Drive::NO_TRIP && from_rest_ma > d.trip_ma as f32;
        self.last_drive = d;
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
            r.heartbeat();
            r.command(s);
            let (duty, _) = r.tick(s);
            prop_assert!(r.hand.drive_is_safe(&r.last_drive), "the watchdog's monitor agrees with the hand");
            let st = r.b.node.of::<0x2001, 1>() as u8;
            let faults = r.b.node.of::<0x2001, 9>();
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
    fn the_backstop_caps_a_blocked_motor_without_the_current_sense(
        steps in proptest::collection::vec(step(), 1..150),
        block_at in 0usize..150,
    ) {
        // The current sense reads nothing (the fault the backstop is for) and an object blocks
        // a plausible finger (it moves with the drive, at most at the no-load speed) from step
        // `block_at` on. Once the speed estimate has seen the stop, the motor's stall current
        // at the duty applied (V d / R: the motor's own equation, not the firmware's) makes at
        // most the backstop's share over the opposed maximum (40 N), whatever the command asks.
        let mut r = Run::new();
        let mut finger = 87.0f32;
        let mut blocked_ms = 0u64;
        for (i, s) in steps.iter().enumerate() {
            let mut s = s.clone();
            s.thumb_counts = 50;
            s.finger_deg = finger;
            s.current_counts = 0;
            r.heartbeat();
            r.command(&s);
            let (duty, _) = r.tick(&s);
            let vbat = s.battery_counts as f32 * 9.775e-3;
            let noload_dps = (vbat / 0.009 / 336.0).to_degrees();
            if i < block_at {
                finger = (finger - duty as f32 / 1000.0 * noload_dps * s.dt_ms as f32 / 1000.0).clamp(43.0, 87.3);
            } else {
                blocked_ms += s.dt_ms;
                if blocked_ms > 30 && duty > 0 {
                    // 2 %: the duty's per-mille rounding.
                    let f = stall_force_n(duty, s.battery_counts, finger);
                    prop_assert!(f <= 40.0 * 0.85 * 1.02, "duty {duty}: {f} N after {blocked_ms} ms blocked");
                }
            }
        }
    }

    #[test]
    fn the_drive_stops_within_one_tick_of_the_master_heartbeat_loss(steps in proptest::collection::vec(step(), 2..60)) {
        let mut r = Run::with(&[(0x2100, 5, &0u16.to_le_bytes())]); // the heartbeat alone
        for s in steps.iter().take(steps.len() / 2) {
            r.heartbeat(); // every period while alive
            r.command(s);
            r.tick(s);
        }
        // The master falls silent; ticks of 1 ms from now on.
        let mut lost_at = None;
        for _ in 0..700 {
            let s = Step { dt_ms: 1, code: command::CLOSE, ..steps[0].clone() };
            let (duty, evs) = r.tick(&s);
            if evs.iter().any(|e| matches!(e, Event::HeartbeatLost { node: 1 })) {
                lost_at = Some(r.b.now_us);
            }
            if let Some(t) = lost_at {
                if r.b.now_us >= t {
                    prop_assert!(duty <= 0, "closing {duty} at {} after the loss at {t}", r.b.now_us);
                    prop_assert!(duty == 0 || s.code == command::RELEASE);
                    prop_assert_ne!(r.b.node.of::<0x2001, 9>() & fault::MASTER_LOST, 0);
                }
            }
        }
        prop_assert!(lost_at.is_some(), "the loss was detected: the property has something to check");
    }

    #[test]
    fn a_command_timeout_stops_a_moving_drive_with_its_fault(
        steps in proptest::collection::vec(step(), 1..40),
        timeout_ms in 50u16..1000,
    ) {
        // The master stays alive but stops commanding while the hand moves: the drive is zero
        // within a tick of the timeout, with the fault raised.
        let mut r = Run::new();
        r.set_command_timeout(timeout_ms);
        for s in &steps {
            // A good battery: the hand keeps its battery model across a reset, and an empty
            // one would (rightly) refuse to close at all.
            let s = Step { battery_counts: 860, ..s.clone() };
            r.heartbeat();
            r.command(&s);
            r.tick(&s);
        }
        // Move: a plausible finger, a fresh close, then nothing more from the master.
        // 20 % speed: 32 deg/s, so the finger is still on its way when the timeout comes.
        let s = Step { dt_ms: 1, code: command::CLOSE, speed: 200, current_counts: 5, battery_counts: 860,
            finger_deg: 87.0, thumb_counts: 50, force_dn: 0 };
        r.reset_faults_by_nmt(&s);
        r.command(&s);
        let t0 = r.b.now_us;
        let mut stopped = None;
        let mut moved = false;
        let mut finger = 87.0f32;
        for k in 0..(timeout_ms as u64 + 200) {
            if (r.b.now_us - t0) % 100_000 < 1000 {
                r.heartbeat();
            }
            // A live current sense: its no-load reading with the ripple of a turning motor.
            let current_counts = 5 + (k % 2) as u16;
            let (duty, _) = r.tick(&Step { finger_deg: finger, current_counts, ..s.clone() });
            finger = (finger - duty as f32 / 1000.0 * 0.16).max(43.0);
            moved |= duty > 0;
            let late_us = r.b.now_us - t0;
            if late_us > timeout_ms as u64 * 1000 + 1000 {
                prop_assert_eq!(duty, 0, "still driving {} us after the last command", late_us);
                prop_assert_ne!(r.b.node.of::<0x2001, 9>() & fault::COMMAND_TIMEOUT, 0);
                stopped.get_or_insert(late_us);
            }
        }
        prop_assert!(moved, "the hand moved, so the timeout had something to stop");
        prop_assert!(stopped.is_some());
    }
}

/// Found by the property above in CI: closing in a lateral grip, the thumb leaves lateral (a
/// thumb-snapped fault) and a release at speed 0 arrives in the same tick. The closing drive
/// used to ramp down through the fault (duty 1 left); it must stop at once. (The thumb turns
/// back at 1,000 deg/s, a snap: a jump straight to opposed is the thumb sensor's fault now.)
#[test]
fn a_release_in_a_fault_state_stops_a_closing_drive_at_once() {
    let at = |code, speed, current_counts, thumb_counts| Step {
        code,
        speed,
        force_dn: 0,
        current_counts,
        battery_counts: 860,
        finger_deg: 87.0,
        thumb_counts,
        dt_ms: 1,
    };
    let mut r = Run::new();
    for _ in 0..20 {
        let s = at(command::CLOSE, 1000, 3, 950);
        r.command(&s);
        r.tick(&s);
    }
    // Contact: the current shows a force, the hand squeezes in lateral.
    let s = at(command::CLOSE, 1000, 40, 950);
    r.command(&s);
    r.tick(&s);
    let mut thumb = 950u16;
    let mut last = (0, 0);
    // The release arrives in the tick the thumb first reads out of lateral (75 deg).
    while thumb > 800 {
        thumb -= 10; // 1 deg per ms
        let code = if thumb <= 800 { command::RELEASE } else { command::CLOSE };
        // In the release's tick the current reads nothing (as in the CI case): no contact
        // force to stop on, only the fault's rule.
        let (speed, current) = if code == command::RELEASE { (0, 0) } else { (1000, 40) };
        let s = at(code, speed, current, thumb);
        r.command(&s);
        last = (r.tick(&s).0, r.b.node.of::<0x2001, 9>());
    }
    let (duty, faults) = last;
    assert_eq!(faults & fault::THUMB_SNAPPED, fault::THUMB_SNAPPED, "faults {faults:x}");
    assert_eq!(faults & (fault::SENSOR | fault::THUMB_SENSOR), 0, "a snap, not a sensor fault: {faults:x}");
    assert_eq!(duty, 0, "faults {faults:x}: drive {duty}");
}

#[test]
fn a_watchdog_restart_is_reported_at_boot_and_counted() {
    use myohand_device::hand::{emcy_code, ResetCause};
    let mut node = Node::new(ID, RamNvm::default(), 0);
    let mut hand = Hand::new(&node);
    hand.report_boot(ResetCause::Watchdog, &mut node);
    node.handle_timeout(1000);
    let sent: Vec<CanFrame> = std::iter::from_fn(|| node.poll_transmit()).collect();
    let emcy = sent.iter().find(|f| f.id() == 0x90).expect("an EMCY");
    assert_eq!(u16::from_le_bytes([emcy.data()[0], emcy.data()[1]]), emcy_code::WATCHDOG_RESET);
    assert_eq!(node.of::<0x1003, 1>() & 0xFFFF, emcy_code::WATCHDOG_RESET as u32, "in the error history");
    assert_eq!(node.of::<0x2700, 10>(), 1);
    // Kept across a power cycle, counted again at the next one.
    let mut again = Node::new(ID, node.storage().device.clone(), 0);
    assert_eq!(again.of::<0x2700, 10>(), 1);
    let mut hand2 = Hand::new(&again);
    hand2.report_boot(ResetCause::Watchdog, &mut again);
    assert_eq!(again.of::<0x2700, 10>(), 2);
    // Active until the master starts the node: then the error reset.
    again.handle_frame(0, &CanFrame::new(0, &[0x01, ID]).unwrap(), &mut HandHooks);
    while let Some(e) = again.poll_event() {
        hand2.on_event(0, &e, &mut again);
    }
    let mut sent = vec![];
    for t in [20_000, 40_000, 60_000] {
        again.handle_timeout(t); // past the EMCY inhibit time (0x1015: 10 ms)
        sent.extend(std::iter::from_fn(|| again.poll_transmit()));
    }
    assert!(sent.iter().any(|f| f.id() == 0x90 && f.data()[..2] == [0, 0]), "error reset: {sent:02X?}");
}

#[test]
fn a_power_on_is_not_reported() {
    use myohand_device::hand::ResetCause;
    let mut node = Node::new(ID, RamNvm::default(), 0);
    let mut hand = Hand::new(&node);
    hand.report_boot(ResetCause::PowerOn, &mut node);
    node.handle_timeout(1000);
    assert!(!std::iter::from_fn(|| node.poll_transmit()).any(|f| f.id() == 0x90));
    assert_eq!(node.of::<0x2700, 10>(), 0);
}

/// A finger sensor fault stops even an opening drive at once: without the position the open
/// end stop is unknown (no ramp down through the fault).
#[test]
fn a_finger_sensor_fault_stops_an_opening_drive_at_once() {
    let mut r = Run::new();
    let mut finger = 50.0f32;
    let mut last = 0;
    for k in 0..120 {
        let s = Step {
            code: command::OPEN,
            speed: 1000,
            force_dn: 0,
            current_counts: 4 + (k % 2) as u16,
            battery_counts: 860,
            finger_deg: finger,
            thumb_counts: 50,
            dt_ms: 1,
        };
        r.heartbeat();
        r.command(&s);
        last = r.tick(&s).0;
        finger = (finger - last as f32 / 1000.0 * 0.16).min(87.0);
    }
    assert!(last < -100, "opening: {last}");
    // The wiper comes off: the reading drops to the rail.
    let s = Step {
        code: command::OPEN,
        speed: 1000,
        force_dn: 0,
        current_counts: 4,
        battery_counts: 860,
        finger_deg: 40.0,
        thumb_counts: 50,
        dt_ms: 1,
    };
    r.command(&s);
    let (duty, _) = r.tick(&s);
    assert_ne!(r.b.node.of::<0x2001, 9>() & fault::SENSOR, 0);
    assert_eq!(duty, 0, "stopped in the same tick");
}

/// The mechanism the hand is built with (0x2600:11) decides the tables the force estimate
/// and the aperture come from: a write takes effect at once, not at the next reset. The
/// oracle is the kinematics crate itself (the mechanism's own geometry), where they differ
/// most inside both strokes.
#[test]
fn a_mechanism_written_over_sdo_takes_effect_at_once() {
    use myohand_kinematics::{CableHand, FourBar, GripMode, Mechanism};
    let aperture_at = |m: &dyn Mechanism, deg: f32| m.state((deg as f64).to_radians()).unwrap().aperture_mm;
    let (cable, four_bar) = (CableHand::paper(GripMode::Opposed), FourBar::paper());
    let lo = cable.finger_range().0.max(four_bar.finger_range().0).to_degrees();
    let hi = cable.finger_range().1.min(four_bar.finger_range().1).to_degrees();
    // Where the two differ most, on a count of the finger sensor.
    let counts = ((lo - 40.0) / 0.1).ceil() as u16..((hi - 40.0) / 0.1) as u16;
    let reading_at = |c: u16| 40.0 + c as f32 * 0.1;
    let gap = |c: u16| (aperture_at(&cable, reading_at(c)) - aperture_at(&four_bar, reading_at(c))).abs();
    let reading = reading_at(counts.max_by(|a, b| gap(*a).total_cmp(&gap(*b))).unwrap());
    let step = Step {
        code: command::STOP,
        speed: 0,
        force_dn: 0,
        current_counts: 0,
        battery_counts: 860,
        finger_deg: reading,
        thumb_counts: 500,
        dt_ms: 1,
    };
    let mut r = Run::new();
    r.tick(&step);
    let reported = |r: &Run| r.b.node.of::<0x2001, 3>() as f64 / 10.0;
    let (cable_mm, four_bar_mm) = (aperture_at(&cable, reading), aperture_at(&four_bar, reading));
    assert!((cable_mm - four_bar_mm).abs() > 2.0, "the two mechanisms differ here: {cable_mm} {four_bar_mm}");
    assert!((reported(&r) - cable_mm).abs() < 0.5, "cable hand: {} mm, not {cable_mm}", reported(&r));
    r.sdo_write(0x2F00, 1, &myohand_od::table::MANUFACTURER_FACTORY_KEY.to_le_bytes());
    r.sdo_write(0x2600, 11, &[0]);
    assert_eq!(r.b.node.of::<0x2600, 11>(), 0, "the write was accepted");
    r.heartbeat();
    r.tick(&step);
    assert!((reported(&r) - four_bar_mm).abs() < 0.5, "four-bar: {} mm, not {four_bar_mm}", reported(&r));
}

/// A closing drive from near the open stop, drawing a small current.
fn closing() -> Step {
    Step {
        code: command::CLOSE,
        speed: 1000,
        force_dn: 0,
        current_counts: 3,
        battery_counts: 860,
        finger_deg: 85.0,
        thumb_counts: 50,
        dt_ms: 1,
    }
}

/// The RPDO's own event timer (0x1400:5, CiA 301) watches the command stream even with the
/// hand's command timeout off: the drive stops within a tick of the timeout, with its fault,
/// and the stream coming back lets the hand move again.
#[test]
fn an_rpdo_timeout_stops_the_hand_and_a_fresh_rpdo_lets_it_move_again() {
    let mut r = Run::with(&[(0x2100, 5, &0u16.to_le_bytes()), (0x1400, 5, &50u16.to_le_bytes())]);
    assert_eq!((r.b.node.of::<0x2100, 5>(), r.b.node.of::<0x1400, 5>()), (0, 50), "set up");
    let mut s = Step { speed: 300, ..closing() };
    let (duties, _) = r.run(&mut s, 200, Some(20), true);
    assert!(*duties.last().unwrap() > 0, "closing while the stream lasts: faults {:x} {duties:?}", r.faults());
    // The stream stops (the last RPDO came 20 ms before); the master's heartbeat goes on.
    let (duties, events) = r.run(&mut s, 100, None, true);
    assert!(events.iter().any(|e| matches!(e, Event::RpdoTimeout { pdo: 1 })), "the RPDO timed out: {events:?}");
    let first_stop = duties.iter().position(|&d| d == 0).expect("the drive stopped");
    assert!(
        (30..=32).contains(&first_stop),
        "stopped {first_stop} ms after the stream did, timeout 50 ms: {} deg, faults {:x}, {duties:?}",
        s.finger_deg,
        r.faults()
    );
    assert!(duties[first_stop..].iter().all(|&d| d == 0), "and stays stopped: {duties:?}");
    assert_ne!(r.faults() & fault::RPDO_TIMEOUT, 0, "faults {:x}", r.faults());
    // The stream resumes: a fresh command moves the hand again.
    let (duties, _) = r.run(&mut s, 200, Some(20), true);
    assert!(*duties.last().unwrap() > 0, "closing again: {duties:?}");
    assert_eq!(r.faults() & fault::RPDO_TIMEOUT, 0, "faults {:x}", r.faults());
}

/// Node 5 watched too (0x1016:2, with 0x1029:1 = 1: no state change on a loss): its loss
/// is not the master's, the hand goes on; and its boot-up while the master is lost does not
/// bring the master back.
#[test]
fn only_the_masters_heartbeat_decides_the_master_is_lost_or_back() {
    let mut r = Run::with(&[(0x1029, 1, &[1]), (0x1016, 2, &((5u32 << 16) | 100).to_le_bytes())]);
    assert_eq!((r.b.node.of::<0x1029, 1>(), r.b.node.of::<0x1016, 2>()), (1, (5 << 16) | 100), "set up");
    r.b.rx(0x705, &[0x05]);
    r.pump();
    let mut s = closing();
    let (duties, events) = r.run(&mut s, 300, Some(20), true);
    assert!(events.contains(&Event::HeartbeatLost { node: 5 }), "node 5 was lost: {events:?}");
    assert!(duties[150..].iter().all(|&d| d > 0), "the hand went on closing: {duties:?}");
    assert_eq!(r.faults() & fault::MASTER_LOST, 0, "faults {:x}", r.faults());
    // The master's heartbeat stops (commands stop too): the master is lost.
    for _ in 0..700 {
        r.tick(&s);
    }
    assert_ne!(r.faults() & fault::MASTER_LOST, 0, "faults {:x}", r.faults());
    // Node 5 boots: not the master.
    r.b.rx(0x705, &[0x00]);
    let events = r.pump();
    assert!(events.contains(&Event::RemoteBoot { node: 5 }), "{events:?}");
    r.tick(&s);
    assert_ne!(r.faults() & fault::MASTER_LOST, 0, "still lost after node 5 booted: {:x}", r.faults());
}

/// A save (0x1010) also stores the usage statistics at once, rather than at the next
/// statistics interval: they survive a power cut right after it.
#[test]
fn a_save_stores_the_usage_statistics_too() {
    let mut r = Run::new();
    let mut s = Step { code: command::STOP, speed: 0, ..closing() };
    r.run(&mut s, 3_000, Some(50), false);
    assert_eq!(r.b.node.of::<0x2700, 3>(), 3, "three seconds powered");
    r.sdo_write(0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
    r.sdo_write(0x1010, 1, &0x6576_6173u32.to_le_bytes()); // "save"
    r.run(&mut s, 500, Some(50), false); // the motor idle: the commit runs
    assert_eq!(r.b.node.storage().pending(), 0, "committed");
    let nvm = r.b.node.storage().device.clone();
    let node = Node::new(ID, nvm, 0);
    assert_eq!(node.of::<0x2700, 3>(), 3, "the powered time survived the power cut");
}

/// While the master is lost, commands still arriving do not count as fresh: once its
/// heartbeat is back the hand waits for a command sent after that. (0x1029:1 = 1: the node
/// stays operational on the loss, so the RPDOs go on arriving and only the hand's rule
/// stops it.)
#[test]
fn a_command_received_while_the_master_is_lost_does_not_restart_the_hand() {
    let mut r = Run::with(&[(0x1029, 1, &[1])]);
    assert_eq!(r.b.node.of::<0x1029, 1>(), 1);
    let mut s = Step { speed: 300, ..closing() };
    r.run(&mut s, 200, Some(20), true);
    // No heartbeat for 600 ms (the consumer time is 500 ms), commands still streaming.
    for t in 0..600 {
        if t % 20 == 0 {
            r.command(&s);
        }
        let (d, _) = r.tick(&s);
        s.finger_deg -= d as f32 / 1000.0 * 0.2;
    }
    assert_ne!(r.faults() & fault::MASTER_LOST, 0, "faults {:x}", r.faults());
    // The heartbeat is back; no command for 100 ms: nothing moves.
    let (duties, _) = r.run(&mut s, 100, None, true);
    assert_eq!(r.faults() & fault::MASTER_LOST, 0, "the master is back");
    assert!(duties.iter().all(|&d| d == 0), "no fresh command yet: {duties:?}");
    // A command after the return moves it.
    let (duties, _) = r.run(&mut s, 100, Some(20), true);
    assert!(*duties.last().unwrap() > 0, "{duties:?}");
}

/// A watchdog restart stays an active error (0x1001) in pre-operational, for the master to
/// see, and is cleared when the master starts the hand again.
#[test]
fn a_watchdog_restart_stays_reported_until_the_master_starts_the_hand() {
    use myohand_device::hand::{emcy_code, ResetCause};
    let mut node = Node::new(ID, RamNvm::default(), 0);
    let mut hand = Hand::new(&node);
    hand.report_boot(ResetCause::Watchdog, &mut node);
    let nmt = |node: &mut Node<RamNvm>, hand: &mut Hand, cs: u8| {
        node.handle_frame(0, &CanFrame::new(0, &[cs, ID]).unwrap(), &mut HandHooks);
        while let Some(e) = node.poll_event() {
            hand.on_event(0, &e, node);
        }
    };
    nmt(&mut node, &mut hand, 0x80); // pre-operational
    node.handle_timeout(1000);
    assert!(node.error_active(emcy_code::WATCHDOG_RESET), "still an active error");
    assert_eq!(node.of::<0x1001, 0>() & 1, 1, "in the error register");
    nmt(&mut node, &mut hand, 0x01);
    node.handle_timeout(2000);
    assert!(!node.error_active(emcy_code::WATCHDOG_RESET), "cleared once started");
    assert_eq!(node.of::<0x1001, 0>(), 0);
}

/// The hand idle for 4,000 s in a room at `room_c` (the temperature sensor's reading),
/// with the stator's limit at `stator_limit_c`.
fn idle_in_a_room(room_c: f64, stator_limit_c: i16) -> Run {
    let mut r = Run::new();
    r.sdo_write(0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
    r.sdo_write(0x2400, 6, &(stator_limit_c * 10).to_le_bytes());
    assert_eq!(r.b.node.of::<0x2400, 6>() as i16, stator_limit_c * 10, "the limit was accepted");
    r.temperature_counts = (room_c / 0.488).round() as u16; // the default gain, mdegC a count
    let mut s = Step { code: command::STOP, speed: 0, dt_ms: 20, ..closing() };
    for t in 0..200_000u64 {
        if t % 5 == 0 {
            r.heartbeat();
        }
        r.tick(&s);
    }
    s.dt_ms = 1;
    r.tick(&s);
    r
}

/// A room warmer than the tuned ambient (the temperature sensor) is taken into account: the
/// idle motor's model settles at the room's temperature, not the tuned 21 degC.
#[test]
fn a_warm_room_read_by_the_temperature_sensor_warms_the_motor_model() {
    let r = idle_in_a_room(45.0, 70);
    let room = r.temperature_counts as f64 * 0.488;
    let stator = r.b.node.of::<0x2001, 11>() as i16 as f64 / 10.0;
    assert!((stator - room).abs() < 1.0, "4,000 s: the stator model at {stator} degC in a {room:.1} degC room");
    assert_eq!(r.faults() & (fault::STATOR_HOT | fault::ROTOR_HOT), 0);
}

/// In a room above the stator's limit (tuned to 40 degC) the stator is over it, alone: the
/// rotor's limit (90) and the difference's are not reached by an idle motor.
#[test]
fn a_stator_over_its_limit_alone_is_a_fault() {
    let r = idle_in_a_room(45.0, 40);
    let stator = r.b.node.of::<0x2001, 11>() as i16 as f64 / 10.0;
    assert_eq!(
        r.faults() & (fault::STATOR_HOT | fault::ROTOR_HOT | fault::THERMAL_GRADIENT),
        fault::STATOR_HOT,
        "faults {:x}, stator {stator} degC",
        r.faults()
    );
    assert!(r.b.node.error_active(emcy_code::TEMPERATURE), "reported: EMCY 0x4210");
}

/// The current sense's offset calibration (0x2600:2, counts) is taken off every reading.
#[test]
fn the_current_offset_calibration_is_taken_off_the_reading() {
    let mut r = Run::new();
    let mut s = Step { code: command::STOP, speed: 0, current_counts: 30, ..closing() };
    r.run(&mut s, 10, Some(50), false);
    let gain_ua = r.b.node.of::<0x2600, 1>() as f64;
    let reported = |r: &Run| r.b.node.of::<0x2001, 7>() as i16 as f64;
    assert!((reported(&r) - 30.0 * gain_ua / 1000.0).abs() <= 1.0, "{} mA", reported(&r));
    r.sdo_write(0x2F00, 1, &myohand_od::table::MANUFACTURER_FACTORY_KEY.to_le_bytes());
    r.sdo_write(0x2600, 2, &5i16.to_le_bytes());
    assert_eq!(r.b.node.of::<0x2600, 2>(), 5, "the offset was accepted");
    r.run(&mut s, 10, Some(50), false);
    assert!((reported(&r) - 25.0 * gain_ua / 1000.0).abs() <= 1.0, "{} mA after a 5-count offset", reported(&r));
}

/// Undervoltage (0x2500: 7.0 V, 30 s filter, 0.3 V hysteresis) sets, holds within the
/// hysteresis and clears above it, on a pack that sags and recovers slowly (the readings'
/// own checks see nothing wrong).
#[test]
fn undervoltage_clears_only_above_its_hysteresis() {
    let mut r = Run::new();
    let mut s = Step { code: command::STOP, speed: 0, dt_ms: 20, ..closing() };
    let counts = |v: f64| (v / 9775e-6).round() as u16; // the default gain, uV a count
    let hold = |r: &mut Run, s: &mut Step, to_v: f64, seconds: u64| {
        let target = counts(to_v);
        for t in 0..seconds * 50 {
            if t % 5 == 0 {
                r.heartbeat();
            }
            if s.battery_counts != target && t % 5 == 0 {
                s.battery_counts = if s.battery_counts < target { s.battery_counts + 1 } else { s.battery_counts - 1 };
            }
            r.tick(s);
        }
        r.faults() & (fault::UNDERVOLTAGE | fault::BATTERY_SENSOR)
    };
    assert_eq!(hold(&mut r, &mut s, 6.8, 120), fault::UNDERVOLTAGE, "under 7.0 V");
    assert!(r.b.node.error_active(emcy_code::UNDERVOLTAGE), "reported: EMCY 0x3100");
    assert_ne!(r.b.node.of::<0x1001, 0>(), 0, "the error register shows it");
    assert_eq!(hold(&mut r, &mut s, 7.15, 120), fault::UNDERVOLTAGE, "7.15 V is within the hysteresis");
    assert!(r.b.node.error_active(emcy_code::UNDERVOLTAGE));
    assert_eq!(hold(&mut r, &mut s, 7.5, 120), 0, "cleared above 7.3 V");
    assert!(!r.b.node.error_active(emcy_code::UNDERVOLTAGE), "its error cleared with it");
    assert_eq!(r.b.node.of::<0x1001, 0>(), 0, "the error register empty again");
}

/// The over-current trip on the bridge's own shunt (Drive::trip_ma) is armed only while
/// closing. A trip while approaching is a contact: the drive off for a tick (which re-arms
/// it), then a slower squeeze under the stop's higher threshold; a trip while squeezing ends
/// the grip. Whatever the current reading says: here 3 counts, a freely turning motor's.
#[test]
fn the_over_current_trip_turns_an_approach_into_a_squeeze_and_a_squeeze_into_a_grip() {
    let mut r = Run::new();
    assert_eq!(r.last_drive.trip_ma, Drive::NO_TRIP, "at rest");
    let mut s = closing();
    let (duties, _) = r.run(&mut s, 150, Some(50), true);
    let approach = *duties.last().unwrap();
    let at_contact = r.last_drive.trip_ma;
    assert!(approach > 0 && at_contact != Drive::NO_TRIP, "closing, armed: {approach} {at_contact}");
    r.tripped = true;
    assert_eq!(r.tick(&s).0, 0, "the drive off the tick after the trip");
    assert_eq!(r.last_drive.trip_ma, Drive::NO_TRIP);
    r.tripped = false;
    let (duties, _) = r.run(&mut s, 20, Some(50), true);
    let squeeze = *duties.last().unwrap();
    assert!(squeeze > 0 && squeeze < approach / 2, "squeezing slowly: {squeeze} against {approach}");
    assert!(r.last_drive.trip_ma > at_contact, "at the stop's current: {} against {at_contact}", r.last_drive.trip_ma);
    r.tripped = true;
    assert_eq!(r.tick(&s).0, 0);
    r.tripped = false;
    let (duties, _) = r.run(&mut s, 200, Some(50), true);
    assert!(duties.iter().all(|&d| d == 0), "the grip holds under the repeated command: {duties:?}");
    assert_eq!(r.b.node.of::<0x2001, 1>(), state::GRIPPING as u32);
    assert_eq!(r.faults(), 0, "a trip is no fault");
    assert_eq!(r.last_drive.trip_ma, Drive::NO_TRIP, "held: no trip");
}

/// The over-current trip is armed while closing at every calibration the bands allow, with a
/// threshold the bridge can reach: at the corner that raises it most (the weakest motor and
/// the least efficient drive train the bands allow, the highest tuned maximum), at most the
/// stall current of the lowest resistance on a full pack (8.6 V / 0.52 ohm, 16.5 A; the
/// bands' own ends, not the firmware's constants). (Before the bands, 5 % efficiencies put
/// the threshold past the counter's range, 65.5 A.)
#[test]
fn the_trip_stays_armed_within_the_bridges_reach_at_every_calibration() {
    use myohand_od::table::band;
    let stall_ma = band::FULL_VOLTAGE.1 as f64 / (band::MOTOR_RESISTANCE.0 as f64 / 1000.0);
    let mut r = Run::new();
    r.sdo_write(0x2F00, 1, &myohand_od::table::MANUFACTURER_FACTORY_KEY.to_le_bytes());
    r.sdo_write(0x2800, 1, &(band::TORQUE_CONSTANT.0 as u32).to_le_bytes());
    r.sdo_write(0x2800, 3, &(band::GEAR_RATIO.0 as u32).to_le_bytes());
    r.sdo_write(0x2800, 4, &(band::GEAR_EFFICIENCY.0 as u16).to_le_bytes());
    r.sdo_write(0x2800, 5, &(band::TRANSMISSION_EFFICIENCY.0 as u16).to_le_bytes());
    r.sdo_write(0x2100, 1, &1000u16.to_le_bytes());
    assert_eq!(
        (r.b.node.of::<0x2800, 4>(), r.b.node.of::<0x2800, 5>(), r.b.node.of::<0x2100, 1>()),
        (band::GEAR_EFFICIENCY.0 as u32, band::TRANSMISSION_EFFICIENCY.0 as u32, 1000),
        "accepted"
    );
    let mut s = closing();
    s.force_dn = 1000;
    let mut armed = 0;
    for _ in 0..300 {
        let (d, _) = r.run(&mut s, 1, Some(50), true);
        if d[0] > 0 {
            assert_ne!(r.last_drive.trip_ma, Drive::NO_TRIP, "armed while closing");
            assert!(
                (r.last_drive.trip_ma as f64) <= stall_ma,
                "a threshold the bridge can reach: {} mA against {stall_ma:.0} mA",
                r.last_drive.trip_ma
            );
            armed += 1;
        }
    }
    assert!(armed > 0, "the hand closed");
}
