//! What the prosthetist tunes, read from the dictionary's values into typed structs, each in
//! the units its field names: the dictionary's declared scales do the conversion
//! ([`Values::physical`], [`Values::si`]). The few entries whose unit od cannot name (sensor
//! gains per ADC count, the torque constant in µN.m/A, the inertia in g.mm², the stiffness
//! in 0.1 N/mm) are converted here by the factor their CLI name and description state.

use myohand_od::table::grip_mode;

use super::emg::EmgTuning;
use super::force::DriveTrain;
use super::stall::StallTuning;
use super::supervisor::Readings;
use super::thermal::ThermalTuning;
use super::Sensors;
use crate::values::Values;

/// Micro-units (a gain in µA or µV per count) to units.
const MICRO: f32 = 1e-6;
/// Milli-units (a gain in mdeg or m°C per count) to units.
const MILLI: f32 = 1e-3;

/// The command the master wrote (0x2000).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusCommand {
    pub code: u8,
    pub speed_permille: f32,
    pub aperture_mm: f32,
    pub force_n: f32,
}

impl BusCommand {
    pub fn read(v: &Values) -> BusCommand {
        BusCommand {
            code: v.of::<0x2000, 1>() as u8,
            speed_permille: v.physical::<0x2000, 2>(),
            aperture_mm: v.physical::<0x2000, 3>(),
            force_n: v.physical::<0x2000, 4>(),
        }
    }
}

/// The grip's limits and motion (0x2100).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripTuning {
    pub max_force_opposed_n: f32,
    pub max_force_lateral_n: f32,
    pub max_close_permille: f32,
    pub max_open_permille: f32,
    /// 0: no command timeout.
    pub timeout_ms: f32,
    pub accel_permille_per_10ms: f32,
    pub decel_permille_per_10ms: f32,
    pub end_zone_deg: f32,
    pub squeeze_permille: f32,
}

impl GripTuning {
    pub fn read(v: &Values) -> GripTuning {
        GripTuning {
            max_force_opposed_n: v.physical::<0x2100, 1>(),
            max_force_lateral_n: v.physical::<0x2100, 2>(),
            max_close_permille: v.physical::<0x2100, 3>(),
            max_open_permille: v.physical::<0x2100, 4>(),
            timeout_ms: v.physical::<0x2100, 5>(),
            accel_permille_per_10ms: v.physical::<0x2100, 6>(),
            decel_permille_per_10ms: v.physical::<0x2100, 7>(),
            end_zone_deg: v.physical::<0x2100, 8>(),
            squeeze_permille: v.physical::<0x2100, 9>(),
        }
    }

    /// The force limit of a grip mode (between positions: the opposed one).
    pub fn max_force_n(&self, mode: u8) -> f32 {
        if mode == grip_mode::LATERAL {
            self.max_force_lateral_n
        } else {
            self.max_force_opposed_n
        }
    }
}

/// The EMG input (0x2200): its source, and the shaping of the two channels.
pub fn emg(v: &Values) -> (bool, EmgTuning) {
    let t = EmgTuning {
        dead_close: v.of::<0x2200, 2>() as u16,
        dead_open: v.of::<0x2200, 3>() as u16,
        full_close: v.of::<0x2200, 4>() as u16,
        full_open: v.of::<0x2200, 5>() as u16,
        squared: v.of::<0x2200, 6>() != 0,
        swap: v.of::<0x2200, 7>() != 0,
        format: super::emg::Format::from_raw(v.of::<0x2200, 8>()),
    };
    (v.of::<0x2200, 1>() != 0, t)
}

/// The stall detection (0x2300), with the motor's resistance.
pub fn stall(v: &Values) -> StallTuning {
    StallTuning {
        ratio_permille: v.physical::<0x2300, 1>(),
        current_a: v.si::<0x2300, 2>(),
        detect_ms: v.physical::<0x2300, 3>(),
        short_ms: v.physical::<0x2300, 4>(),
        long_ms: v.physical::<0x2300, 5>(),
        restart_factor: v.si::<0x2300, 6>(),
        min_command_permille: v.physical::<0x2300, 7>(),
        resistance_ohm: v.si::<0x2300, 8>(),
    }
}

/// The thermal model (0x2400).
pub fn thermal(v: &Values) -> ThermalTuning {
    ThermalTuning {
        rotor_k_per_w: v.physical::<0x2400, 1>(),
        rotor_tau_s: v.physical::<0x2400, 2>(),
        stator_k_per_w: v.physical::<0x2400, 3>(),
        stator_tau_s: v.physical::<0x2400, 4>(),
        ambient_c: v.physical::<0x2400, 5>(),
        stator_limit_c: v.physical::<0x2400, 6>(),
        rotor_limit_c: v.physical::<0x2400, 7>(),
        difference_limit_c: v.physical::<0x2400, 8>(),
        hysteresis_c: v.physical::<0x2400, 9>(),
    }
}

