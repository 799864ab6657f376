//! The grip force the hand can vouch for, and how fast it may meet an object.
//!
//! The estimate comes from the motor current through the gear train and the kinematics of
//! the grip: `F = kt (I - I0 - I_accel) N eta_gear eta_trans F/tau(finger)`. Each constant a
//! production hand does not know exactly is taken at the end of its tolerance that makes the
//! estimate *high* (0x2800:6, 0x2800:7), so the plant's true force is at most the estimate
//! and stopping at the limit keeps the true force under it:
//!
//! - the gear efficiency at its top (`eta_gear (1 + tol)`): it cannot be measured in the
//!   hand; a load-cell calibration lowers the tolerance;
//! - the torque constant at its top until the hand has measured it: `kt = ke` in SI units,
//!   and the back-EMF of a freely moving motor gives ke to a few per cent
//!   ([`MotorConstant`]). A measurement only ever raises the constant used: a battery
//!   reading too low, or a finger speed too high, make it look smaller, and are ignored;
//! - the drive train's efficiency, gear ratio, no-load current and the motor's resistance at
//!   the worst end of what the unit's calibration may say: never less favourable than the
//!   hardware's nominal values with its tolerances ([`myohand_od::table::band`]), so no value
//!   the dictionary allows can lower the estimate below what the hardware can do;
//! - the battery at its full-charge voltage wherever its reading is lower and a lower one
//!   would lower the estimate (the back-EMF measurement for the torque constant);
//! - the acceleration current of the rotor (`J alpha / kt`, from the duty's ramp) is not a
//!   load: it is taken off, at 90 % so that its error counts as force.
//!
//! The approach speed follows from the physics of an impact on the stiffest contact the
//! hand can meet (a rigid object with no glove: only the transmission gives, 0x2800:9). The
//! current shows a contact after about the motor's mechanical time constant
//! `tau_m = J R / kt^2`, the control reacts within one tick, and braking takes about another
//! `tau_m`; meanwhile the fingers travel `v (1 ms + 2 tau_m)` into the contact. The speed is
//! limited so that this travel, times the stiffness, stays within the force budget.

use myohand_od::table::band;

use super::mechanism::Table;

/// A constant's nominal value (its factory default), in the entry's raw units.
const fn nominal(index: u16, sub: u8) -> f32 {
    myohand_od::declared(index, sub).default.resolve(0) as f32
}
/// The torque constant's band (N.m/A).
const KT_TOP: f32 = band::TORQUE_CONSTANT.1 as f32 * 1e-6;
const KT_BOTTOM: f32 = band::TORQUE_CONSTANT.0 as f32 * 1e-6;
const KT_NOMINAL: f32 = nominal(0x2800, 1) * 1e-6;
/// The drive train's efficiency at the hardware's top: nominal gear and transmission, with
/// the least tolerance the dictionary allows.
const EFFICIENCY_TOP: f32 =
    nominal(0x2800, 4) * 1e-3 * nominal(0x2800, 5) * 1e-3 * (1.0 + band::EFFICIENCY_TOLERANCE.0 as f32 * 1e-3);
/// The gear ratio's top (motor turns per finger turn).
const RATIO_TOP: f32 = band::GEAR_RATIO.1 as f32 * 0.01;
/// The no-load current and the resistance the estimate and the backstop take at most.
const I0_NOMINAL: f32 = nominal(0x2800, 2) * 1e-3;
const R_NOMINAL: f32 = nominal(0x2300, 8) * 1e-3;

