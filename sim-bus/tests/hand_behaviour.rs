//! The hand's behaviours end to end: the real firmware (node + application) driving the
//! simulated plant, commanded by a master over the virtual bus, on a simulated clock.

mod rig;
use myohand_device::hand::emcy_code;
use myohand_device::hand::trip_test::{threshold_ma, PULSE_PERMILLE};
use myohand_od::table::{command as cmd, fault, grip_mode, state};
use myohand_sim::plant::{Object, PlantParams, Sensor, SensorFault};
use rig::*;

fn object(size_mm: f64, k: f64) -> Option<Object> {
    Some(Object::soft(size_mm, k))
}

#[test]
fn close_then_open_moves_through_the_whole_stroke() {
    let mut r = Rig::new();
    r.start();
    assert!((r.aperture_mm() - 100.0).abs() < 0.5);
    // The status in the dictionary's units: the angles in 0.01 deg (the plant's own, within
    // the sensors' counts and calibration), the pack in mV.
    let (finger, thumb) = (r.hand().plant.finger_rad.to_degrees(), r.hand().plant.thumb_rad.to_degrees());
    let shown = |v: u32| v as u16 as i16 as f64 / 100.0;
    let (shown_finger, shown_thumb) = (shown(r.hand().status(5)), shown(r.hand().status(6)));
    assert!((shown_finger - finger).abs() < 0.5, "finger shown {shown_finger} deg, the plant's {finger:.2}");
    assert!((shown_thumb - thumb).abs() < 1.0, "thumb shown {shown_thumb} deg, the plant's {thumb:.2}");
    r.hand().plant.move_thumb(45.0);
    r.run_ms(300);
    let thumb = r.hand().plant.thumb_rad.to_degrees();
    let shown_thumb = shown(r.hand().status(6));
    assert!((shown_thumb - thumb).abs() < 1.0 && thumb > 40.0, "thumb shown {shown_thumb} deg, the plant's {thumb:.2}");
    r.hand().plant.move_thumb(0.0);
    r.run_ms(300);
    let pack_mv = r.hand().plant.battery_v * 1000.0;
    let shown_mv = r.hand().status(8) as f64;
    assert!((shown_mv - pack_mv).abs() < 0.02 * pack_mv, "battery shown {shown_mv} mV, the pack {pack_mv:.0} mV");
    // The motor current in mA, signed by the direction of the drive: the plant's own,
    // within the sense's noise and a tick's lag.
    let shown_current = |r: &mut Rig| {
        let (shown, true_ma) = (r.hand().status(7) as u16 as i16 as f64, r.hand().plant.current_a * 1000.0);
        assert!(
            (shown - true_ma).abs() < 0.15 * true_ma.abs() + 20.0,
            "current shown {shown} mA, the plant's {true_ma:.0}"
        );
        shown
    };
    r.stream(cmd::CLOSE, 1000, 0, 0, 150);
    assert_eq!(r.state(), state::CLOSING, "the state says which way it moves");
    assert!(shown_current(&mut r) > 40.0, "closing draws current");
    r.stream(cmd::CLOSE, 1000, 0, 0, 650);
    assert!(r.aperture_mm() < 1.0, "closed: {}", r.aperture_mm());
    r.stream(cmd::OPEN, 1000, 0, 0, 150);
    assert_eq!(r.state(), state::OPENING);
    assert!(shown_current(&mut r) < -20.0, "opening shows a negative current");
    r.stream(cmd::OPEN, 1000, 0, 0, 650);
    assert!(r.aperture_mm() > 99.0, "open: {}", r.aperture_mm());
    assert_eq!(r.duty(), 0, "stopped at the open end stop");
    // A sound hand through a whole stroke reports nothing: no EMCY, no error register.
    assert_eq!(r.emcy_codes(), Vec::<u16>::new());
    assert_eq!(r.hand().node.of::<0x1001, 0>(), 0);
}

/// From fully open to contact (aperture under 1 mm): by bus commands repeated every 100 ms,
/// or by a full EMG contraction.
fn closing_time_s(accel: u16, emg: bool) -> f64 {
    let mut r = Rig::new();
    r.unlock();
    r.sdo_write(0x2100, 6, &accel.to_le_bytes()).unwrap();
    if emg {
        r.sdo_write(0x2200, 1, &[1]).unwrap();
    }
    r.start();
    let t0 = r.now_us();
    let (mut pulses, mut prev_duty) = (0, 0);
    if emg {
        r.hand().plant.emg = (1000, 0);
    } else {
        r.command(cmd::CLOSE, 1000, 0, 0);
    }
    for _ in 0..1000 {
        r.run_ms(1);
        // The over-current trip allows for the rotor's acceleration: free, it never fires
        // but on its test pulse (which must fire it, or the hand would refuse to close).
        let (tripped, drive) = (r.hand().plant.tripped, r.hand().drive);
        // (Its threshold at the default undervoltage, 7.0 V, and resistance, 0.65 ohm.)
        let pulse = drive.duty_permille == PULSE_PERMILLE && prev_duty == 0 && drive.trip_ma == threshold_ma(7.0, 0.65);
        prev_duty = drive.duty_permille;
        assert!(!tripped || pulse, "a free closing tripped at {:.1} mm: {drive:?}", r.aperture_mm());
        pulses += pulse as u32;
        if pulse {
            assert!(tripped, "the pulse fired the trip: {drive:?} {accel} {emg}");
        }
        if r.aperture_mm() < 1.0 {
            assert_eq!(pulses, 1, "one test, at the start");
            return (r.now_us() - t0) as f64 / 1e6;
        }
        if !emg && (r.now_us() - t0) % 100_000 < 1000 {
            r.command(cmd::CLOSE, 1000, 0, 0);
        }
    }
    panic!("did not close within 1 s");
}

