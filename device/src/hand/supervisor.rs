//! Plausibility of every sensor the force limit relies on: each reading is checked against
//! its range, its rate of change and the motor's physics, and a reading that fails is a
//! sensor fault that holds until the hand is reset (NMT reset node or power cycle).
//!
//! | sensor | range | rate | cross-check |
//! |---|---|---|---|
//! | finger | rails, 15 deg beyond the stroke | faster than twice the motor's no-load speed | frozen while the motor, by its voltage and current, must turn |
//! | current | the rail | - | a driven motor draws at least its friction current; a stalled one at least `d V / R`; a motor at rest draws none |
//! | battery | the lowest plausible reading, 10 % over full charge | a step not explained by the pack's sag |  |
//! | thumb | rails, 15 deg beyond its travel | faster than a hand can turn it | |
//! | temperature | rails, -20..70 degC | faster than the housing can change | |
//! | EMG (when it commands) | the rail: an electrode off the skin saturates | | |
//!
//! A slow drift that stays within these bounds goes unseen; docs/safety.md gives what it can
//! do to the force and why the estimate's design bounds it.

/// A sensor fault, one bit per sensor (the order of 0x2001:9's sensor bits).
pub mod sensor {
    pub const FINGER: u8 = 1 << 0;
    pub const CURRENT: u8 = 1 << 1;
    pub const BATTERY: u8 = 1 << 2;
    pub const THUMB: u8 = 1 << 3;
    pub const TEMPERATURE: u8 = 1 << 4;
    pub const EMG: u8 = 1 << 5;
}

/// One tick's readings, calibrated, and the raw counts the rails are judged on.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Readings {
    pub current_a: f32,
    pub vbat: f32,
    pub finger_deg: f32,
    pub thumb_deg: f32,
    pub temperature_c: f32,
    pub current_counts: u16,
    pub finger_counts: u16,
    pub thumb_counts: u16,
    pub temperature_counts: u16,
    pub emg: (u16, u16),
}

/// What the readings are judged against.
#[derive(Clone, Copy, Debug)]
pub struct Context {
    /// The duty the readings flowed under (per mille, signed).
    pub duty: f32,
    pub dt_ms: f32,
    /// Finger stroke: the lowest closed angle and the open angle of the mechanism (deg).
    pub finger_range_deg: (f32, f32),
    /// Motor: resistance (ohm), the back-EMF constant's low and high ends (V.s/rad), the
    /// gear ratio, the no-load current (A).
    pub resistance: f32,
    pub ke_low: f32,
    pub ke_high: f32,
    pub ratio: f32,
    pub i0: f32,
    /// Battery: full-charge voltage and lowest plausible reading (V).
    pub v_full: f32,
    pub v_min: f32,
    /// The EMG commands the hand (0x2200:1 = 1).
    pub emg_active: bool,
    /// The rotor may be braking (its back-EMF above the voltage, after a cut): the current
    /// then flows backwards, its magnitude anything up to what it would brake with.
    pub may_brake: bool,
}

const RAIL_LOW: u16 = 2;
const RAIL_HIGH: u16 = 1021;
/// How long a cross-check must fail before it is a fault (ms): longer than the rotor's
/// electrical and mechanical transients, a few ms.
const PERSIST_MS: f32 = 15.0;
/// A current sense reading nothing while the motor is driven fails sooner: at a contact the
/// motor's current rises by amperes within a few ms, and nothing else sees it. A live sense
/// on a freely turning motor reads its friction and the glove's current, 1-3 counts: ten
/// zeros in a row come at the odds of the ADC's noise, about 4e-6 a tick at the bare 50 mA of
/// friction right at the open stop, and not at all once the glove loads the fingers.
const DEAD_MS: f32 = 10.0;
/// The finger has moved once it is more than this (deg: two counts) from where it was.
const FROZEN_DEG: f32 = 0.2;
/// The angle the motor, by its equation, must have turned the finger (deg: five counts)
/// with the finger still within FROZEN_DEG: a fault. (Gear backlash at the fingers is below
/// it; a reversal starts a new count.)
const EXPECT_DEG: f32 = 0.5;
/// Below this share of the no-load speed the motor's equation is too uncertain to say it
/// turns (its resistance and the current's resolution).
const MIN_TURN: f32 = 0.03;
/// One count of the current sense (A, the default calibration 0x2600:1).
const COUNT_A: f32 = 0.035;
/// The finger within two counts this long is still (slower than 10 deg/s, 5 % of the motor's
/// no-load speed).
const STILL_MS: f32 = 20.0;
/// The pack sags by its internal resistance times the current drawn: over this many ticks
/// a sag of SAG_V with no current rise seen (at most a fifth of what the pack's highest
/// plausible resistance, PACK_OHM, implies) means the current sense does not see the motor.
/// Both ends are means of SAG_MEAN readings, and the sag must persist SAG_PERSIST ticks: a
/// good sense's noise (3 counts peak, 0.1 A) on a 0.3 ohm pack sags 30 mV unseen, and one
/// reading at each end can line up to look like a dead sense.
const SAG_TICKS: usize = 10;
const SAG_MEAN: usize = 3;
const SAG_PERSIST: u8 = 3;
const SAG_V: f32 = 0.06;
/// A thumb turned by hand (deg/s): far quicker than anyone turns it.
const THUMB_MAX_DPS: f32 = 2000.0;
/// The pack's internal resistance, aged (ohm): the most a current step can sag it.
const PACK_OHM: f32 = 0.5;
/// A temperature sensor on the housing changes at most this fast (degC/s).
const TEMPERATURE_MAX_C_PER_S: f32 = 10.0;