/// The force estimate's margin at the stop: the motor stops when the estimate reaches this
/// share of the limit.
pub const STOP_FRACTION: f32 = 0.97;
/// The bound the design holds: the true force stays within this many times the limit.
pub const BOUND: f32 = 1.10;
/// A contact is a force estimate above this share of the limit, and at least [`CONTACT_N`].
pub const CONTACT_FRACTION: f32 = 0.1;
/// The lowest force taken for a contact (N): above the glove's own resistance to closing
/// (about 1 N at the end of the stroke, 2 N for a stiff glove) and a few current-sense counts.
pub const CONTACT_N: f32 = 2.0;
/// The control tick's share of the reaction time (s).
const TICK_S: f32 = 0.001;
/// Copper's resistance 60 K above the declared one (0.39 %/K): a winding at its limit.
pub const HOT_WINDING: f32 = 1.25;
/// The speed measurement's error on the motor constant (back-EMF identification).
const KE_MEASUREMENT: f32 = 0.03;

/// The drive-train constants, from 0x2300, 0x2500 and 0x2800.
#[derive(Clone, Copy, Debug)]
pub struct DriveTrain {
    /// Torque constant (N.m/A), declared.
    pub kt: f32,
    pub i0: f32,
    pub ratio: f32,
    pub eta_gear: f32,
    pub eta_trans: f32,
    pub resistance: f32,
    /// Tolerances (fractions): efficiency, torque constant.
    pub eta_tol: f32,
    pub kt_tol: f32,
    /// Rotor inertia (kg.m2).
    pub inertia: f32,
    /// Stiffness of the transmission on a rigid contact (N/mm).
    pub stiffness_n_per_mm: f32,
    /// The pack's full-charge voltage (V).
    pub v_full: f32,
}

impl DriveTrain {
    /// The motor's mechanical time constant (s).
    pub fn tau_m_s(&self) -> f32 {
        self.inertia * self.resistance / (self.kt * self.kt)
    }

    /// The current (A) that accelerates the free rotor under a drive ramping at `ramp_v_per_s`
    /// (`J alpha / kt`, alpha = ramp / ke), with the declared constants.
    pub fn accel_current_a(&self, ramp_v_per_s: f32) -> f32 {
        self.inertia * ramp_v_per_s / (self.kt * self.kt)
    }

    /// Grip force per ampere of load current, as the declared drive train makes it.
    fn likely_per_a(&self, kt: f32, force_per_nm: f32) -> f32 {
        kt * self.ratio * self.eta_gear * self.eta_trans * force_per_nm
    }

    /// Grip force per ampere at the worst end: the torque constant given, the gear ratio and
    /// the efficiency at their tops.
    fn high_per_a(&self, kt: f32, force_per_nm: f32) -> f32 {
        kt * self.ratio.max(RATIO_TOP) * self.eta_high() * force_per_nm
    }

    /// The drive train's efficiency the estimate assumes: the declared one at the top of its
    /// tolerance, and never below the hardware's top.
    pub fn eta_high(&self) -> f32 {
        (self.eta_gear * self.eta_trans * (1.0 + self.eta_tol)).clamp(EFFICIENCY_TOP, 1.0)
    }

    /// The torque constant at its top until it is measured: the declared one with its
    /// tolerance, and never below the band's top.
    pub fn kt_top(&self) -> f32 {
        (self.kt * (1.0 + self.kt_tol)).max(KT_TOP)
    }

    /// The torque constant at its bottom (the speed limits): never above the band's bottom.
    pub fn kt_bottom(&self) -> f32 {
        (self.kt * (1.0 - self.kt_tol)).min(KT_BOTTOM)
    }

    /// The no-load current the estimate takes off: at most the nominal one (a larger one
    /// would count force as friction).
    pub fn i0_low(&self) -> f32 {
        self.i0.min(I0_NOMINAL)
    }

    /// The resistance at its highest: the band's top, in a hot winding (what a stalled motor's
    /// current can be explained by).
    pub fn r_high(&self) -> f32 {
        self.resistance.max(band::MOTOR_RESISTANCE.1 as f32 * 1e-3) * HOT_WINDING
    }

    /// The resistance the backstop's cap takes: at most the nominal one (a larger one lets
    /// more current through the cap).
    pub fn r_backstop(&self) -> f32 {
        self.resistance.min(R_NOMINAL)
    }
}