#[test]
fn a_bus_command_closes_within_the_papers_0_4_s_and_the_emg_slew_smooths_only_emg() {
    // Kinematic closing at 150 deg/s is 0.298 s (myohand kinematics cable); the motor's
    // acceleration (a bus command at full speed within 100 ms) and the end-stop zone add
    // to it. The acceleration limit (0x2100:6) shapes EMG commands only.
    let bus = closing_time_s(35, false);
    println!("closing 100 mm -> contact by bus commands: {bus:.3} s");
    assert!(bus > 0.298 && bus <= 0.40, "{bus}");
    assert_eq!(closing_time_s(1, false), bus, "the EMG slew does not slow a bus command");
    let emg = closing_time_s(35, true);
    let emg_fast = closing_time_s(1000, true);
    println!("by a full EMG contraction: {emg:.3} s at the default slew, {emg_fast:.3} s with none");
    assert!(emg > bus + 0.05, "the default slew (0.29 s to full speed) smooths the EMG: {emg}");
    assert!(emg_fast < emg - 0.1, "{emg_fast}");
}

/// At both ends of the stroke the drive stops at the end-stop margin (0.3 deg short of the
/// end, slowed to the zone's floor by then) rather than driving into the hard stop: holding,
/// no stall, no grip of nothing.
#[test]
fn the_drive_stops_at_both_end_stops_without_a_stall() {
    let mut r = Rig::new();
    r.start();
    for (code, end) in [(cmd::CLOSE, 0.0), (cmd::OPEN, 100.0)] {
        let mut stopped_at = None;
        for t in 0..900 {
            if t % 50 == 0 {
                r.command(code, 1000, 0, 0);
            }
            r.run_ms(1);
            if stopped_at.is_none() && (r.aperture_mm() - end).abs() < 2.0 && r.duty() == 0 {
                stopped_at = Some(t);
            }
            if stopped_at.is_some() {
                assert_eq!(r.duty(), 0, "command {code}: driven again at the end ({t} ms)");
            }
        }
        assert!(stopped_at.is_some(), "command {code}: stopped at the end ({} mm)", r.aperture_mm());
        assert_eq!(r.state(), state::HOLDING, "command {code}: stopped, not a grip of nothing");
        assert_eq!(r.faults() & fault::STALL, 0, "no stall at the end: {:x}", r.faults());
        assert_eq!(r.hand().status(12), 0, "stall state");
    }
}

/// The soft end stops bound the drive, not only the command: a full-speed stroke, and a
/// reversal ordered inside the open zone (the drive still decelerating towards the stop
/// behind it), never reach either hard stop and never draw a stall's current, in both grips.
/// The oracle is the plant's own finger and current. Before the zone bounded the drive at
/// once, the deceleration slew (5 per mille a ms) met the open stop at 64 to 87 %, 7 to
/// 14 A into a stalled motor (tests/scenarios/regressions/lateral_release_into_the_open_stop.toml).
#[test]
fn no_stroke_or_reversal_reaches_a_hard_stop_at_speed() {
    for (thumb_deg, reverse_in_zone) in [(0.0, false), (90.0, false), (0.0, true), (90.0, true)] {
        let mut r = Rig::new();
        r.start();
        r.hand().plant.move_thumb(thumb_deg);
        r.run_ms(500);
        let stall_a = r.hand().plant.p.battery_full_v / r.hand().plant.p.resistance_ohm;
        let (lo, hi) = r.hand().plant.finger_range();
        let mut worst_a: f64 = 0.0;
        let (mut nearest_lo, mut nearest_hi) = (f64::MAX, f64::MAX);
        let mut reversed = false;
        // (It starts at the open stop: the open side counts from the first opening on.)
        for (phase, (code, ms)) in [(cmd::CLOSE, 900), (cmd::OPEN, 900), (cmd::CLOSE, 900)].into_iter().enumerate() {
            for t in 0..ms {
                let at_hi = hi - r.hand().plant.finger_rad;
                if reverse_in_zone && code == cmd::OPEN && !reversed && at_hi < 2.0f64.to_radians() {
                    reversed = true; // 2 deg short of the open stop, within its 3 deg zone
                }
                if t % 50 == 0 || reversed && t % 50 == 1 {
                    let c = if reversed && code == cmd::OPEN { cmd::CLOSE } else { code };
                    r.command(c, 1000, 0, 0);
                }
                r.run_ms(1);
                let p = &r.hand().plant;
                worst_a = worst_a.max(p.current_a.abs());
                nearest_lo = nearest_lo.min(p.finger_rad - lo);
                if phase > 0 {
                    nearest_hi = nearest_hi.min(hi - p.finger_rad);
                }
            }
        }
        let case = format!("thumb {thumb_deg} deg, reversal in the zone {reverse_in_zone}");
        assert!(!reverse_in_zone || reversed, "{case}: the reversal was ordered");
        println!(
            "{case}: nearest the stops {:.2} / {:.2} deg, worst current {worst_a:.2} A of a {stall_a:.1} A stall",
            nearest_lo.to_degrees(),
            nearest_hi.to_degrees()
        );
        assert!(nearest_lo > 0.0 && nearest_hi > 0.0, "{case}: a hard stop met");
        assert!(worst_a < 0.25 * stall_a, "{case}: {worst_a:.2} A, a stall's current");
        assert_eq!(r.faults(), 0, "{case}: {:x}", r.faults());
    }
}