/// The supervisor's state: the last readings and the cross-checks' timers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Supervisor {
    prev: Option<Readings>,
    /// The faults found so far (latched).
    pub faults: u8,
    /// Finger: where it was when it last moved two counts, the angle the motor must have
    /// turned it since (deg), and the drive's direction then.
    frozen_at_deg: f32,
    expected_deg: f32,
    expect_sign: f32,
    /// The finger's anchor and how long it has stayed within two counts of it: still.
    still_at_deg: f32,
    still_ms: f32,
    /// Current: time driven with no current, stalled with too little, at rest with some;
    /// the drive's magnitude last tick.
    dead_ms: f32,
    recent_duty: [f32; 5],
    duty_5_ago: f32,
    low_ms: f32,
    rest_ms: f32,
    /// The pack's voltage and the current read, the last SAG_TICKS ticks (newest first).
    recent: [(f32, f32); SAG_TICKS + SAG_MEAN],
    recent_n: usize,
    sag_ticks: u8,
    /// Ticks since the rotor last may have braked: its current, which the reading's magnitude
    /// shows, circulates in the bridge and leaves the pack alone, so no window holding such a
    /// tick says anything about the sag.
    since_brake: u8,
    emg_rail_ms: f32,
}

impl Supervisor {
    /// Latches a fault found by another check (the backstop's: a finger still while the
    /// motor's equation says it turns); reported as the others.
    pub fn blame(&mut self, sensor: u8) {
        self.faults |= sensor;
    }