/// The motor constant measured from the back-EMF while the motor moves freely.
///
/// The winding's equation `V = I R + ke omega` holds at every instant (its inductance is
/// negligible at 1 kHz), so over a window `ke = integral(V - I R) / (motor angle turned)`:
/// no steadiness needed, and the finger's quantisation (0.1 deg) is small against the angle
/// of a window (at least [`WINDOW_MIN_DEG`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorConstant {
    /// The measurement with the battery as read (the speed limits' low side).
    ke: f32,
    /// With the battery at least full (the force estimate's high side).
    ke_full: f32,
    windows: u8,
    /// The window in progress: integral of V - I R (V.s), its start angle, its length.
    volt_s: f32,
    volt_s_full: f32,
    start_deg: Option<f32>,
    window_ms: f32,
    sign: f32,
}

/// Windows that make a measurement, and their bounds.
const WINDOWS: u8 = 2;
const WINDOW_MIN_DEG: f32 = 4.0;
const WINDOW_MAX_MS: f32 = 200.0;

impl MotorConstant {
    /// One tick: the duty the motor ran under (per mille, signed), the battery voltage and
    /// the current's magnitude, and the finger angle now (deg).
    pub fn update(&mut self, dt: &DriveTrain, duty: f32, vbat: f32, current_a: f32, finger_deg: f32, dt_ms: f32) {
        // Free motion in one direction: enough voltage, little current (the resistance's
        // uncertainty weighs little), no braking.
        let free = duty.abs() >= 200.0 && current_a < 1.5 && (self.sign == 0.0 || duty.signum() == self.sign);
        let Some(start) = self.start_deg.filter(|_| free) else {
            *self = MotorConstant { start_deg: Some(finger_deg), sign: duty.signum(), ..*self };
            self.volt_s = 0.0;
            self.volt_s_full = 0.0;
            self.window_ms = 0.0;
            if !free {
                self.sign = 0.0;
            }
            return;
        };
        // The resistance low (a cold winding at -20 %): the sample, if anything, high. The
        // same with the pack at least full (the torque constant's sample: a battery reading
        // too low cannot make it smaller).
        let ir = current_a * dt.resistance.min(R_NOMINAL) * 0.8;
        self.volt_s += (duty.abs() / 1000.0 * vbat - ir) * dt_ms / 1000.0;
        self.volt_s_full += (duty.abs() / 1000.0 * vbat.max(dt.v_full) - ir) * dt_ms / 1000.0;
        self.window_ms += dt_ms;
        let turned_deg = (finger_deg - start).abs();
        if turned_deg >= WINDOW_MIN_DEG {
            let sample = self.volt_s / (turned_deg.to_radians() * dt.ratio);
            let sample_full = self.volt_s_full / (turned_deg.to_radians() * dt.ratio);
            self.ke = if self.windows == 0 { sample } else { (self.ke + sample) / 2.0 };
            self.ke_full = if self.windows == 0 { sample_full } else { (self.ke_full + sample_full) / 2.0 };
            self.windows = self.windows.saturating_add(1);
            self.start_deg = Some(finger_deg);
            self.volt_s = 0.0;
            self.volt_s_full = 0.0;
            self.window_ms = 0.0;
        } else if self.window_ms > WINDOW_MAX_MS {
            self.start_deg = None; // too slow to measure well: start again
        }
    }

    /// The measured constant, once there is enough of it.
    pub fn measured(&self) -> Option<f32> {
        (self.windows >= WINDOWS).then_some(self.ke)
    }

    /// The torque constant the force estimate uses: the measurement with the pack taken
    /// at least full (never below the declared value nor the band's bottom), else the
    /// declared one at the top of its tolerance and at least the band's top.
    pub fn kt_high(&self, dt: &DriveTrain) -> f32 {
        match self.measured() {
            Some(_) => self.ke_full.max(dt.kt).max(KT_BOTTOM) * (1.0 + KE_MEASUREMENT),
            None => dt.kt_top(),
        }
    }