#[test]
fn acceleration_is_slew_limited_and_a_reversal_goes_through_zero() {
    let mut r = Rig::new();
    r.start();
    r.hand().trace = Some(vec![]);
    r.stream(cmd::CLOSE, 1000, 0, 0, 200);
    r.stream(cmd::OPEN, 1000, 0, 0, 300);
    let mut duty: Vec<i32> = r.hand().trace.take().unwrap().iter().map(|p| p.duty_permille as i32).collect();
    // The closing from rest starts with the trip's test pulse, a tick alone.
    let pulses: Vec<usize> = (0..duty.len() - 1)
        .filter(|&i| duty[i] == PULSE_PERMILLE as i32 && (i == 0 || duty[i - 1] == 0) && duty[i + 1] == 0)
        .collect();
    assert_eq!(pulses.len(), 1, "one closing from rest, one test: {pulses:?}");
    assert!(duty[..pulses[0]].iter().all(|&d| d == 0), "the pulse comes before any drive");
    duty[pulses[0]] = 0;
    // A bus command: up to full speed in 100 ms (10 per mille a tick); down at the tuned
    // deceleration (50 per mille per 10 ms: 5 a tick), through zero on the reversal.
    let mut fastest_rise = 0;
    for w in duty.windows(2) {
        let (a, b) = (w[0], w[1]);
        if b.abs() > a.abs() {
            assert!(b.abs() - a.abs() <= 10, "rising at most 10 per mille a tick: {a} -> {b}");
            fastest_rise = fastest_rise.max(b.abs() - a.abs());
        } else {
            assert!(a.abs() - b.abs() <= 5, "falling at most 5 per mille a tick: {a} -> {b}");
        }
        assert!(!(a > 0 && b < 0), "never across zero in one tick");
    }
    assert_eq!(fastest_rise, 10, "the bus ramp, not the EMG slew");
    assert!(duty.iter().any(|&d| d < 0));
}

#[test]
fn a_grip_at_target_force_stops_the_motor_and_holds_with_no_current() {
    let mut r = Rig::new();
    r.start();
    r.hand().plant.set_object(object(50.0, 5.0));
    r.stream(cmd::FORCE, 1000, 0, 250, 1200);
    let f = r.hand().plant.grip_force_n;
    // Under the target by the estimate's margin: it takes the gear efficiency 15 % high
    // (0x2800:6), the measured motor constant 3 % high, and stops at 0.97 of the target.
    assert!((0.78 * 25.0..=25.0).contains(&f), "held {f} N");
    assert_eq!(r.state(), state::GRIPPING);
    assert_eq!(r.duty(), 0);
    assert!(r.hand().plant.current_a.abs() < 0.01, "the worm gear holds");
    let reported = r.hand().status(4) as f64 / 10.0;
    assert!((reported - f).abs() < 2.0, "status reports the force held: {reported}");
    r.run_ms(2000);
    assert!((r.hand().plant.grip_force_n - f).abs() < 0.1, "still held");
}

/// A grip made holds while the master repeats the same command (it streams every 50 ms):
/// the plant's force stays where it was. A different command starts a new grip, which
/// squeezes on towards its own limit.
#[test]
fn a_repeated_command_holds_the_grip_and_a_new_one_starts_another() {
    let mut r = Rig::new();
    r.start();
    r.hand().plant.set_object(object(50.0, 5.0));
    r.stream(cmd::FORCE, 1000, 0, 150, 1200);
    assert_eq!(r.state(), state::GRIPPING);
    let held = r.hand().plant.grip_force_n;
    assert!(held > 10.0, "a grip at 15 N: {held} N");
    for t in 0..1000 {
        if t % 50 == 0 {
            r.command(cmd::FORCE, 1000, 0, 150);
        }
        r.run_ms(1);
        assert_eq!(r.duty(), 0, "the repeated command holds ({t} ms)");
    }
    assert!((r.hand().plant.grip_force_n - held).abs() < 0.1, "{held} N held");
    r.stream(cmd::CLOSE, 1000, 0, 0, 1200);
    let f = r.hand().plant.grip_force_n;
    assert!(f > held + 10.0, "a close grips on to the tuned maximum (40 N): {f} N after {held} N");
    assert_eq!(r.state(), state::GRIPPING);
}

/// The squeeze speed (0x2100:9) sets how fast the hand squeezes after the contact: the
/// slowest takes far longer from the contact to the grip than the default; the fastest no
/// longer (above the default the impact bound of the force limit caps the speed here).
#[test]
fn the_squeeze_speed_sets_how_fast_a_grip_tightens() {
    let squeeze_ms = |permille: u16| {
        let mut r = Rig::new();
        r.unlock();
        r.sdo_write(0x2100, 9, &permille.to_le_bytes()).unwrap();
        r.start();
        r.hand().plant.set_object(object(50.0, 2.0));
        let (mut contact, mut t) = (None, 0u64);
        while r.state() != state::GRIPPING {
            if t % 50 == 0 {
                r.command(cmd::FORCE, 1000, 0, 300);
            }
            r.run_ms(1);
            t += 1;
            if contact.is_none() && r.hand().plant.grip_force_n > 0.5 {
                contact = Some(t);
            }
            assert!(t < 5000, "no grip at {permille} per mille");
        }
        t - contact.expect("a contact")
    };
    let (slow, default, fast) = (squeeze_ms(10), squeeze_ms(150), squeeze_ms(1000));
    println!("contact to grip: {slow} ms at 10 per mille, {default} ms at 150, {fast} ms at 1000");
    assert!(slow > 2 * default && default >= fast, "{slow} {default} {fast}");
}

/// A stop commanded just before the contact: the drive's deceleration ramp would carry the
/// fingers on into the object; at the contact the drive stops at once instead, so the object
/// gets the contact's force, not the grip's.
#[test]
fn a_contact_during_a_commanded_stop_stops_the_drive_at_once() {
    let peak = |stop_before_mm: f64| {
        let mut r = Rig::new();
        r.start();
        r.hand().plant.set_object(object(50.0, 5.0));
        let mut t = 0u64;
        while r.aperture_mm() > 50.0 + stop_before_mm {
            if t % 50 == 0 {
                r.command(cmd::CLOSE, 1000, 0, 0);
            }
            r.run_ms(1);
            t += 1;
            assert!(t < 2000);
        }
        let mut peak = 0.0f64;
        for t in 0..600 {
            if t % 50 == 0 {
                r.command(cmd::STOP, 0, 0, 0);
            }
            r.run_ms(1);
            peak = peak.max(r.hand().plant.grip_force_n);
        }
        peak
    };
    let touched = peak(8.0);
    println!("a stop 8 mm before a 50 mm object: {touched:.1} N (the tuned maximum is 40 N)");
    assert!(touched > 0.5, "the ramp carried the fingers to the object: {touched} N");
    assert!(touched < 0.3 * 40.0, "stopped at the contact: {touched} N");
}

