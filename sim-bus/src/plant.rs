//! The simulated hand's physics: what the firmware drives and senses.
//!
//! - DC motor (Portescap 22N78 class: R 0.65 ohm as the prototype's firmware, kt = ke
//!   9 mN.m/A, rotor inertia 1.6 g.cm2, friction as a no-load current of 50 mA) behind an
//!   H-bridge (VNH5019-like: V = duty x Vbat, brake shorts the motor; current sense with
//!   noise).
//! - Gear train: K24 4:1, irreversible worm 20:1, 1.8:1, 2.33:1 (336:1, efficiency 0.345):
//!   a torque on the fingers never turns the motor (the worm self-locks).
//! - Mechanism: the paper's cable hand (or the four-bar), from `myohand-kinematics`, in the
//!   grip mode the thumb is in; hard stops at the open stop and at finger-thumb contact.
//! - Thumb retropulsion joint: two detents (0 and 90 deg) held by a spring blade up to an
//!   indexing torque; the silicone glove pulls it towards opposed (it is moulded opposed),
//!   and the grip force adds a torque in lateral: close to the indexing torque, as the
//!   paper's user found, the thumb can snap back.
//! - Grasped objects: a size and a stiffness; the contact force by the kinematics' virtual
//!   work. Battery: open-circuit voltage with the charge, internal resistance (sag).
//!   Motor temperatures: the two-node model with the datasheet-like constants.
//!
//! Deterministic: the sensor noise comes from a seeded generator.

use myohand_device::hand::Sensors;
use myohand_kinematics::{CableHand, FourBar, GripMode, Mechanism};

/// Physical constants of the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantParams {
    pub resistance_ohm: f64,
    pub kt_nm_per_a: f64,
    pub rotor_inertia_kgm2: f64,
    pub friction_current_a: f64,
    pub gear_ratio: f64,
    pub gear_efficiency: f64,
    pub transmission_efficiency: f64,
    pub battery_full_v: f64,
    pub battery_empty_v: f64,
    pub battery_capacity_ah: f64,
    pub battery_resistance_ohm: f64,
    /// Spring-blade detent: torque that lifts the pin out of a groove (N.m).
    pub indexing_torque_nm: f64,
    /// Glove torque on the retropulsion joint per rad away from opposed (N.m/rad).
    pub glove_thumb_nm_per_rad: f64,
    /// Lever of the grip force about the retropulsion axis in lateral (m).
    pub grip_force_lever_m: f64,
    /// Glove torque on the fingers, opposing closing, per rad from the open stop.
    pub glove_finger_nm_per_rad: f64,
    pub ambient_c: f64,
    /// The glove's silicone padding, in series with every object (N/mm).
    pub padding_n_per_mm: f64,
    /// Current-sense noise (ADC counts, peak).
    pub current_noise_counts: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            resistance_ohm: 0.65,
            kt_nm_per_a: 0.009,
            rotor_inertia_kgm2: 1.6e-7,
            friction_current_a: 0.05,
            gear_ratio: 336.0,
            gear_efficiency: 0.345,
            transmission_efficiency: 0.87,
            battery_full_v: 8.4,
            battery_empty_v: 6.6,
            battery_capacity_ah: 1.5,
            battery_resistance_ohm: 0.12,
            indexing_torque_nm: 0.35,
            glove_thumb_nm_per_rad: 0.12,
            grip_force_lever_m: 0.006,
            glove_finger_nm_per_rad: 0.15,
            ambient_c: 21.0,
            padding_n_per_mm: 8.0,
            current_noise_counts: 1.0,
        }
    }
}

/// An object between the fingers and the thumb.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub size_mm: f64,
    pub stiffness_n_per_mm: f64,
}

/// The plant's state.
#[derive(Clone, Debug)]
pub struct Plant {
    pub p: PlantParams,
    opposed: Mech,
    lateral: Mech,
    /// Motor speed (rad/s, > 0 closes).
    pub motor_rad_s: f64,
    pub current_a: f64,
    pub finger_rad: f64,
    /// Retropulsion angle (rad): 0 opposed, pi/2 lateral.
    pub thumb_rad: f64,
    thumb_target_rad: Option<f64>,
    pub object: Option<Object>,
    pub charge_ah: f64,
    pub battery_v: f64,
    pub rotor_c: f64,
    pub stator_c: f64,
    pub grip_force_n: f64,
    /// Force on the sensors' finger channel: a broken wire reads 0.
    pub finger_sensor_broken: bool,
    /// The two EMG electrodes (close, open), ADC counts.
    pub emg: (u16, u16),
    rng: u64,
}