/// The battery protection (0x2500).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatteryTuning {
    pub undervoltage_v: f32,
    pub filter_s: f32,
    pub hysteresis_v: f32,
    pub full_v: f32,
    pub plausible_min_v: f32,
}

impl BatteryTuning {
    pub fn read(v: &Values) -> BatteryTuning {
        BatteryTuning {
            undervoltage_v: v.si::<0x2500, 1>(),
            filter_s: v.si::<0x2500, 2>(),
            hysteresis_v: v.si::<0x2500, 3>(),
            full_v: v.si::<0x2500, 4>(),
            plausible_min_v: v.si::<0x2500, 5>(),
        }
    }
}

/// The sensors' calibration (0x2600): ADC counts to physical readings, and the thumb's
/// positions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    pub current_a_per_count: f32,
    pub current_offset_counts: f32,
    pub battery_v_per_count: f32,
    pub temperature_c_per_count: f32,
    pub finger_offset_deg: f32,
    pub finger_deg_per_count: f32,
    pub thumb_offset_deg: f32,
    pub thumb_deg_per_count: f32,
    /// Below this retropulsion angle the thumb is opposed.
    pub opposed_below_deg: f32,
    /// Above this one it is lateral.
    pub lateral_above_deg: f32,
}

impl Calibration {
    pub fn read(v: &Values) -> Calibration {
        Calibration {
            current_a_per_count: v.physical::<0x2600, 1>() * MICRO,
            current_offset_counts: v.physical::<0x2600, 2>(),
            battery_v_per_count: v.physical::<0x2600, 3>() * MICRO,
            temperature_c_per_count: v.physical::<0x2600, 4>() * MILLI,
            finger_offset_deg: v.physical::<0x2600, 5>(),
            finger_deg_per_count: v.physical::<0x2600, 6>() * MILLI,
            thumb_offset_deg: v.physical::<0x2600, 7>(),
            thumb_deg_per_count: v.physical::<0x2600, 8>() * MILLI,
            opposed_below_deg: v.physical::<0x2600, 9>(),
            lateral_above_deg: v.physical::<0x2600, 10>(),
        }
    }

    /// The sensors' counts as readings (a current under the offset reads 0 A).
    pub fn readings(&self, s: &Sensors) -> Readings {
        Readings {
            current_a: ((s.current_counts as f32 - self.current_offset_counts) * self.current_a_per_count).max(0.0),
            vbat: s.battery_counts as f32 * self.battery_v_per_count,
            finger_deg: self.finger_offset_deg + s.finger_counts as f32 * self.finger_deg_per_count,
            thumb_deg: self.thumb_offset_deg + s.thumb_counts as f32 * self.thumb_deg_per_count,
            temperature_c: s.temperature_counts as f32 * self.temperature_c_per_count,
            current_counts: s.current_counts,
            finger_counts: s.finger_counts,
            thumb_counts: s.thumb_counts,
            temperature_counts: s.temperature_counts,
            emg: (s.emg_close, s.emg_open),
        }
    }

    /// The grip mode the thumb's position makes.
    pub fn grip_mode(&self, thumb_deg: f32) -> u8 {
        if thumb_deg < self.opposed_below_deg {
            grip_mode::OPPOSED
        } else if thumb_deg > self.lateral_above_deg {
            grip_mode::LATERAL
        } else {
            grip_mode::UNKNOWN
        }
    }
}