#[test]
fn the_force_never_exceeds_the_tuned_maximum_whatever_the_object() {
    for k in [1.0, 5.0, 50.0, 1000.0] {
        let mut r = Rig::new();
        r.start();
        r.hand().plant.set_object(object(40.0, k));
        r.hand().trace = Some(vec![]);
        r.stream(cmd::FORCE, 1000, 0, 1500, 1500); // asks 150 N; the opposed maximum is 40 N
        let peak = r.hand().trace.take().unwrap().iter().map(|p| p.force_n).fold(0.0, f64::max);
        assert!(peak <= 40.0, "k {k}: {peak} N");
        // A soft 40 mm object can give at most k_eff x 40 mm; stiffer ones reach the limit,
        // less the estimate's margin for the drive train's tolerances.
        if k >= 5.0 {
            assert!(peak > 0.78 * 40.0, "k {k}: a useful grip, {peak} N");
        }
    }
}

/// With the current reading 20 % low, the squeeze would go on to 1.2 times the limit by the
/// reading: the over-current trip, on the shunt's own chain, ends it where a sound reading
/// would have (both aim at the stop's fraction of the estimate's top). The plant's force
/// within 4 % of the limit of the sound hand's grip, and the trip seen to fire.
#[test]
fn the_trip_ends_a_squeeze_where_a_sound_current_reading_would() {
    let grip = |fault: Option<SensorFault>| {
        let mut r = Rig::new();
        r.start();
        r.hand().plant.set_object(Some(Object::rigid(40.0)));
        r.hand().plant.set_sensor_fault(Sensor::Current, fault);
        let mut tripped = false;
        for t in 0..1500 {
            if t % 50 == 0 {
                r.command(cmd::FORCE, 1000, 0, 150);
            }
            r.run_ms(1);
            tripped |= r.hand().plant.tripped;
        }
        assert_eq!((r.state(), r.faults()), (state::GRIPPING, 0), "a grip, no fault seen");
        (r.hand().plant.peak_force_n, tripped)
    };
    let (sound, _) = grip(None);
    let (low, tripped) = grip(Some(SensorFault::Offset(-0.2)));
    println!("a 15 N grip on a rigid object: {sound:.2} N with a sound reading, {low:.2} N with it 20 % low");
    assert!(tripped, "the trip ended the squeeze");
    assert!((low - sound).abs() < 0.04 * 15.0, "{low:.2} N against {sound:.2} N");
}

/// A trip that can no longer fire (here its comparator's input open) would stay hidden
/// until the current reading failed too. The test pulse before a closing from rest finds
/// it: EMCY 0x5010, the fault, and no closing (the plant's fingers do not move) until a
/// reset; opening still works. Repaired, the reset lets the hand close again.
#[test]
fn a_trip_that_cannot_fire_is_found_by_its_test_and_closing_is_refused() {
    let mut r = Rig::new();
    r.start();
    // Half closed with a sound trip, and at rest.
    r.stream(cmd::CLOSE, 1000, 0, 0, 200);
    r.stream(cmd::STOP, 0, 0, 0, 300);
    assert_eq!(r.faults(), 0);
    r.hand().plant.set_sensor_fault(Sensor::Trip, Some(SensorFault::Open));
    let before = r.aperture_mm();
    assert!(before < 90.0, "{before} mm");
    r.hand().trace = Some(vec![]);
    r.stream(cmd::CLOSE, 1000, 0, 0, 500);
    // The EMCY goes out in the tick the fault is found, not a tick later.
    let found = r.hand().trace.take().unwrap().iter().find(|p| p.faults & fault::TRIP_TEST != 0).map(|p| p.t_us);
    let found = found.expect("the fault is found");
    let sent = r
        .master()
        .frames_from(0x090)
        .find(|(_, f)| f.data()[..2] == emcy_code::TRIP_TEST.to_le_bytes())
        .map(|(t, _)| *t);
    let sent = sent.expect("its EMCY");
    assert!(sent >= found && sent < found + 1000, "EMCY at {sent} us, the fault at {found} us");
    assert!(r.emcy_codes().contains(&emcy_code::TRIP_TEST), "{:x?}", r.emcy_codes());
    assert_ne!(r.faults() & fault::TRIP_TEST, 0);
    assert_eq!(r.state(), state::FAULT);
    assert!((r.aperture_mm() - before).abs() < 0.2, "no closing: {before} -> {} mm", r.aperture_mm());
    r.stream(cmd::OPEN, 1000, 0, 0, 100);
    let opened = r.aperture_mm();
    assert!(opened > before + 2.0, "opening allowed: {before} -> {opened} mm");
    r.stream(cmd::CLOSE, 1000, 0, 0, 300);
    assert!(r.aperture_mm() > opened - 0.2, "still refused: {opened} -> {} mm", r.aperture_mm());
    // Repaired, and the node reset: the test passes at the next closing.
    r.hand().plant.set_sensor_fault(Sensor::Trip, None);
    r.send(0, &[0x81, HAND]);
    r.run_ms(50);
    r.start();
    r.stream(cmd::CLOSE, 1000, 0, 0, 300);
    assert_eq!(r.faults() & fault::TRIP_TEST, 0, "{:x}", r.faults());
    assert!(r.aperture_mm() < opened - 20.0, "closing: {} mm", r.aperture_mm());
}