    /// Checks one tick's readings; returns the faults found so far (they hold until reset).
    pub fn check(&mut self, r: &Readings, c: &Context) -> u8 {
        let mut f = 0;
        let dt_s = c.dt_ms.max(0.001) / 1000.0;
        let rail = |n: u16| !(RAIL_LOW..=RAIL_HIGH).contains(&n);
        let (lo, hi) = c.finger_range_deg;
        // Finger: rails, range, jumps.
        if rail(r.finger_counts) || r.finger_deg < lo - 15.0 || r.finger_deg > hi + 15.0 {
            f |= sensor::FINGER;
        }
        let noload_dps = (c.v_full / c.ke_low / c.ratio).to_degrees();
        // Once a sensor has failed, the others are judged by their own range only: a wrong
        // reading makes the physics cross-checks fail for the right ones too (a current read
        // as 0 hides the sag a good battery reading shows), and the first fault is the one.
        let cross = self.faults == 0;
        if let Some(p) = self.prev.filter(|_| cross) {
            if (r.finger_deg - p.finger_deg).abs() > 2.0 * noload_dps * dt_s + 0.3 {
                f |= sensor::FINGER;
            }
            if (r.thumb_deg - p.thumb_deg).abs() > THUMB_MAX_DPS * dt_s + 1.0 {
                f |= sensor::THUMB;
            }
            // (Not across a tick where the rotor may brake: the pack then recovers with no
            // current drawn, while the reading shows the braking current.)
            if self.since_brake >= 1
                && !c.may_brake
                && (r.vbat - p.vbat).abs() > PACK_OHM * (r.current_a - p.current_a).abs() + 0.15
            {
                f |= sensor::BATTERY;
            }
            if (r.temperature_c - p.temperature_c).abs() > TEMPERATURE_MAX_C_PER_S * dt_s + 1.0 {
                f |= sensor::TEMPERATURE;
            }
        }
        // The motor's physics: omega = (d V - I R) / ke, slowest with the resistance high
        // and ke high.
        let v = c.duty.abs() / 1000.0 * r.vbat;
        let must_turn = (v - r.current_a * c.resistance * 1.25) / c.ke_high;
        // The same with the current a count higher (the sense's resolution): what the motor
        // turns for certain.
        let must_turn_sure = (v - (r.current_a + COUNT_A) * c.resistance * 1.25) / c.ke_high;
        let noload = c.v_full / c.ke_low;
        // The finger must show that much turning: the angle the motor must have turned since
        // the finger last moved two counts, accumulated; past EXPECT_DEG with the finger
        // still within them, the finger is stuck or the current reads too little (a loaded
        // motor draws more, which makes it turn slower).
        let driven_same_way = c.duty.abs() >= 30.0 && c.duty.signum() == self.expect_sign;
        if cross && driven_same_way && !c.may_brake {
            if (r.finger_deg - self.frozen_at_deg).abs() > FROZEN_DEG {
                self.frozen_at_deg = r.finger_deg;
                self.expected_deg = 0.0;
            } else if must_turn_sure > MIN_TURN * noload {
                self.expected_deg += (must_turn_sure / c.ratio).to_degrees() * dt_s;
            }
        } else {
            self.frozen_at_deg = r.finger_deg;
            self.expected_deg = 0.0;
            self.expect_sign = c.duty.signum();
        }
        // A driven motor draws at least its friction current if it turns, V / R if it does
        // not: the smaller of the two, whatever it does.
        let least = (v / (c.resistance * 1.25)).min(c.i0);
        // (Not while the drive falls, however gently: the rotor's inertia then carries it and
        // the current drops to nothing or reverses.)
        // Falling: by 1 per mille a ms over the last 5 ticks, which decelerates the rotor enough
        // to take half its friction current (J alpha / kt = I0 / 2 at 1.5 per mille a ms).
        let falling = c.duty.abs() < self.duty_5_ago - 5.0;
        self.recent_duty.rotate_right(1);
        self.recent_duty[0] = c.duty.abs();
        self.duty_5_ago = self.recent_duty[4];
        // A reading is evidence only while the drive is steady: a current seen ends the count,
        // a tick that could be braking (or a falling drive) neither counts nor ends it. Only
        // while closing, where the force limit needs the sense: opening near the open stop,
        // the glove's spring can carry the fingers with the motor drawing under a count (a
        // plant at its tolerance edge read ten zeros there, gently slowing in the end zone),
        // and a dead sense is then found within DEAD_MS of the next closing.
        if !cross || c.duty < 30.0 || r.current_a >= 0.3 * least {
            self.dead_ms = 0.0;
        } else if !c.may_brake && !falling {
            self.dead_ms += c.dt_ms;
        }
        let driven = c.duty.abs() >= 200.0 && cross;
        if self.dead_ms >= DEAD_MS {
            f |= sensor::CURRENT;
        } else if self.expected_deg >= EXPECT_DEG {
            // Driven hard with a no-load reading the finger is taken to lie; otherwise which
            // one does cannot be told from these two alone, and the current is blamed, which
            // leaves the patient the release.
            let no_load_reading = must_turn > 0.25 * noload && r.current_a < c.i0 + 0.5;
            f |= if no_load_reading { sensor::FINGER } else { sensor::CURRENT };
        }
        // A stalled motor (the finger still: within two counts for STILL_MS) draws d V / R,
        // R at most 25 % high. A reading at the no-load level instead says the motor runs
        // free: the finger's fault (above).
        if (r.finger_deg - self.still_at_deg).abs() > FROZEN_DEG {
            self.still_at_deg = r.finger_deg;
            self.still_ms = 0.0;
        } else {
            self.still_ms += c.dt_ms;
        }
        let still = self.still_ms >= STILL_MS;
        let stall_current = v / (c.resistance * 1.25);
        let low = driven
            && !c.may_brake
            && still
            && stall_current > 1.0
            && r.current_a > c.i0 + 0.5
            && r.current_a < 0.5 * stall_current;
        self.low_ms = if low { self.low_ms + c.dt_ms } else { 0.0 };
        // A motor at rest draws nothing (the brake's current dies within a few tau_m).
        let rest = cross && c.duty == 0.0 && still && r.current_a > 1.0;
        self.rest_ms = if rest { self.rest_ms + c.dt_ms } else { 0.0 };
        if self.low_ms >= PERSIST_MS || self.rest_ms >= PERSIST_MS || r.current_counts >= RAIL_HIGH {
            f |= sensor::CURRENT;
        }
        // The pack's sag against the current read: the motor's current leaves the battery,
        // which the battery reading shows whatever the current sense says.
        self.recent.rotate_right(1);
        self.recent[0] = (r.vbat, r.current_a);
        self.recent_n = (self.recent_n + 1).min(self.recent.len());
        // (Braking returns current to the pack: its voltage rises, which never counts.)
        let mean = |from: usize| {
            let (v, i) =
                self.recent[from..from + SAG_MEAN].iter().fold((0.0, 0.0), |(v, i), (rv, ri)| (v + rv, i + ri));
            (v / SAG_MEAN as f32, i / SAG_MEAN as f32)
        };
        self.since_brake = if c.may_brake { 0 } else { self.since_brake.saturating_add(1) };
        let unseen_sag = cross
            && self.recent_n == self.recent.len()
            && self.since_brake as usize >= self.recent.len()
            && c.duty.abs() >= 100.0
            && {
                let ((v_then, i_then), (v_now, i_now)) = (mean(SAG_TICKS), mean(0));
                let sag = v_then - v_now;
                sag >= SAG_V && i_now - i_then < 0.2 * sag / PACK_OHM
            };
        self.sag_ticks = if unseen_sag { self.sag_ticks.saturating_add(1) } else { 0 };
        if self.sag_ticks >= SAG_PERSIST {
            f |= sensor::CURRENT;
        }
        // Battery: range.
        if r.vbat < c.v_min || r.vbat > 1.1 * c.v_full {
            f |= sensor::BATTERY;
        }
        // Thumb: rails and range (0 opposed to 90 lateral).
        if rail(r.thumb_counts) || !(-15.0..=105.0).contains(&r.thumb_deg) {
            f |= sensor::THUMB;
        }
        // Temperature: rails and range.
        if rail(r.temperature_counts) || !(-20.0..=70.0).contains(&r.temperature_c) {
            f |= sensor::TEMPERATURE;
        }
        // EMG, when it commands: an electrode off the skin saturates.
        let saturated = c.emg_active && (r.emg.0 >= RAIL_HIGH || r.emg.1 >= RAIL_HIGH);
        self.emg_rail_ms = if saturated { self.emg_rail_ms + c.dt_ms } else { 0.0 };
        if self.emg_rail_ms >= 50.0 {
            f |= sensor::EMG;
        }
        self.prev = Some(*r);
        self.faults |= f;
        self.faults
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(duty: f32) -> Context {
        Context {
            duty,
            dt_ms: 1.0,
            finger_range_deg: (42.6, 87.3),
            resistance: 0.65,
            ke_low: 0.0072,
            ke_high: 0.0108,
            ratio: 336.0,
            i0: 0.05,
            v_full: 8.4,
            v_min: 5.0,
            emg_active: false,
            may_brake: false,
        }
    }

    fn good() -> Readings {
        Readings {
            current_a: 0.0,
            vbat: 8.3,
            finger_deg: 87.0,
            thumb_deg: 0.0,
            temperature_c: 21.0,
            current_counts: 0,
            finger_counts: 470,
            thumb_counts: 50,
            temperature_counts: 43,
            emg: (0, 0),
        }
    }

    #[test]
    fn good_readings_at_rest_are_no_fault() {
        let mut s = Supervisor::default();
        for _ in 0..100 {
            assert_eq!(s.check(&good(), &ctx(0.0)), 0);
        }
    }

    #[test]
    fn a_jump_of_a_reading_is_a_fault_of_that_sensor() {
        for (change, bit) in [
            ((|r: &mut Readings| r.finger_deg *= 0.8) as fn(&mut Readings), sensor::FINGER),
            (|r: &mut Readings| r.vbat *= 0.8, sensor::BATTERY),
            (|r: &mut Readings| r.thumb_deg = 90.0, sensor::THUMB),
            (|r: &mut Readings| r.temperature_c = 40.0, sensor::TEMPERATURE),
        ] {
            let mut s = Supervisor::default();
            s.check(&good(), &ctx(0.0));
            let mut r = good();
            change(&mut r);
            assert_eq!(s.check(&r, &ctx(0.0)), bit);
        }
    }

    #[test]
    fn a_driven_motor_that_draws_nothing_is_a_current_sensor_fault() {
        let mut s = Supervisor::default();
        let mut r = good();
        let mut found = 0;
        for i in 0..30 {
            r.finger_deg -= 0.15; // moving, as a free closing at 75 %
            found = s.check(&r, &ctx(750.0));
            if found != 0 {
                assert!(i as f32 >= DEAD_MS - 1.0);
                break;
            }
        }
        assert_eq!(found, sensor::CURRENT);
    }

    #[test]
    fn a_finger_that_stays_put_while_the_motor_turns_freely_is_a_finger_fault() {
        // At rest first, then driven at 80 %: the first driven tick already counts.
        let mut s = Supervisor::default();
        let mut r = good();
        assert_eq!(s.check(&r, &ctx(0.0)), 0);
        r.current_a = 0.15; // free running: the no-load current
        let mut at = None;
        for i in 0..60 {
            if s.check(&r, &ctx(800.0)) != 0 {
                at = Some(i);
                break;
            }
        }
        assert_eq!(s.faults, sensor::FINGER);
        // At 80 % of 8.3 V with 0.15 A read, a count more and the winding 25 % hot, the motor
        // turns at least (6.64 - 0.185 * 0.65 * 1.25) / 0.0108 = 601 rad/s: the finger
        // 0.1025 deg a tick through the 336:1 gear; five ticks make the 0.5 deg.
        assert_eq!(at, Some(4));
        // From a standstill straight into the drive, the first tick sets the direction.
        let mut s = Supervisor::default();
        let found = (0..60).position(|_| s.check(&r, &ctx(800.0)) != 0);
        assert_eq!(found, Some(5));
    }

    #[test]
    fn a_finger_still_at_a_slow_drive_blames_the_current_at_the_tick_the_motor_equation_gives() {
        // At 10 % with 0.15 A read the motor turns for certain (0.83 - 0.185 * 0.8125) /
        // 0.0108 = 62.9 rad/s: 0.01073 deg a tick at the finger, 0.5 deg in 47 ticks. Far
        // under a quarter of the no-load speed: the current, not the finger, is blamed.
        let mut s = Supervisor::default();
        let r = Readings { current_a: 0.15, current_counts: 4, ..good() };
        assert_eq!(s.check(&r, &ctx(0.0)), 0);
        let at = (0..100).position(|_| s.check(&r, &ctx(100.0)) != 0);
        assert_eq!(at, Some(46));
        assert_eq!(s.faults, sensor::CURRENT);
    }

    #[test]
    fn the_finger_is_blamed_from_a_quarter_of_the_no_load_speed() {
        // A quarter of the no-load speed is 0.25 x 8.4 / 0.0072 = 291.7 rad/s. With 0.15 A
        // read, the motor turns (8.3 d - 0.15 x 0.8125) / 0.0108: 289.2 rad/s at 39.1 %
        // (the current blamed), 296.1 at 40.0 % (the finger).
        for (duty, blamed) in [(391.0, sensor::CURRENT), (400.0, sensor::FINGER)] {
            let mut s = Supervisor::default();
            let r = Readings { current_a: 0.15, current_counts: 4, ..good() };
            s.check(&r, &ctx(0.0));
            for _ in 0..100 {
                s.check(&r, &ctx(duty));
            }
            assert_eq!(s.faults, blamed, "at {duty} per mille");
        }
    }

    #[test]
    fn a_slow_drive_into_a_stall_with_a_no_load_reading_is_a_current_fault() {
        // A 5 N approach at 9 %: the motor must turn 11 deg/s by its voltage and the current
        // read; the finger stops at the contact, the current reads no more than before.
        let mut s = Supervisor::default();
        let mut r = Readings { current_a: 0.07, current_counts: 2, ..good() };
        for _ in 0..40 {
            r.finger_deg -= 0.014;
            assert_eq!(s.check(&r, &ctx(91.0)), 0, "moving as the motor says");
        }
        let mut at = None;
        for i in 0..100 {
            if s.check(&r, &ctx(91.0)) != 0 {
                at = Some(i);
                break;
            }
        }
        assert_eq!(s.faults, sensor::CURRENT);
        assert!(at.unwrap() < 60, "{at:?} ms");
    }

    #[test]
    fn a_blocked_motor_is_not_a_sensor_fault() {
        // Stalled against an object: the finger still, the current d V / R.
        let mut s = Supervisor::default();
        let mut r = good();
        r.current_a = 0.6 * 8.3 / 0.65;
        r.vbat = 8.3 - 0.12 * r.current_a;
        for _ in 0..200 {
            assert_eq!(s.check(&r, &ctx(600.0)), 0);
        }
    }

    #[test]
    fn a_stalled_motor_reading_too_little_current_is_a_current_fault() {
        let mut s = Supervisor::default();
        let mut r = good();
        r.current_a = 0.3 * 0.6 * 8.3 / 0.65;
        for _ in 0..(STILL_MS + PERSIST_MS) as usize + 1 {
            s.check(&r, &ctx(600.0));
        }
        assert_eq!(s.faults, sensor::CURRENT);
    }

    #[test]
    fn out_of_range_and_rails_are_faults_and_they_hold() {
        let mut s = Supervisor::default();
        let mut r = good();
        r.vbat = 0.3;
        s.check(&good(), &ctx(0.0));
        assert_ne!(s.check(&r, &ctx(0.0)) & sensor::BATTERY, 0);
        assert_ne!(s.check(&good(), &ctx(0.0)) & sensor::BATTERY, 0, "latched");
        let mut s = Supervisor::default();
        let r = Readings { finger_counts: 0, ..good() };
        assert_ne!(s.check(&r, &ctx(0.0)) & sensor::FINGER, 0);
    }

    #[test]
    fn the_pack_sagging_with_no_current_seen_is_a_current_fault() {
        // The motor's current rises by 1 A a tick into a contact; the pack (0.12 ohm) sags
        // with it, the current sense stays at its no-load reading.
        let (mut live, mut dead) = (Supervisor::default(), Supervisor::default());
        let mut r = good();
        for i in 0..30 {
            let true_i = 0.1 * i as f32;
            r.finger_deg -= 0.1;
            r.vbat = 8.3 - 0.12 * true_i;
            r.current_counts = 3 + (i % 2) as u16;
            let seen = Readings { current_a: true_i, ..r };
            let stuck = Readings { current_a: 0.1, ..r };
            assert_eq!(live.check(&seen, &ctx(450.0)), 0, "a live sense sees the rise (tick {i})");
            dead.check(&stuck, &ctx(450.0));
        }
        assert_eq!(dead.faults, sensor::CURRENT);
    }

    #[test]
    fn each_sensor_has_its_own_bit_in_the_order_of_the_fault_flags() {
        let bits = [sensor::FINGER, sensor::CURRENT, sensor::BATTERY, sensor::THUMB, sensor::TEMPERATURE, sensor::EMG];
        for (i, b) in bits.iter().enumerate() {
            assert_eq!(*b, 1 << i, "sensor {i}");
        }
    }

    #[test]
    fn the_rate_checks_trip_just_past_their_bounds() {
        // In a tick of dt seconds the finger may move 2 x its no-load speed (8.4 V / 0.0072
        // V.s/rad / 336 = 198.9 deg/s) x dt + 0.3 deg, the thumb 2000 deg/s x dt + 1 deg, the
        // pack 0.5 ohm x the current's change + 0.15 V (0.55 V for 0.8 A), the temperature
        // 10 degC/s x dt + 1 degC. At 1 ms and 10 ms ticks.
        type Change = fn(&mut Readings, f32);
        for dt_ms in [1.0f32, 10.0] {
            let dt = dt_ms / 1000.0;
            let cases: [(Change, f32, u8); 4] = [
                (|r, d| r.finger_deg -= d, 2.0 * 198.94 * dt + 0.3, sensor::FINGER),
                (|r, d| r.thumb_deg += d, 2000.0 * dt + 1.0, sensor::THUMB),
                (
                    |r, d| {
                        r.current_a += 0.8;
                        r.vbat -= d
                    },
                    0.55,
                    sensor::BATTERY,
                ),
                (|r, d| r.temperature_c += d, 10.0 * dt + 1.0, sensor::TEMPERATURE),
            ];
            let c = Context { dt_ms, ..ctx(0.0) };
            for (change, bound, bit) in cases {
                for (by, want) in [(bound - 0.03, 0), (bound + 0.03, bit)] {
                    // From readings away from zero, so that a sum is not a difference.
                    let base = Readings { thumb_deg: 40.0, current_a: 0.3, current_counts: 9, ..good() };
                    let mut s = Supervisor::default();
                    assert_eq!(s.check(&base, &c), 0);
                    let mut r = base;
                    change(&mut r, by);
                    assert_eq!(s.check(&r, &c), want, "{dt_ms} ms: a change of {by} (bound {bound}) for bit {bit}");
                }
            }
        }
    }

    #[test]
    fn the_finger_range_trips_just_past_its_margins() {
        // The stroke 42.6-87.3 deg and 15 deg either side (a sensor off its magnet).
        for (deg, want) in [(27.65, 0), (27.55, sensor::FINGER), (102.25, 0), (102.35, sensor::FINGER)] {
            let mut s = Supervisor::default();
            assert_eq!(s.check(&Readings { finger_deg: deg, ..good() }, &ctx(0.0)), want, "{deg} deg");
        }
    }

    #[test]
    fn a_braking_rotor_is_not_expected_to_turn_the_finger() {
        // Right after a cut the rotor may brake: no evidence about the finger either way.
        let mut s = Supervisor::default();
        let r = Readings { current_a: 0.15, ..good() };
        for i in 0..100 {
            assert_eq!(s.check(&r, &Context { may_brake: true, ..ctx(800.0) }), 0, "tick {i}");
        }
    }

    #[test]
    fn a_drive_too_weak_to_turn_the_motor_for_sure_expects_nothing_of_the_finger() {
        // At 4 % with 0.2 A read the motor turns for certain only (0.332 - 0.235 * 0.8125) /
        // 0.0108 = 13 rad/s, under 3 % of its no-load speed: not counted, however long.
        let mut s = Supervisor::default();
        let r = Readings { current_a: 0.2, current_counts: 6, ..good() };
        for i in 0..600 {
            assert_eq!(s.check(&r, &ctx(40.0)), 0, "tick {i}");
        }
    }

    #[test]
    fn the_least_current_of_a_high_resistance_motor_is_its_stalled_current() {
        // A 4 ohm winding at 10 %: stalled, and 25 % hot, it draws 0.83 V / 5 ohm = 0.166 A,
        // under its 0.2 A friction current. A reading over 0.3 x 0.166 = 0.0498 A is a live
        // sense; one under it is not, and is found after DEAD_MS.
        let c = Context { resistance: 4.0, i0: 0.2, ..ctx(100.0) };
        for (reading, dead) in [(0.052, false), (0.0485, true)] {
            let mut s = Supervisor::default();
            let mut r = Readings { vbat: 8.3, ..good() };
            let mut found = 0;
            for _ in 0..40 {
                r.finger_deg -= 0.01;
                r.current_a = reading;
                found |= s.check(&r, &c);
            }
            assert_eq!(found & sensor::CURRENT != 0, dead, "a reading of {reading} A");
        }
    }

    #[test]
    fn a_drive_falling_1_per_mille_a_ms_still_counts_and_a_faster_fall_pauses() {
        for (per_ms, fault) in [(1.0, true), (1.5, false)] {
            let mut s = Supervisor::default();
            let mut r = good();
            let mut at = None;
            for i in 0..40 {
                r.finger_deg -= 0.1;
                if s.check(&r, &ctx(750.0 - per_ms * i as f32)) != 0 {
                    at = Some(i);
                    break;
                }
            }
            assert_eq!(at.is_some(), fault, "falling {per_ms} per mille a ms: {at:?}");
            if fault {
                assert_eq!(s.faults, sensor::CURRENT);
            }
        }
    }

    #[test]
    fn a_dead_sense_counts_from_a_30_per_mille_drive() {
        let mut s = Supervisor::default();
        let mut r = good();
        let mut at = None;
        for i in 0..40 {
            r.finger_deg -= 0.01;
            if s.check(&r, &ctx(30.0)) != 0 {
                at = Some(i);
                break;
            }
        }
        assert_eq!(s.faults, sensor::CURRENT);
        assert_eq!(at, Some(DEAD_MS as usize - 1));
    }

    #[test]
    fn after_a_first_fault_the_other_sensors_are_judged_by_their_range_only() {
        // The thumb jumps (its fault), then the motor is driven hard and blocked with a
        // current reading half its stall current: no current fault is added.
        let mut s = Supervisor::default();
        s.check(&good(), &ctx(0.0));
        assert_eq!(s.check(&Readings { thumb_deg: 60.0, ..good() }, &ctx(0.0)), sensor::THUMB);
        let r = Readings { thumb_deg: 60.0, current_a: 3.0, current_counts: 86, ..good() };
        for _ in 0..100 {
            s.check(&r, &ctx(600.0));
        }
        assert_eq!(s.faults, sensor::THUMB);
    }

    #[test]
    fn a_stalled_motor_reading_under_half_its_stall_current_is_found_after_still_and_persist() {
        // At 20 % of 8.3 V a stalled motor draws at least 1.66 / 0.8125 = 2.04 A. A reading
        // of 1.0 A (under half of it, over the friction current + 0.5 A) with the finger still
        // is a current fault once the finger has been still STILL_MS (from the tick at rest
        // before the drive) and the reading low PERSIST_MS: the drive's 34th tick. (The
        // motor's equation, counting the angle the finger must have turned (12.9 deg/s at
        // 75.8 rad/s), would find it at the 39th.) At 1.05 A, over half, only the equation
        // does, at 72.1 rad/s: the 41st.
        for (reading, at) in [(1.0, 33), (1.05, 40)] {
            let mut s = Supervisor::default();
            let r = Readings { current_a: reading, current_counts: 29, ..good() };
            s.check(&r, &ctx(0.0));
            let found = (0..100).position(|_| s.check(&r, &ctx(200.0)) != 0);
            assert_eq!((found, s.faults), (Some(at), sensor::CURRENT), "a reading of {reading} A");
        }
    }

    #[test]
    fn a_motor_at_rest_reading_over_an_ampere_is_a_current_fault() {
        // Still for STILL_MS, then over 1 A for PERSIST_MS: the 35th tick. (The first reading
        // starts the stillness.)
        for (reading, at) in [(1.05, Some(34)), (0.95, None)] {
            let mut s = Supervisor::default();
            let r = Readings { current_a: reading, current_counts: 30, ..good() };
            let found = (0..200).position(|_| s.check(&r, &ctx(0.0)) != 0);
            assert_eq!(found, at, "{reading} A at rest");
        }
    }

    #[test]
    fn a_current_sense_at_its_rail_is_a_fault_at_once() {
        for (counts, want) in [(RAIL_HIGH, sensor::CURRENT), (RAIL_HIGH - 1, 0)] {
            let mut s = Supervisor::default();
            assert_eq!(s.check(&Readings { current_counts: counts, ..good() }, &ctx(0.0)), want, "{counts} counts");
        }
    }

    #[test]
    fn the_pack_sag_must_reach_60_mv_over_ten_ticks() {
        // Closing freely at 45 % with a steady 0.5 A read while the pack's reading falls at a
        // steady rate: 4 mV a tick (40 mV over the window) is no fault, 8 mV (80 mV) is one,
        // found after the window and SAG_PERSIST ticks.
        for (per_tick, fault) in [(0.004, false), (0.008, true)] {
            let mut s = Supervisor::default();
            let mut r = Readings { current_a: 0.5, current_counts: 14, ..good() };
            let mut found = None;
            for i in 0..40 {
                r.finger_deg -= 0.06;
                r.vbat = 8.3 - per_tick * i as f32;
                if s.check(&r, &ctx(450.0)) != 0 {
                    found = Some(i);
                    break;
                }
            }
            assert_eq!(found.is_some(), fault, "{per_tick} V a tick: {found:?}");
            if fault {
                assert_eq!(s.faults, sensor::CURRENT);
            }
        }
    }

    #[test]
    fn a_sense_reading_nothing_counts_while_closing_only() {
        // Opening at a steady drive, the sense reads nothing: not evidence (the glove can carry
        // the fingers open on less than a count). The same dead sense at the next closing is a
        // fault within DEAD_MS and a few ticks.
        let mut s = Supervisor::default();
        let mut r = good();
        r.finger_deg = 60.0;
        for i in 0..200 {
            r.finger_deg += 0.1;
            assert_eq!(s.check(&r, &ctx(-450.0)), 0, "opening, tick {i}");
        }
        let mut at = None;
        for i in 0..40 {
            r.finger_deg -= 0.1;
            if s.check(&r, &ctx(450.0)) & sensor::CURRENT != 0 {
                at = Some(i);
                break;
            }
        }
        let at = at.expect("the dead sense found while closing");
        assert!(at as f32 <= DEAD_MS + 2.0, "found after {at} ticks");
    }

    #[test]
    fn a_noisy_sense_on_a_worn_pack_is_no_sag_fault() {
        // A good sense with 3 counts of noise (peak) on a 0.3 ohm pack, the stalled motor's
        // current wandering 1.5-3.5 A with its drive over a long squeeze; the pack's reading
        // quantised to 10 mV.
        let mut s = Supervisor::default();
        let mut r = good();
        let mut seed: u32 = 12345;
        let mut rnd = || {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for i in 0..20_000 {
            let true_i = 2.5 + (i as f32 / 37.0).sin() * (i as f32 / 1300.0).cos();
            r.finger_deg = 50.0 + 0.1 * ((i / 50) % 2) as f32;
            let vbat = 8.3 - 0.3 * true_i;
            r.vbat = (vbat * 100.0).round() / 100.0;
            r.current_a = (true_i / COUNT_A + 3.0 * rnd()).floor().max(0.0) * COUNT_A;
            r.current_counts = (r.current_a / COUNT_A) as u16;
            let found = s.check(&r, &ctx(true_i * 0.65 / vbat * 1000.0));
            assert_eq!(found & sensor::CURRENT, 0, "tick {i}");
        }
    }
}