    /// The back-EMF constant the speed limits use: low (the motor turning faster per volt).
    /// A measurement counts up to the nominal constant (so that a battery reading too high,
    /// which makes it look larger, cannot speed the hand up past a nominal motor's limits),
    /// else the declared one at the bottom of its tolerance and at most the band's bottom.
    pub fn ke_low(&self, dt: &DriveTrain) -> f32 {
        match self.measured() {
            Some(ke) => ke.min(dt.kt.min(KT_NOMINAL)) * (1.0 - KE_MEASUREMENT),
            None => dt.kt_bottom(),
        }
    }
}

/// The conservative force estimate of one tick.
#[derive(Clone, Copy, Debug)]
pub struct Estimate {
    /// Grip force per ampere of load current (N/A).
    pub force_per_a: f32,
    /// The kinematics' force per N.m of finger torque taken (lossless).
    pub force_per_nm: f32,
    /// The most likely force per ampere: the declared efficiency, the measured (else the
    /// declared) torque constant, the kinematics at the reading. What the status reports.
    pub likely_per_a: f32,
}

impl Estimate {
    /// For the grip's kinematics at `finger_deg`: the highest force per N.m within
    /// `window_deg` of the reading (the sensor's quantisation and lag).
    pub fn new(dt: &DriveTrain, motor: &MotorConstant, table: &Table, finger_deg: f32, window_deg: f32) -> Estimate {
        let fpn = table
            .force_per_nm(finger_deg)
            .max(table.force_per_nm(finger_deg - window_deg))
            .max(table.force_per_nm(finger_deg + window_deg));
        let likely_kt = motor.measured().unwrap_or(dt.kt);
        Estimate {
            force_per_a: dt.high_per_a(motor.kt_high(dt), fpn),
            force_per_nm: fpn,
            likely_per_a: dt.likely_per_a(likely_kt, table.force_per_nm(finger_deg)),
        }
    }

    /// The most likely force for a load estimate of [`Estimate::force_n`].
    pub fn likely_n(&self, force_n: f32) -> f32 {
        force_n * self.likely_per_a / self.force_per_a.max(1e-6)
    }

    /// The force for a measured current, less the no-load and the acceleration currents.
    pub fn force_n(&self, dt: &DriveTrain, current_a: f32, accel_current_a: f32) -> f32 {
        (current_a - dt.i0_low() - 0.9 * accel_current_a.max(0.0)).max(0.0) * self.force_per_a
    }

    /// The current at which the estimate reaches `force_n`.
    pub fn current_for(&self, dt: &DriveTrain, force_n: f32) -> f32 {
        force_n / self.force_per_a.max(1e-3) + dt.i0_low()
    }

    /// The motor current at rest at which the estimate's worst-case drive train makes
    /// `force_n`: the backstop's current cap, which does not rest on the current sense.
    /// (No friction current: a rotor at rest has no friction to lose torque to.)
    pub fn backstop_current_for(&self, force_n: f32) -> f32 {
        force_n / self.force_per_a.max(1e-3)
    }
}

/// The fingers' speed (motor rad/s) at which meeting a rigid object overshoots by at most
/// `budget_n`: the travel in the reaction time times the transmission's stiffness. The
/// reaction is slowest for a weak motor (`ke_low`) with a hot winding (the resistance
/// [`HOT_WINDING`] high): `tau_m = J R / kt^2` at its longest.
pub fn impact_omega(dt: &DriveTrain, ke_low: f32, budget_n: f32, motor_rad_per_mm: f32) -> f32 {
    let tau_m = dt.inertia * dt.resistance * HOT_WINDING / (ke_low * ke_low).max(1e-9);
    let reaction_s = TICK_S + 2.0 * tau_m;
    let v_mm_s = budget_n.max(0.0) / (dt.stiffness_n_per_mm.max(0.1) * reaction_s);
    v_mm_s * motor_rad_per_mm
}

/// The force at which a closing counts as a contact.
pub fn contact_n(limit_n: f32) -> f32 {
    (CONTACT_FRACTION * limit_n).max(CONTACT_N)
}