#[test]
fn the_lateral_grip_has_its_own_maximum() {
    let mut r = Rig::new();
    r.start();
    r.hand().plant.move_thumb(90.0);
    r.run_ms(500);
    assert_eq!(r.hand().status(2) as u8, grip_mode::LATERAL);
    // A free close and open first: the hand measures its motor's constant on the way (the
    // first grip after power-up, before it has, keeps the constant's whole tolerance).
    r.stream(cmd::CLOSE, 1000, 0, 0, 600);
    r.stream(cmd::OPEN, 1000, 0, 0, 600);
    let ke = r.hand().hand.measured_motor_constant().expect("measured") as f64;
    let true_kt = r.hand().plant.p.kt_nm_per_a;
    assert!((ke / true_kt - 1.0).abs() < 0.05, "measured {ke} V.s/rad, the plant's {true_kt}");
    r.hand().plant.set_object(object(20.0, 5.0));
    r.hand().trace = Some(vec![]);
    r.stream(cmd::CLOSE, 1000, 0, 0, 1000);
    let peak = r.hand().trace.take().unwrap().iter().map(|p| p.force_n).fold(0.0, f64::max);
    // (0.77 of it since the estimate no longer takes a squeeze's drive steps for the rotor's
    // acceleration: the price of a plant at its tolerance edge kept within the bound; 0.74
    // since its kinematics window covers the angle sensors' calibration bands, 1.5 deg, where
    // the lateral grip's force per N.m climbs steeply: the price of every calibration value
    // in its band kept within the bound, issue 30.)
    assert!(peak <= 30.0 && peak > 0.72 * 30.0, "lateral maximum 30 N: {peak}");
}

/// The tuned maximum closing speed (0x2100:3, here half the opening one) bounds every
/// closing command: close, grip at force and go to aperture, at full speed and at 30 %
/// (the commanded speed is a fraction of the tuned maximum).
#[test]
fn the_tuned_closing_speed_bounds_every_closing_command() {
    for (code, speed, aperture_dmm, force_dn) in [
        (cmd::CLOSE, 1000, 0, 0),
        (cmd::FORCE, 1000, 0, 250),
        (cmd::APERTURE, 1000, 200, 0),
        (cmd::CLOSE, 300, 0, 0),
        (cmd::APERTURE, 300, 200, 0),
    ] {
        let limit = (500 * speed as u32 / 1000) as i16;
        let mut r = Rig::new();
        r.unlock();
        r.sdo_write(0x2100, 3, &500u16.to_le_bytes()).unwrap();
        r.start();
        let mut top = 0;
        for t in 0..250 {
            if t % 50 == 0 {
                r.command(code, speed, aperture_dmm, force_dn);
            }
            r.run_ms(1);
            top = top.max(r.duty());
        }
        assert!(
            (limit * 9 / 10..=limit).contains(&top),
            "command {code} at {speed}: the drive reached {top} per mille, the limit is {limit}"
        );
    }
}

#[test]
fn go_to_aperture_reaches_the_target() {
    let mut r = Rig::new();
    r.start();
    r.stream(cmd::APERTURE, 1000, 500, 0, 1000);
    assert!((r.aperture_mm() - 50.0).abs() < 1.5, "{}", r.aperture_mm());
    r.stream(cmd::APERTURE, 1000, 800, 0, 1000);
    assert!((r.aperture_mm() - 80.0).abs() < 1.5, "{}", r.aperture_mm());
}

#[test]
fn closing_with_the_thumb_between_positions_is_refused_with_an_emcy() {
    let mut r = Rig::new();
    r.start();
    r.hand().plant.move_thumb(45.0);
    r.run_ms(300);
    assert_eq!(r.hand().status(2) as u8, grip_mode::UNKNOWN);
    r.stream(cmd::CLOSE, 1000, 0, 0, 300);
    assert!(r.aperture_mm() > 99.0, "did not close");
    assert_ne!(r.faults() & fault::THUMB_INVALID, 0);
    assert!(r.emcy_codes().contains(&emcy_code::THUMB_INVALID));
}

/// With the thumb between its positions, a "go to aperture" that closes is a closing and is
/// refused; one that opens, and a stop, are not closings and raise no fault.
#[test]
fn with_the_thumb_between_positions_an_aperture_command_may_open_but_not_close() {
    let mut r = Rig::new();
    r.start();
    r.stream(cmd::APERTURE, 1000, 500, 0, 1000);
    assert!((r.aperture_mm() - 50.0).abs() < 1.5, "{}", r.aperture_mm());
    r.hand().plant.move_thumb(45.0);
    r.stream(cmd::STOP, 0, 0, 0, 300);
    assert_eq!(r.hand().status(2) as u8, grip_mode::UNKNOWN);
    assert_eq!(r.faults() & fault::THUMB_INVALID, 0, "a stop is no closing");
    r.stream(cmd::APERTURE, 1000, 300, 0, 500);
    assert!(r.aperture_mm() > 49.0, "did not close to 30 mm: {}", r.aperture_mm());
    assert_ne!(r.faults() & fault::THUMB_INVALID, 0);
    r.stream(cmd::APERTURE, 1000, 800, 0, 1000);
    assert!((r.aperture_mm() - 80.0).abs() < 1.5, "opened to 80 mm: {}", r.aperture_mm());
    assert_eq!(r.faults() & fault::THUMB_INVALID, 0, "an opening is no closing");
}

#[test]
fn a_thumb_snapping_back_from_lateral_while_gripping_is_detected() {
    // A weak detent (a worn spring blade): the glove and the grip force push the thumb out.
    let mut r = Rig::with_params(PlantParams { indexing_torque_nm: 0.25, ..PlantParams::default() });
    r.start();
    r.hand().plant.move_thumb(90.0);
    r.run_ms(500);
    r.hand().plant.set_object(object(20.0, 5.0));
    r.stream(cmd::CLOSE, 1000, 0, 0, 1500);
    assert_ne!(r.faults() & fault::THUMB_SNAPPED, 0, "faults {:x}", r.faults());
    assert!(r.emcy_codes().contains(&emcy_code::THUMB_SNAPPED));
}