/// The drive train (0x2800), with the motor's resistance (0x2300:8) and the pack's full
/// voltage (0x2500:4).
pub fn drive_train(v: &Values) -> DriveTrain {
    DriveTrain {
        kt: v.physical::<0x2800, 1>() * MICRO,
        i0: v.si::<0x2800, 2>(),
        // Motor turns per finger turn, x100.
        ratio: v.physical::<0x2800, 3>() * 0.01,
        eta_gear: v.si::<0x2800, 4>(),
        eta_trans: v.si::<0x2800, 5>(),
        resistance: v.si::<0x2300, 8>(),
        eta_tol: v.si::<0x2800, 6>(),
        kt_tol: v.si::<0x2800, 7>(),
        // g.mm2 = 1e-3 kg x 1e-6 m2.
        inertia: v.physical::<0x2800, 8>() * 1e-9,
        // In 0.1 N/mm.
        stiffness_n_per_mm: v.physical::<0x2800, 9>() * 0.1,
        v_full: v.si::<0x2500, 4>(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Node, RamNvm};
    use myohand_od::ordinal;

    fn values(writes: &[(u16, u8, u32)]) -> Node<RamNvm> {
        let mut node = Node::new(16, RamNvm::default(), 0);
        for &(i, s, raw) in writes {
            node.set_slot(ordinal(i, s), raw);
        }
        node
    }

    fn close(got: f32, want: f32) -> bool {
        (got - want).abs() <= 1e-5 * want.abs().max(1.0)
    }

    // The expected figures below are written from each entry's unit as OBJECTS.md states it
    // (a 0.1 N force of 450 is 45 N), not computed from the dictionary's scales.

    #[test]
    fn the_grip_tuning_reads_in_newtons_per_mille_milliseconds_and_degrees() {
        let n = values(&[(0x2100, 1, 450), (0x2100, 2, 310), (0x2100, 5, 250), (0x2100, 8, 275), (0x2100, 9, 140)]);
        let g = GripTuning::read(n.values());
        assert!(close(g.max_force_opposed_n, 45.0) && close(g.max_force_lateral_n, 31.0));
        assert!(close(g.timeout_ms, 250.0) && close(g.end_zone_deg, 2.75) && close(g.squeeze_permille, 140.0));
        assert_eq!(g.max_force_n(grip_mode::LATERAL), g.max_force_lateral_n);
        assert_eq!(g.max_force_n(grip_mode::UNKNOWN), g.max_force_opposed_n, "between positions: the opposed limit");
    }

    #[test]
    fn the_stall_tuning_reads_amperes_ohms_and_a_ratio() {
        let n = values(&[(0x2300, 1, 812), (0x2300, 2, 2345), (0x2300, 3, 61), (0x2300, 6, 1234), (0x2300, 8, 700)]);
        let t = stall(n.values());
        assert!(close(t.ratio_permille, 812.0) && close(t.current_a, 2.345) && close(t.detect_ms, 61.0));
        assert!(close(t.restart_factor, 1.234) && close(t.resistance_ohm, 0.7));
    }

    #[test]
    fn the_thermal_tuning_reads_signed_tenths_of_a_degree() {
        let minus_12_3 = (-123i16) as u16 as u32;
        let n = values(&[(0x2400, 1, 612), (0x2400, 2, 93), (0x2400, 5, minus_12_3), (0x2400, 7, 1555)]);
        let t = thermal(n.values());
        assert!(close(t.rotor_k_per_w, 6.12) && close(t.rotor_tau_s, 9.3));
        assert!(close(t.ambient_c, -12.3), "a signed entry: {}", t.ambient_c);
        assert!(close(t.rotor_limit_c, 155.5));
    }

    #[test]
    fn the_battery_tuning_reads_volts_and_seconds() {
        let n = values(&[(0x2500, 1, 7100), (0x2500, 2, 300), (0x2500, 3, 250), (0x2500, 4, 8400), (0x2500, 5, 5000)]);
        let b = BatteryTuning::read(n.values());
        assert!(close(b.undervoltage_v, 7.1) && close(b.filter_s, 30.0) && close(b.hysteresis_v, 0.25));
        assert!(close(b.full_v, 8.4) && close(b.plausible_min_v, 5.0));
    }

    #[test]
    fn the_calibration_turns_counts_into_readings_and_the_thumb_into_a_mode() {
        let minus_5 = (-500i16) as u16 as u32;
        let n = values(&[
            (0x2600, 1, 34912),
            (0x2600, 2, 3),
            (0x2600, 5, 4000),
            (0x2600, 6, 100),
            (0x2600, 7, minus_5),
            (0x2600, 9, 1500),
            (0x2600, 10, 7500),
        ]);
        let c = Calibration::read(n.values());
        let s = Sensors { current_counts: 103, finger_counts: 200, thumb_counts: 100, ..Sensors::default() };
        let r = c.readings(&s);
        assert!(close(r.current_a, 100.0 * 34912e-6), "{}", r.current_a);
        assert!(close(r.finger_deg, 40.0 + 20.0) && close(r.thumb_deg, -5.0 + 10.0));
        assert_eq!(c.readings(&Sensors { current_counts: 0, ..s }).current_a, 0.0, "under the offset: 0 A");
        assert_eq!(
            (c.grip_mode(14.9), c.grip_mode(40.0), c.grip_mode(75.1)),
            (grip_mode::OPPOSED, grip_mode::UNKNOWN, grip_mode::LATERAL)
        );
    }

    #[test]
    fn the_drive_train_reads_its_own_units() {
        let n = values(&[
            (0x2800, 1, 9000),
            (0x2800, 2, 50),
            (0x2800, 3, 33600),
            (0x2800, 4, 345),
            (0x2800, 8, 160),
            (0x2800, 9, 180),
            (0x2300, 8, 650),
            (0x2500, 4, 8400),
        ]);
        let d = drive_train(n.values());
        assert!(close(d.kt, 0.009) && close(d.i0, 0.05) && close(d.ratio, 336.0) && close(d.eta_gear, 0.345));
        assert!(close(d.inertia, 1.6e-7) && close(d.stiffness_n_per_mm, 18.0));
        assert!(close(d.resistance, 0.65) && close(d.v_full, 8.4));
    }
}