/// The mechanism of one grip mode.
#[derive(Clone, Copy, Debug)]
#[allow(clippy::large_enum_variant)] // two per plant, never moved in a hot loop
enum Mech {
    FourBar(FourBar),
    Cable(CableHand),
}

impl Mech {
    fn finger_range(&self) -> (f64, f64) {
        match self {
            Mech::FourBar(m) => m.finger_range(),
            Mech::Cable(m) => m.finger_range(),
        }
    }
    fn state(&self, t: f64) -> Result<myohand_kinematics::State, myohand_kinematics::KinError> {
        match self {
            Mech::FourBar(m) => m.state(t),
            Mech::Cable(m) => m.state(t),
        }
    }
}

const LATERAL: f64 = std::f64::consts::FRAC_PI_2;

impl Plant {
    /// The cable hand (mechanism 1) or the four-bar (0), fully open, thumb opposed.
    pub fn new(p: PlantParams, mechanism: u8, seed: u64) -> Plant {
        let (opposed, lateral) = if mechanism == 0 {
            (Mech::FourBar(FourBar::paper()), Mech::FourBar(FourBar::paper()))
        } else {
            (Mech::Cable(CableHand::paper(GripMode::Opposed)), Mech::Cable(CableHand::paper(GripMode::Lateral)))
        };
        let open = opposed.finger_range().1;
        Plant {
            p,
            opposed,
            lateral,
            motor_rad_s: 0.0,
            current_a: 0.0,
            finger_rad: open,
            thumb_rad: 0.0,
            thumb_target_rad: None,
            object: None,
            charge_ah: p.battery_capacity_ah,
            battery_v: p.battery_full_v,
            rotor_c: p.ambient_c,
            stator_c: p.ambient_c,
            grip_force_n: 0.0,
            finger_sensor_broken: false,
            emg: (0, 0),
            rng: seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407),
        }
    }

    fn mechanism(&self) -> &Mech {
        if self.thumb_rad > LATERAL / 2.0 {
            &self.lateral
        } else {
            &self.opposed
        }
    }

    /// The finger stroke of the present grip: (contact, open stop), rad.
    pub fn finger_range(&self) -> (f64, f64) {
        self.mechanism().finger_range()
    }

    /// Aperture now (mm).
    pub fn aperture_mm(&self) -> f64 {
        self.mechanism().state(self.clamped_finger()).map(|s| s.aperture_mm).unwrap_or(0.0)
    }

    fn clamped_finger(&self) -> f64 {
        let (lo, hi) = self.finger_range();
        self.finger_rad.clamp(lo, hi)
    }

    /// The user moves the thumb by hand to a position (0 opposed, 90 deg lateral).
    pub fn move_thumb(&mut self, deg: f64) {
        self.thumb_target_rad = Some(deg.to_radians());
    }

    /// Places an object between finger and thumb (or removes it).
    pub fn set_object(&mut self, object: Option<Object>) {
        self.object = object;
    }

    fn noise(&mut self) -> f64 {
        self.rng = self.rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.rng >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
    }

    /// Advances `dt_s` with the H-bridge at `duty_permille` (brake when 0 and `brake`).
    pub fn step(&mut self, dt_s: f64, duty_permille: i16, brake: bool) {
        // 100 us steps: a tenth of the motor's 1.3 ms mechanical time constant.
        let sub = 10;
        let h = dt_s / sub as f64;
        let p = self.p;
        let (lo, hi) = self.finger_range();
        let fin = self.clamped_finger();
        let st = self.mechanism().state(fin).ok();
        let fpn = st.map(|s| s.grip_force_n(1.0).min(1e4)).unwrap_or(10.0);
        let aperture = st.map(|s| s.aperture_mm).unwrap_or(0.0);
        // Contact force from the object (a spring), by the kinematics.
        // The object in series with the glove's padding.
        let k_eff = |o: &Object| 1.0 / (1.0 / o.stiffness_n_per_mm + 1.0 / p.padding_n_per_mm);
        let object_force = match self.object {
            Some(o) if aperture < o.size_mm => k_eff(&o) * (o.size_mm - aperture),
            _ => 0.0,
        };
        // Torque the fingers need against the object and the glove (N.m at the fingers).
        let finger_load = object_force / (p.transmission_efficiency * fpn) + p.glove_finger_nm_per_rad * (hi - fin);
        for _ in 0..sub {
            let v_batt = self.battery_v;
            let v = duty_permille as f64 / 1000.0 * v_batt;
            let open_circuit = duty_permille == 0 && !brake;
            self.current_a = if open_circuit { 0.0 } else { (v - p.kt_nm_per_a * self.motor_rad_s) / p.resistance_ohm };
            let drive = p.kt_nm_per_a * self.current_a;
            // Coulomb friction opposes motion; at rest it holds (up to its level) and pushes nothing.
            let friction = if self.motor_rad_s == 0.0 {
                0.0
            } else {
                p.kt_nm_per_a * p.friction_current_a * self.motor_rad_s.signum()
            };
            let stuck = self.motor_rad_s == 0.0 && drive.abs() <= p.kt_nm_per_a * p.friction_current_a;
            // The load resists closing only (the worm does not let it drive the motor).
            let load_m = if self.motor_rad_s > 0.0 || drive > 0.0 {
                finger_load / (p.gear_ratio * p.gear_efficiency)
            } else {
                0.0
            };
            let net = drive - friction - load_m.max(0.0) * if self.motor_rad_s >= 0.0 { 1.0 } else { 0.0 };
            let mut w = self.motor_rad_s + net / p.rotor_inertia_kgm2 * h;
            // Self-locking: torque alone never reverses the motor against the drive direction.
            if self.motor_rad_s > 0.0 && w < 0.0 && drive <= 0.0 || self.motor_rad_s < 0.0 && w > 0.0 && drive >= 0.0 {
                w = 0.0;
            }
            if self.motor_rad_s == 0.0 && drive.abs() <= friction.abs() + load_m && drive > 0.0 {
                w = w.max(0.0);
            }
            if stuck {
                w = 0.0;
            }
            self.motor_rad_s = w;
            self.finger_rad -= w / p.gear_ratio * h;
            // Hard stops: the open stop and finger-thumb contact.
            if self.finger_rad >= hi && self.motor_rad_s < 0.0 || self.finger_rad <= lo && self.motor_rad_s > 0.0 {
                self.finger_rad = self.finger_rad.clamp(lo, hi);
                self.motor_rad_s = 0.0;
            }
            // An incompressible object stops the fingers too.
            if let Some(o) = self.object {
                let max_force = k_eff(&o) * o.size_mm;
                if object_force >= max_force * 0.999 && self.motor_rad_s > 0.0 {
                    self.motor_rad_s = 0.0;
                }
            }
            // Battery and motor heating.
            let i = self.current_a.abs();
            self.charge_ah = (self.charge_ah - i * h / 3600.0).max(0.0);
            let soc = self.charge_ah / p.battery_capacity_ah;
            let ocv = p.battery_empty_v + (p.battery_full_v - p.battery_empty_v) * soc;
            self.battery_v = ocv - p.battery_resistance_ohm * i;
            let power = p.resistance_ohm * i * i;
            let (c_r, c_s) = (9.0 / 6.0, 750.0 / 7.0);
            let r_s = (self.rotor_c - self.stator_c) / 6.0;
            let s_a = (self.stator_c - p.ambient_c) / 7.0;
            self.rotor_c += (power - r_s) / c_r * h;
            self.stator_c += (r_s - s_a) / c_s * h;
        }
        self.grip_force_n = object_force;
        // The thumb: moved by the user, or snapped back by glove and grip force.
        if let Some(target) = self.thumb_target_rad {
            let step = (400f64).to_radians() * dt_s;
            let d = target - self.thumb_rad;
            if d.abs() <= step {
                self.thumb_rad = target;
                self.thumb_target_rad = None;
            } else {
                self.thumb_rad += step * d.signum();
            }
        } else if self.thumb_rad > LATERAL / 2.0 {
            let torque = p.glove_thumb_nm_per_rad * self.thumb_rad + self.grip_force_n * p.grip_force_lever_m;
            if torque > p.indexing_torque_nm {
                self.thumb_target_rad = Some(0.0); // out of the groove: back to opposed
            }
        }
    }

    /// The sensor readings the firmware sees (default calibration of 0x2600).
    pub fn sensors(&mut self) -> Sensors {
        let noise = self.noise() * self.p.current_noise_counts;
        let current_counts = (self.current_a.abs() / 34.912e-3 + noise).clamp(0.0, 1023.0) as u16;
        let battery_counts = (self.battery_v / 9.775e-3).clamp(0.0, 1023.0) as u16;
        let finger_deg = self.finger_rad.to_degrees();
        let finger_counts =
            if self.finger_sensor_broken { 0 } else { ((finger_deg - 40.0) / 0.1).round().clamp(0.0, 1023.0) as u16 };
        let thumb_counts = ((self.thumb_rad.to_degrees() + 5.0) / 0.1).round().clamp(0.0, 1023.0) as u16;
        let temperature_counts = (self.p.ambient_c / 0.488).round() as u16;
        Sensors {
            current_counts,
            battery_counts,
            finger_counts,
            thumb_counts,
            temperature_counts,
            emg_close: self.emg.0,
            emg_open: self.emg.1,
        }
    }
}