#[test]
fn a_stall_at_an_end_stop_turns_the_motor_off_with_an_emcy() {
    let mut r = Rig::new();
    r.unlock();
    // A force limit the motor cannot reach on a rigid object: it stalls. (At the end stops the
    // soft end-stop zones bring the fingers to rest without a stall.)
    r.sdo_write(0x2100, 1, &1000u16.to_le_bytes()).unwrap();
    r.start();
    r.hand().plant.set_object(object(50.0, 1000.0));
    r.stream(cmd::CLOSE, 1000, 0, 0, 900);
    assert!(r.emcy_codes().contains(&emcy_code::STALL), "{:x?}", r.emcy_codes());
    assert_eq!(r.duty(), 0);
    assert_eq!(r.state(), state::STALLED, "a stall is shown as one, not as a fault");
    assert!(r.hand().node.of::<0x2700, 4>() >= 1, "stall counted");
}

#[test]
fn overheating_stops_closing_with_emcy_4210_and_release_still_opens() {
    let mut r = Rig::new();
    r.unlock();
    r.sdo_write(0x2400, 9, &5i16.to_le_bytes()).unwrap(); // hysteresis 0.5 degC
    r.sdo_write(0x2400, 7, &215i16.to_le_bytes()).unwrap(); // rotor limit 21.5 degC
    r.sdo_write(0x2100, 1, &1000u16.to_le_bytes()).unwrap();
    r.start();
    r.hand().plant.set_object(object(50.0, 1000.0));
    r.stream(cmd::CLOSE, 1000, 0, 0, 3000);
    assert!(r.emcy_codes().contains(&emcy_code::TEMPERATURE), "{:x?}", r.emcy_codes());
    assert_ne!(r.faults() & fault::ROTOR_HOT, 0);
    // The status shows the model's rotor temperature in 0.1 degC: the plant's own, within
    // the model's error.
    let (shown, rotor) = (r.hand().status(10) as u16 as i16 as f64 / 10.0, r.hand().plant.rotor_c);
    // The temperature EMCY carries the rotor's and the stator's temperatures (degC, i16).
    let info = r.master().frames_from(0x090).find(|(_, f)| f.data()[..2] == emcy_code::TEMPERATURE.to_le_bytes());
    let info = info
        .map(|(_, f)| [i16::from_le_bytes([f.data()[3], f.data()[4]]), i16::from_le_bytes([f.data()[5], f.data()[6]])]);
    let [rotor_info, stator_info] = info.expect("EMCY 0x4210");
    let stator = r.hand().plant.stator_c;
    assert!((rotor_info as f64 - rotor).abs() < 2.0, "EMCY rotor {rotor_info} degC, the plant's {rotor:.1}");
    assert!((stator_info as f64 - stator).abs() < 2.0, "EMCY stator {stator_info} degC, the plant's {stator:.1}");
    let ambient = r.hand().plant.p.ambient_c;
    assert!(
        rotor > ambient + 0.2 && (shown - rotor).abs() < 0.5,
        "rotor shown at {shown} degC, the plant's {rotor:.2}"
    );
    // The object taken away and the stall's hold undone by a short release (a reversal):
    // nothing but the thermal fault stops the closing now.
    r.hand().plant.set_object(None);
    r.stream(cmd::RELEASE, 300, 0, 0, 200);
    let before = r.aperture_mm();
    r.stream(cmd::CLOSE, 1000, 0, 0, 1000);
    assert_ne!(r.faults() & fault::ROTOR_HOT, 0, "still hot");
    assert!(r.aperture_mm() > before - 0.2, "closing refused: {before} -> {} mm", r.aperture_mm());
    r.stream(cmd::RELEASE, 1000, 0, 0, 1000);
    assert!(r.aperture_mm() > 99.0, "release works in a thermal fault");
}

#[test]
fn undervoltage_stops_with_emcy_3100_after_the_filter() {
    let mut r = Rig::new();
    // The pack drains to about 6.8 V, in steps a good battery reading can follow (a jump of
    // 1.6 V in a tick is a battery sensor's fault, not the pack's).
    let full = r.hand().plant.charge_ah;
    for i in 1..=40 {
        r.hand().plant.charge_ah = full + (0.2 - full) * i as f64 / 40.0;
        r.run_ms(5);
    }
    r.start();
    r.run_ms(30_000);
    assert_eq!(r.faults() & fault::UNDERVOLTAGE, 0, "the 30 s filter rides through");
    r.run_ms(90_000);
    assert_ne!(r.faults() & fault::UNDERVOLTAGE, 0);
    assert!(r.emcy_codes().contains(&emcy_code::UNDERVOLTAGE));
    assert_eq!(r.faults() & fault::SENSOR_ANY, 0, "a low pack is no sensor fault");
    r.stream(cmd::CLOSE, 1000, 0, 0, 500);
    assert!(r.aperture_mm() > 99.0, "closing refused");
}