/// Motor radians per mm of aperture at a finger angle (the stroke's local gear).
pub fn motor_rad_per_mm(dt: &DriveTrain, table: &Table, finger_deg: f32) -> f32 {
    let slope_mm_per_deg = (table.aperture_mm(finger_deg + 1.0) - table.aperture_mm(finger_deg - 1.0)) / 2.0;
    // At the stops the table is clamped: the stroke's mean gear instead.
    let mean = (table.aperture_mm(table.open_deg) - table.aperture_mm(table.closed_deg))
        / (table.open_deg - table.closed_deg).max(1.0);
    let slope = if slope_mm_per_deg > 0.2 * mean { slope_mm_per_deg } else { mean };
    dt.ratio * core::f32::consts::PI / 180.0 / slope.max(0.05)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand::mechanism::Mechanisms;

    fn train() -> DriveTrain {
        DriveTrain {
            kt: 0.009,
            i0: 0.05,
            ratio: 336.0,
            eta_gear: 0.345,
            eta_trans: 0.87,
            resistance: 0.65,
            eta_tol: 0.15,
            kt_tol: 0.2,
            inertia: 1.6e-7,
            stiffness_n_per_mm: 18.0,
            v_full: 8.4,
        }
    }

    #[test]
    fn the_mechanical_time_constant_is_the_motors() {
        assert!((train().tau_m_s() - 1.284e-3).abs() < 1e-5, "{}", train().tau_m_s());
    }

    #[test]
    fn the_estimate_is_high_by_the_tolerances_until_the_motor_is_measured() {
        let dt = train();
        let table = Mechanisms::new(1).opposed;
        let unmeasured = Estimate::new(&dt, &MotorConstant::default(), &table, 65.0, 0.0);
        let nominal = dt.likely_per_a(dt.kt, table.force_per_nm(65.0));
        let ratio_top = RATIO_TOP / dt.ratio; // the gear ratio at the top of its 1 % band
        assert!((unmeasured.force_per_a / nominal - 1.2 * 1.15 * ratio_top).abs() < 1e-3);
        let mut m = MotorConstant::default();
        // A free closing at 60 % on a full battery: omega = (V - I R) / ke, read through the
        // finger sensor's 0.1 deg counts.
        let (v, i): (f32, f32) = (0.6 * 8.4, 0.2);
        let dps = ((v - i * 0.65) / 0.009 / 336.0).to_degrees();
        for t in 0..200 {
            let deg: f32 = (87.0 - dps * t as f32 / 1000.0) * 10.0;
            m.update(&dt, 600.0, 8.4, i, deg.round() / 10.0, 1.0);
        }
        let ke = m.measured().expect("measured");
        assert!((ke / 0.009 - 1.0).abs() < 0.02, "{ke}");
        let measured = Estimate::new(&dt, &m, &table, 65.0, 0.0);
        assert!(
            measured.force_per_a > nominal * 1.15 * ratio_top && measured.force_per_a < nominal * 1.2 * ratio_top,
            "never below nominal"
        );
    }

    /// The motor run for `ms` at `duty` with `current_a`, its finger read through 0.1 deg
    /// counts; the true ke 9 mV.s/rad, R 0.65 ohm, a full pack.
    fn run(m: &mut MotorConstant, duty: f32, current_a: f32, ms: u32, from_deg: f32) -> f32 {
        run_ticks(m, duty, current_a, ms, from_deg, 1, 8.4)
    }

    /// [`run`] with ticks of `tick_ms` and the pack read as `vbat_read` (true 8.4 V).
    fn run_ticks(
        m: &mut MotorConstant,
        duty: f32,
        current_a: f32,
        ms: u32,
        from_deg: f32,
        tick_ms: u32,
        vbat_read: f32,
    ) -> f32 {
        let dt = train();
        let v = duty / 1000.0 * 8.4;
        let dps = ((v.abs() - current_a * 0.65) / 0.009 / 336.0).to_degrees() * v.signum();
        let mut deg = from_deg;
        for _ in 0..ms / tick_ms {
            deg -= dps * tick_ms as f32 / 1000.0;
            m.update(&dt, duty, vbat_read, current_a, (deg * 10.0).round() / 10.0, tick_ms as f32);
        }
        deg
    }

    #[test]
    fn a_window_never_spans_a_reversal() {
        // 2.8 deg closing, then 11 deg opening: the opening's own two windows measure, where
        // a window across the turn would count the closing's volts against the net angle.
        let mut m = MotorConstant::default();
        let deg = run(&mut m, 600.0, 0.2, 30, 60.0);
        run(&mut m, -600.0, 0.2, 120, deg);
        let ke = m.measured().expect("two windows opening");
        assert!((ke / 0.009 - 1.0).abs() < 0.03, "{ke}");
    }

    #[test]
    fn the_measurement_is_the_same_at_any_tick() {
        let mut m = MotorConstant::default();
        run_ticks(&mut m, 600.0, 0.2, 120, 87.0, 3, 8.4);
        assert!((m.measured().expect("measured") / 0.009 - 1.0).abs() < 0.03);
        // And a window's 200 ms bound holds at a tick that does not divide it.
        let mut m = MotorConstant::default();
        run_ticks(&mut m, 210.0, 1.45, 600, 87.0, 3, 8.4);
        assert!(m.windows <= 1, "{}", m.windows);
    }

    #[test]
    fn the_measurement_averages_its_windows() {
        // A light then a heavy free load: the heavy one's sample is high by ~5 %.
        let mut m = MotorConstant::default();
        let deg = run(&mut m, 600.0, 0.2, 48, 87.0);
        assert_eq!(m.windows, 1);
        let light = m.ke;
        assert!((light / 0.009 - 1.0).abs() < 0.02, "the first window is its own sample: {light}");
        run(&mut m, 800.0, 1.4, 45, deg);
        assert_eq!(m.windows, 2);
        // The heavy sample alone is 3-7 % high (resistance margin and quantisation): the
        // mean of the two, about half that.
        let ke = m.measured().unwrap();
        assert!(ke > light * 1.005 && ke < 0.009 * 1.04, "{light} < {ke}");
    }

    #[test]
    fn a_measurement_above_the_nominal_constant_is_not_trusted_for_speed() {
        // The pack read 25 % high: the back-EMF looks 25 % larger than the winding's.
        let dt = train();
        let mut m = MotorConstant::default();
        run_ticks(&mut m, 600.0, 0.2, 100, 87.0, 1, 10.5);
        assert!(m.measured().unwrap() > dt.kt * 1.2);
        assert!(m.ke_low(&dt) <= 0.009 * 0.97 + 1e-6, "{}", m.ke_low(&dt));
        // Nor a calibration that declares the motor stronger than the nominal one.
        let strong = DriveTrain { kt: 0.0108, ..dt };
        assert!(m.ke_low(&strong) <= 0.009 * 0.97 + 1e-6);
        assert!(MotorConstant::default().ke_low(&strong) <= KT_BOTTOM + 1e-9, "unmeasured: the band's bottom");
    }

    #[test]
    fn the_measurement_errs_high_and_only_by_the_resistance_margin() {
        // A heavy free load (1.4 A): the resistance term is 18 % of the voltage, and taken
        // 20 % low, the sample is high by 1.4 x 0.13 / (V - I R) of ke, about 5 %.
        let mut m = MotorConstant::default();
        run(&mut m, 800.0, 1.4, 100, 87.0);
        let ke = m.measured().expect("measured");
        let high = 1.0 + 1.4 * 0.65 * 0.2 / (0.8 * 8.4 - 1.4 * 0.65);
        assert!(ke >= 0.009 && ke <= 0.009 * high * 1.02, "{ke} vs {}", 0.009 * high);
    }

    #[test]
    fn opening_measures_as_closing_does() {
        let mut m = MotorConstant::default();
        run(&mut m, -600.0, 0.2, 100, 50.0);
        assert!((m.measured().expect("measured") / 0.009 - 1.0).abs() < 0.03);
    }

    #[test]
    fn a_contact_a_weak_drive_or_a_reversal_is_no_measurement() {
        for (duty, current, what) in [(600.0, 1.6, "a contact's current"), (150.0, 0.1, "a weak drive")] {
            let mut m = MotorConstant::default();
            run(&mut m, duty, current, 300, 87.0);
            assert_eq!(m.measured(), None, "{what}");
        }
        // Reversing every 20 ms: no window spans a direction's 4 deg, nothing is measured.
        let mut m = MotorConstant::default();
        let mut deg = 60.0;
        for k in 0..20 {
            deg = run(&mut m, if k % 2 == 0 { 600.0 } else { -600.0 }, 0.2, 20, deg);
        }
        assert_eq!(m.measured(), None, "no window across a reversal");
        // And a slow drive that never turns a window's 4 deg within 200 ms starts again.
        let mut m = MotorConstant::default();
        run(&mut m, 210.0, 1.45, 600, 87.0);
        assert!(m.windows <= 1, "{}", m.windows);
    }

    #[test]
    fn the_speed_limits_take_the_constant_low() {
        let dt = train();
        assert!((MotorConstant::default().ke_low(&dt) - 0.0072).abs() < 1e-6, "unmeasured: 20 % low");
        let mut m = MotorConstant::default();
        run(&mut m, 600.0, 0.2, 100, 87.0);
        let ke = m.measured().unwrap();
        let low = m.ke_low(&dt);
        assert!(low < ke && (low / ke.min(0.009) - 0.97).abs() < 1e-4, "{low} {ke}");
        assert!(m.kt_high(&dt) > ke && (m.kt_high(&dt) / ke.max(dt.kt) - 1.03).abs() < 1e-4);
    }

    #[test]
    fn a_battery_reading_low_cannot_lower_the_torque_constant_used() {
        let dt = train();
        let mut m = MotorConstant::default();
        // The true 8.4 V read as 6.7 V: the back-EMF looks 20 % smaller.
        let (v_true, i): (f32, f32) = (0.6 * 8.4, 0.2);
        let dps = ((v_true - i * 0.65) / 0.009 / 336.0).to_degrees();
        for t in 0..200 {
            m.update(&dt, 600.0, 6.72, i, 87.0 - dps * t as f32 / 1000.0, 1.0);
        }
        assert!(m.measured().unwrap() < 0.0080);
        // The estimate's side takes the pack as full: the true constant, with its margin.
        assert!(m.kt_high(&dt) >= 0.009 * 1.02, "{}", m.kt_high(&dt));
        // Even when the calibration declares the weakest motor of the band.
        let weak = DriveTrain { kt: 0.0072, ..dt };
        assert!(m.kt_high(&weak) >= 0.009 * 1.02, "{}", m.kt_high(&weak));
    }

    #[test]
    fn no_calibration_in_the_bands_lowers_the_estimate_below_the_hardwares_top() {
        let dt = train();
        let table = Mechanisms::new(1).opposed;
        let m = MotorConstant::default();
        let reference = Estimate::new(&dt, &m, &table, 65.0, 0.0).force_per_a;
        // Every corner of the bands of the constants the estimate rests on.
        let (kt, ratio, gear, trans, tol, ktol, i0) = (
            band::TORQUE_CONSTANT,
            band::GEAR_RATIO,
            band::GEAR_EFFICIENCY,
            band::TRANSMISSION_EFFICIENCY,
            band::EFFICIENCY_TOLERANCE,
            band::TORQUE_CONSTANT_TOLERANCE,
            band::NO_LOAD_CURRENT,
        );
        let pick = |b: (i64, i64), k: u32| if k == 0 { b.0 as f32 } else { b.1 as f32 };
        for corner in 0..128u32 {
            let bit = |n: u32| (corner >> n) & 1;
            let c = DriveTrain {
                kt: pick(kt, bit(0)) * 1e-6,
                ratio: pick(ratio, bit(1)) * 0.01,
                eta_gear: pick(gear, bit(2)) * 1e-3,
                eta_trans: pick(trans, bit(3)) * 1e-3,
                eta_tol: pick(tol, bit(4)) * 1e-3,
                kt_tol: pick(ktol, bit(5)) * 1e-3,
                i0: pick(i0, bit(6)) * 1e-3,
                ..dt
            };
            let e = Estimate::new(&c, &m, &table, 65.0, 0.0);
            assert!(e.force_per_a >= reference * 0.9999, "corner {corner:07b}: {} < {reference}", e.force_per_a);
            assert!(e.current_for(&c, 10.0) <= e.current_for(&dt, 10.0) + 1e-6, "the friction current");
            assert!(m.ke_low(&c) <= m.ke_low(&dt) + 1e-9, "the speed limits' constant");
        }
    }

    #[test]
    fn the_current_for_a_force_is_the_estimates_inverse() {
        let dt = train();
        let table = Mechanisms::new(1).opposed;
        let est = Estimate::new(&dt, &MotorConstant::default(), &table, 60.0, 0.5);
        for f in [5.0, 20.0, 80.0] {
            let i = est.current_for(&dt, f);
            assert!(i > dt.i0, "the friction current on top");
            assert!((est.force_n(&dt, i, 0.0) - f).abs() < 1e-3 * f, "{f} N at {i} A");
        }
    }

    #[test]
    fn the_stroke_gear_is_the_tables_slope_and_its_mean_at_the_stops() {
        let dt = train();
        for table in [Mechanisms::new(1).opposed, Mechanisms::new(1).lateral] {
            for share in [0.25, 0.5, 0.75] {
                let deg = table.closed_deg + share * (table.open_deg - table.closed_deg);
                // The slope by a finer difference than the function's own.
                let slope = (table.aperture_mm(deg + 0.25) - table.aperture_mm(deg - 0.25)) / 0.5;
                let want = dt.ratio * core::f32::consts::PI / 180.0 / slope;
                let g = motor_rad_per_mm(&dt, &table, deg);
                assert!((g / want - 1.0).abs() < 0.03, "{deg} deg: {g} vs {want} rad/mm");
            }
            // Past the closed stop the table is flat: the stroke's mean gear.
            let stroke = table.aperture_mm(table.open_deg) - table.aperture_mm(table.closed_deg);
            let mean = dt.ratio * core::f32::consts::PI / 180.0 / (stroke / (table.open_deg - table.closed_deg));
            let g = motor_rad_per_mm(&dt, &table, table.closed_deg - 5.0);
            assert!((g / mean - 1.0).abs() < 1e-3, "{g} vs {mean}");
        }
    }

    #[test]
    fn a_stiffer_contact_or_a_smaller_budget_means_a_slower_approach() {
        let dt = train();
        let g = motor_rad_per_mm(&dt, &Mechanisms::new(1).opposed, 60.0);
        assert!((2.0..3.5).contains(&g), "{g} rad/mm");
        let w = impact_omega(&dt, dt.kt, 10.0, g);
        assert!(impact_omega(&dt, dt.kt, 5.0, g) < w);
        assert!(impact_omega(&DriveTrain { stiffness_n_per_mm: 36.0, ..dt }, dt.kt, 10.0, g) < w);
        assert!(impact_omega(&dt, 0.8 * dt.kt, 10.0, g) < w, "a weaker motor reacts slower");
        // 10 N over 18 N/mm in 1 ms + 2 tau_m (hot): 127 mm/s.
        let reaction = 0.001 + 2.0 * dt.tau_m_s() * HOT_WINDING;
        assert!(((w / g) - 10.0 / (18.0 * reaction)).abs() < 1.0, "{}", w / g);
    }
}