#[test]
fn master_heartbeat_loss_stops_within_one_tick_and_needs_a_fresh_command() {
    let mut r = Rig::new();
    r.unlock();
    // No command timeout within the test (off is refused while the master is watched): the
    // heartbeat alone.
    r.sdo_write(0x2100, 5, &10_000u16.to_le_bytes()).unwrap();
    r.start();
    r.stream(cmd::CLOSE, 300, 0, 0, 300);
    assert!(r.duty() > 0);
    // The master goes silent; the hand watches it at 500 ms.
    r.master().heartbeat_us = None;
    let (mut stopped_at, mut lost_at, mut speed_at_stop, mut speed_after_stop) = (None, None, None, None);
    for _ in 0..800 {
        r.run_ms(1);
        let lost = r.hand().events.iter().find(|(_, e)| matches!(e, myohand_device::Event::HeartbeatLost { .. }));
        if lost_at.is_none() {
            lost_at = lost.map(|(t, _)| *t);
        }
        if stopped_at.is_none() && r.duty() == 0 {
            stopped_at = Some(r.now_us());
            speed_at_stop = Some(r.hand().plant.motor_rad_s);
        }
        if stopped_at.is_some_and(|t| r.now_us() == t + 10_000) {
            speed_after_stop = Some(r.hand().plant.motor_rad_s);
        }
    }
    let (lost, stop) = (lost_at.expect("loss detected"), stopped_at.expect("stopped"));
    assert!(stop >= lost && stop - lost <= 1000, "stop {stop} within one tick of the loss {lost}");
    let (w_at_stop, w_after) = (speed_at_stop.expect("stopped"), speed_after_stop.expect("10 ms after"));
    // The bridge brakes the rotor (a coasting one would lose only its friction's speed).
    assert!(w_at_stop > 100.0 && w_after < 0.05 * w_at_stop, "rotor {w_at_stop:.0} rad/s, 10 ms after {w_after:.1}");
    assert!(r.emcy_codes().contains(&0x8130));
    assert_ne!(r.faults() & fault::MASTER_LOST, 0);
    // The master comes back: nothing moves until it sends a fresh command.
    r.master().heartbeat_us = Some(100_000);
    r.run_ms(300);
    let a = r.aperture_mm();
    r.run_ms(300);
    assert!((r.aperture_mm() - a).abs() < 0.01);
    r.send(0, &[0x01, HAND]);
    r.stream(cmd::CLOSE, 300, 0, 0, 300);
    assert!(r.aperture_mm() < a - 1.0, "moves again");
}

#[test]
fn a_command_timeout_stops_and_holds_with_an_emcy() {
    let mut r = Rig::new();
    r.start();
    r.command(cmd::CLOSE, 200, 0, 0);
    r.run_ms(250);
    assert!(r.duty() > 0);
    r.run_ms(100);
    assert_eq!(r.duty(), 0, "300 ms without a command");
    assert_ne!(r.faults() & fault::COMMAND_TIMEOUT, 0);
    assert!(r.emcy_codes().contains(&emcy_code::COMMAND_TIMEOUT));
    r.stream(cmd::CLOSE, 200, 0, 0, 200);
    assert!(r.duty() > 0, "a fresh command resumes");
    assert_eq!(r.faults() & fault::COMMAND_TIMEOUT, 0);
}

#[test]
fn release_works_while_the_master_is_lost() {
    let mut r = Rig::new();
    r.start();
    r.stream(cmd::CLOSE, 1000, 0, 0, 800);
    r.master().heartbeat_us = None;
    r.run_ms(700);
    assert_ne!(r.faults() & fault::MASTER_LOST, 0);
    // A tool releases by SDO (the node fell back to pre-operational: no PDOs).
    r.sdo_write(0x2000, 1, &[cmd::RELEASE]).unwrap();
    r.run_ms(1000);
    assert!(r.aperture_mm() > 99.0, "{}", r.aperture_mm());
}

#[test]
fn a_sensor_fault_stops_everything_even_release() {
    let mut r = Rig::new();
    r.start();
    r.stream(cmd::CLOSE, 1000, 0, 0, 200);
    r.hand().plant.finger_sensor_broken = true;
    r.run_ms(2);
    assert_eq!(r.duty(), 0);
    assert!(r.emcy_codes().contains(&emcy_code::SENSOR));
    r.stream(cmd::RELEASE, 1000, 0, 0, 300);
    assert_eq!(r.duty(), 0);
    assert_eq!(r.state(), state::FAULT);
}

/// By EMG, a grip holds while the patient keeps contracting; relaxing and contracting again
/// starts a new grip (the drive runs again), as a new bus command does.
#[test]
fn an_emg_grip_holds_and_a_new_contraction_grips_again() {
    let mut r = Rig::new();
    r.unlock();
    r.sdo_write(0x2200, 1, &[1]).unwrap();
    r.start();
    r.hand().plant.set_object(object(50.0, 5.0));
    r.hand().plant.emg = (600, 0);
    r.run_ms(1500);
    assert_eq!(r.state(), state::GRIPPING);
    let held = r.hand().plant.grip_force_n;
    let mut duties = vec![];
    for _ in 0..500 {
        r.run_ms(1);
        duties.push(r.duty());
    }
    assert!(duties.iter().all(|&d| d == 0), "the contraction held on: the grip holds");
    r.hand().plant.emg = (0, 0);
    r.run_ms(200);
    r.hand().plant.emg = (600, 0);
    let mut again = false;
    for _ in 0..300 {
        r.run_ms(1);
        again |= r.duty() > 0;
    }
    assert!(again, "a new contraction drives again");
    assert!(r.hand().plant.grip_force_n >= held - 0.1, "{} N after {held} N", r.hand().plant.grip_force_n);
}

#[test]
fn two_site_emg_closes_and_opens() {
    let mut r = Rig::new();
    r.unlock();
    r.sdo_write(0x2200, 1, &[1]).unwrap();
    r.start();
    r.hand().plant.emg = (500, 0);
    r.run_ms(800);
    assert!(r.aperture_mm() < 30.0, "closed by the close electrode: {}", r.aperture_mm());
    r.hand().plant.emg = (0, 400);
    r.run_ms(1000);
    assert!(r.aperture_mm() > 99.0);
}

#[test]
fn tuning_entries_are_checked_for_consistency() {
    let mut r = Rig::new();
    r.unlock();
    // Each entry against its partner: a value that breaks the order is refused (0x06090036)
    // and changes nothing, at the boundary itself; the entry's own value is accepted.
    // (entry, partner, the entry must stay below the partner)
    type Entry = (u16, u8);
    let pairs: [(Entry, Entry, bool); 6] = [
        ((0x2200, 2), (0x2200, 4), true),  // close dead zone < close full scale
        ((0x2200, 3), (0x2200, 5), true),  // open dead zone < open full scale
        ((0x2200, 4), (0x2200, 2), false), // close full scale > close dead zone
        ((0x2200, 5), (0x2200, 3), false), // open full scale > open dead zone
        ((0x2400, 6), (0x2400, 5), false), // stator limit above the ambient
        ((0x2400, 7), (0x2400, 5), false), // rotor limit above the ambient
    ];
    for ((i, s), (pi, ps), below) in pairs {
        let own = r.hand().node.get(i, s).unwrap();
        let partner = r.hand().node.get(pi, ps).unwrap();
        let two = |v: u32| (v as u16).to_le_bytes();
        assert_eq!(r.sdo_write(i, s, &two(partner)), Err(0x0609_0036), "0x{i:04X}:{s} at 0x{pi:04X}:{ps}'s value");
        let beyond = if below { partner as i32 + 1 } else { partner as i16 as i32 - 1 };
        assert_eq!(r.sdo_write(i, s, &two(beyond as u32)), Err(0x0609_0036), "0x{i:04X}:{s} beyond its partner");
        assert_eq!(r.hand().node.get(i, s), Some(own), "0x{i:04X}:{s} unchanged");
        assert_eq!(r.sdo_write(i, s, &two(own)), Ok(()), "0x{i:04X}:{s} at its own value");
    }
    // The thumb's detents (0x2600:9 below 0x2600:10) are the unit's calibration: their
    // bands lie apart, so no pair of values in range breaks the order (the check stays).
    use myohand_od::table::band::{THUMB_LATERAL_MIN, THUMB_OPPOSED_MAX};
    assert!(THUMB_OPPOSED_MAX.1 < THUMB_LATERAL_MIN.0);
}

#[test]
fn usage_statistics_count_grip_cycles_and_direction_changes() {
    let mut r = Rig::new();
    r.start();
    r.hand().plant.set_object(object(50.0, 5.0));
    for _ in 0..3 {
        r.stream(cmd::CLOSE, 1000, 0, 0, 700);
        r.stream(cmd::OPEN, 1000, 0, 0, 700);
    }
    assert_eq!(r.hand().node.of::<0x2700, 1>(), 3, "grip cycles");
    assert!(r.hand().node.of::<0x2700, 2>() >= 5, "direction changes");
    assert!(r.hand().node.of::<0x2700, 3>() >= 4, "operating seconds");
    assert!(r.hand().node.of::<0x2700, 7>() > 300, "highest force");
}

#[test]
fn statistics_are_stored_at_most_once_per_interval() {
    let mut r = Rig::new();
    r.start();
    let written = |r: &mut Rig| r.hand().node.storage().device.written;
    let before = written(&mut r);
    // An hour of heavy use: a grip cycle every 4 s.
    for _ in 0..900 {
        r.stream(cmd::CLOSE, 1000, 0, 0, 2000);
        r.stream(cmd::OPEN, 1000, 0, 0, 2000);
    }
    let bytes = written(&mut r) - before;
    // The persistent group's record as the store writes it.
    let mut buf = [0u8; 512];
    let len = r.hand().node.values().serialize(myohand_od::Storage::Persistent, &mut buf);
    let records = bytes / myohand_device::storage::record_size(len);
    assert!(records <= 5, "a record per 15 min at most: {records} records, {bytes} bytes");
    assert!(bytes > 0, "but stored");
}

#[test]
fn storage_never_touches_the_flash_while_the_motor_moves() {
    // Stores asked for at the worst moments: mid-closing, mid-opening, repeatedly, with the
    // statistics due every 5 minutes of an hour's heavy use. Every flash operation happens
    // on a tick whose drive is off and has been for the rotor to stop, one a tick at most.
    let mut r = Rig::new();
    r.unlock();
    r.sdo_write(0x2700, 9, &300u16.to_le_bytes()).unwrap();
    r.start();
    r.hand().plant.set_object(object(50.0, 5.0));
    r.hand().trace = Some(vec![]);
    let mut ops_at: Vec<(u64, u64)> = vec![];
    let mut last_ops = r.hand().node.storage().device.ops;
    let store = myohand_od::table::STORE_SIGNATURE.to_le_bytes();
    for cycle in 0..900 {
        for (code, ms) in [(cmd::CLOSE, 2000), (cmd::OPEN, 2000)] {
            r.command(code, 1000, 0, 0);
            for t in 0..ms {
                if t % 100 == 0 {
                    r.command(code, 1000, 0, 0);
                }
                if cycle % 50 == 0 && t == 150 {
                    r.unlock();
                    r.sdo_write(0x1010, 1, &store).unwrap(); // while it moves
                }
                r.run_ms(1);
                let ops = r.hand().node.storage().device.ops;
                if ops != last_ops {
                    ops_at.push((r.now_us(), ops - last_ops));
                    last_ops = ops;
                }
            }
        }
        if let Some(tr) = r.hand().trace.as_mut() {
            // Keep the last 50 ms of drive history for the checks below.
            let keep = tr.len().saturating_sub(50);
            if cycle % 10 == 9 {
                tr.drain(..keep);
            }
        }
        if cycle % 10 == 9 {
            let tr = r.hand().trace.clone().unwrap();
            for (at, n) in ops_at.drain(..) {
                assert_eq!(n, 1, "one flash operation a tick");
                let recent: Vec<i16> =
                    tr.iter().filter(|p| p.t_us + 20_000 >= at && p.t_us < at).map(|p| p.duty_permille).collect();
                assert!(recent.iter().all(|&d| d == 0), "a flash operation at {at} us with the drive at {recent:?}");
            }
        }
    }
    let s = r.hand().node.storage();
    assert!(s.commits >= 12 + 18, "the statistics every 5 min and the 0x1010 stores got through: {}", s.commits);
}
