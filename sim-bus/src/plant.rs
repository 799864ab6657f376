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
//!   The kinematics are sampled once per grip mode on a fine table (1,024 points over the
//!   stroke, interpolated: within 0.01 mm of the solver).
//! - Transmission compliance, from the materials ([`PlantParams::transmission_n_per_mm`]):
//!   the flexor is a 1 mm steel wire rope (the paper's prototype) whose stretch moves the
//!   thumb tip by (thumb length / cable lever) per mm, so its stiffness at the grip is
//!   EA/L x (lever / thumb length)^2, in series with the bending of the finger and thumb
//!   bodies. It sits between the mechanism and the contact, in series with the glove's
//!   padding and the object.
//! - Thumb retropulsion joint: two detents (0 and 90 deg) held by a spring blade up to an
//!   indexing torque; the silicone glove pulls it towards opposed (it is moulded opposed),
//!   and the grip force adds a torque in lateral: close to the indexing torque, as the
//!   paper's user found, the thumb can snap back.
//! - Grasped objects: a size and a stiffness (or rigid: no glove between it and the hand);
//!   the contact force by the kinematics' virtual work. Battery: open-circuit voltage with
//!   the charge, internal resistance (sag). Motor temperatures: the two-node model with the
//!   datasheet-like constants.
//! - Sensor faults ([`SensorFault`]): a reading stuck, scaled, or open, in the sensor's own
//!   unit, between the physics and the ADC.
//!
//! Deterministic: the sensor noise comes from a seeded generator. The true contact force is
//! sampled every 100 us sub-step ([`Plant::peak_force_n`]): the oracle of the force tests.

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
    /// The glove's silicone padding, in series with every object but a rigid one (N/mm).
    pub padding_n_per_mm: f64,
    /// Current-sense noise (ADC counts, peak).
    pub current_noise_counts: f64,
    /// Flexor cable: axial stiffness E A (N). A 1 mm 7x7 steel wire rope: 0.43 mm2 of
    /// metal (fill factor 0.55) at the rope modulus of about 100 GPa (strands: about half
    /// of steel's 200 GPa).
    pub cable_ea_n: f64,
    /// Flexor length under load: finger winder to idler pulley to thumb eyelet (mm).
    pub cable_length_mm: f64,
    /// The four-bar's rod instead (mechanism 0): a 3 mm steel rod of 40 mm, E A / L (N/mm),
    /// acting on the thumb at l_2 = 13 mm of its 52 mm.
    pub rod_n_per_mm: f64,
    /// Bending of the finger body at its contact point M (N/mm): additively manufactured
    /// aluminium (E 70 GPa), a hollow box 16 x 18 mm with 2 mm walls, 75 mm cantilever.
    pub finger_stiffness_n_per_mm: f64,
    /// Bending of the thumb at T: the same section, 52 mm.
    pub thumb_stiffness_n_per_mm: f64,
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
            cable_ea_n: 43_000.0,
            cable_length_mm: 80.0,
            rod_n_per_mm: 35_000.0,
            // 3 E I / L^3 with I = (16 x 18^3 - 12 x 14^3) / 12 = 5,032 mm4.
            finger_stiffness_n_per_mm: 2_500.0,
            thumb_stiffness_n_per_mm: 7_500.0,
        }
    }
}

/// A plant away from its nominal values, within the tolerances a production hand has.
/// A scenario's `[plant]` table; every scale defaults to 1.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Variation {
    pub kt_scale: f64,
    pub resistance_scale: f64,
    pub efficiency_scale: f64,
    pub glove_stiffness_scale: f64,
    /// The pack's internal resistance (an aged pack, a poor connector) and the current
    /// sense's noise: what the sensor checks must live with.
    pub pack_resistance_scale: f64,
    pub current_noise_scale: f64,
}

impl Default for Variation {
    fn default() -> Self {
        Variation {
            kt_scale: 1.0,
            resistance_scale: 1.0,
            efficiency_scale: 1.0,
            glove_stiffness_scale: 1.0,
            pack_resistance_scale: 1.0,
            current_noise_scale: 1.0,
        }
    }
}

impl PlantParams {
    /// These parameters varied: motor constant and resistance, gear efficiency, and the
    /// glove's stiffness (its padding and its resistance to closing).
    pub fn varied(self, v: Variation) -> PlantParams {
        PlantParams {
            kt_nm_per_a: self.kt_nm_per_a * v.kt_scale,
            resistance_ohm: self.resistance_ohm * v.resistance_scale,
            gear_efficiency: (self.gear_efficiency * v.efficiency_scale).min(0.95),
            padding_n_per_mm: self.padding_n_per_mm * v.glove_stiffness_scale,
            glove_finger_nm_per_rad: self.glove_finger_nm_per_rad * v.glove_stiffness_scale,
            battery_resistance_ohm: self.battery_resistance_ohm * v.pack_resistance_scale,
            current_noise_counts: self.current_noise_counts * v.current_noise_scale,
            ..self
        }
    }

    /// Stiffness of the transmission at the grip (N/mm of aperture), for a flexor lever of
    /// `lever_mm` on a thumb of `thumb_mm` (the cable hand), or the rod (the four-bar).
    pub fn transmission_n_per_mm(&self, flexor: Option<(f64, f64)>) -> f64 {
        let link = match flexor {
            Some((lever_mm, thumb_mm)) => {
                let ratio = (lever_mm / thumb_mm).abs().max(0.02);
                self.cable_ea_n / self.cable_length_mm * ratio * ratio
            }
            None => self.rod_n_per_mm * (13.0f64 / 52.0).powi(2),
        };
        1.0 / (1.0 / link + 1.0 / self.finger_stiffness_n_per_mm + 1.0 / self.thumb_stiffness_n_per_mm)
    }
}

/// An object between the fingers and the thumb.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub size_mm: f64,
    pub stiffness_n_per_mm: f64,
    /// Rigid and bare: no object compliance, and no glove padding in between (the glove
    /// torn, or a hand without one). Only the transmission gives.
    pub rigid: bool,
}

impl Object {
    pub fn soft(size_mm: f64, stiffness_n_per_mm: f64) -> Object {
        Object { size_mm, stiffness_n_per_mm, rigid: false }
    }
    pub fn rigid(size_mm: f64) -> Object {
        Object { size_mm, stiffness_n_per_mm: f64::INFINITY, rigid: true }
    }
}

/// A sensor of the hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Sensor {
    Battery,
    Current,
    Finger,
    Thumb,
    Temperature,
    EmgClose,
    EmgOpen,
    /// The over-current trip's comparator on the bridge's shunt (its own chain, apart from
    /// the current reading): stuck or offset, it sees that value; open, it never trips.
    Trip,
}

impl Sensor {
    pub const ALL: [Sensor; 8] = [
        Sensor::Battery,
        Sensor::Current,
        Sensor::Finger,
        Sensor::Thumb,
        Sensor::Temperature,
        Sensor::EmgClose,
        Sensor::EmgOpen,
        Sensor::Trip,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Sensor::Battery => "battery",
            Sensor::Current => "current",
            Sensor::Finger => "finger",
            Sensor::Thumb => "thumb",
            Sensor::Temperature => "temperature",
            Sensor::EmgClose => "emg-close",
            Sensor::EmgOpen => "emg-open",
            Sensor::Trip => "trip",
        }
    }

    pub fn from_name(name: &str) -> Option<Sensor> {
        Sensor::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The unit a stuck value is given in.
    pub fn unit(self) -> &'static str {
        match self {
            Sensor::Battery => "V",
            Sensor::Current | Sensor::Trip => "A",
            Sensor::Finger | Sensor::Thumb => "deg",
            Sensor::Temperature => "degC",
            Sensor::EmgClose | Sensor::EmgOpen => "counts",
        }
    }
}

/// How a sensor reading is wrong.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SensorFault {
    /// Reads this value (in the sensor's unit) whatever the truth.
    Stuck(f64),
    /// Reads the truth times (1 + this): -0.2 is 20 % low.
    Offset(f64),
    /// A broken wire: the input's pull-down reads 0 counts.
    Open,
}

impl SensorFault {
    fn apply(self, truth: f64) -> Option<f64> {
        match self {
            SensorFault::Stuck(v) => Some(v),
            SensorFault::Offset(f) => Some(truth * (1.0 + f)),
            SensorFault::Open => None,
        }
    }
}

const SAMPLES: usize = 1024;

/// One grip mode's stroke, sampled: aperture (mm), lossless grip force per N.m at the
/// fingers, and the transmission's stiffness at the grip (N/mm).
#[derive(Clone, Debug)]
struct Stroke {
    lo: f64,
    hi: f64,
    aperture_mm: Vec<f64>,
    force_per_nm: Vec<f64>,
    transmission_n_per_mm: Vec<f64>,
}

impl Stroke {
    fn sample<M: Mechanism>(m: &M, flexor: impl Fn(f64) -> Option<(f64, f64)>, p: &PlantParams) -> Stroke {
        let (lo, hi) = m.finger_range();
        let mut s = Stroke {
            lo,
            hi,
            aperture_mm: Vec::with_capacity(SAMPLES),
            force_per_nm: Vec::with_capacity(SAMPLES),
            transmission_n_per_mm: Vec::with_capacity(SAMPLES),
        };
        for i in 0..SAMPLES {
            let t = lo + (hi - lo) * i as f64 / (SAMPLES - 1) as f64;
            let st = m.state(t).ok();
            s.aperture_mm.push(st.map(|s| s.aperture_mm).unwrap_or(0.0));
            s.force_per_nm.push(st.map(|s| s.grip_force_n(1.0).min(1e4)).unwrap_or(10.0));
            s.transmission_n_per_mm.push(p.transmission_n_per_mm(flexor(t)));
        }
        s
    }

    fn at(&self, v: &[f64], t: f64) -> f64 {
        let u = ((t - self.lo) / (self.hi - self.lo)).clamp(0.0, 1.0) * (SAMPLES - 1) as f64;
        let i = (u as usize).min(SAMPLES - 2);
        let f = u - i as f64;
        v[i] + (v[i + 1] - v[i]) * f
    }
}

/// Integration steps per control tick: 100 us steps, a tenth of the motor's 1.3 ms mechanical
/// time constant, and of the period of the rotor's inertia on the stiffest contact (about
/// 45 ms).
pub const SUBSTEPS: u32 = 10;

/// The plant's state.
#[derive(Clone, Debug)]
pub struct Plant {
    pub p: PlantParams,
    opposed: Stroke,
    lateral: Stroke,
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
    /// The true contact force now (N).
    pub grip_force_n: f64,
    /// The highest true contact force since the last [`Plant::take_peak_force_n`], sampled
    /// every sub-step (100 us), and whether the thumb was lateral then.
    pub peak_force_n: f64,
    pub peak_in_lateral: bool,
    /// Force on the sensors' finger channel: a broken wire reads 0.
    pub finger_sensor_broken: bool,
    /// The two EMG electrodes (close, open), ADC counts, when no patient is simulated.
    pub emg: (u16, u16),
    /// The simulated patient whose muscles give the EMG, if any (then `emg` is unused).
    pub patient: Option<crate::patient::Patient>,
    faults: [Option<SensorFault>; 8],
    /// The over-current trip's threshold (A) for this tick, and whether it has fired (latched
    /// until the drive is off).
    pub trip_a: f64,
    pub tripped: bool,
    rng: u64,
}

const LATERAL: f64 = std::f64::consts::FRAC_PI_2;

impl Plant {
    /// The cable hand (mechanism 1) or the four-bar (0), fully open, thumb opposed.
    pub fn new(p: PlantParams, mechanism: u8, seed: u64) -> Plant {
        let (opposed, lateral) = if mechanism == 0 {
            let m = FourBar::paper();
            let s = Stroke::sample(&m, |_| None, &p);
            (s.clone(), s)
        } else {
            let stroke = |mode| {
                let h = CableHand::paper(mode);
                let thumb_mm = h.params.thumb_mm;
                Stroke::sample(&h, |t| h.thumb_pose_at(t).ok().map(|pose| (pose.lever_mm, thumb_mm)), &p)
            };
            (stroke(GripMode::Opposed), stroke(GripMode::Lateral))
        };
        let open = opposed.hi;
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
            peak_force_n: 0.0,
            peak_in_lateral: false,
            finger_sensor_broken: false,
            emg: (0, 0),
            patient: None,
            faults: [None; 8],
            trip_a: f64::INFINITY,
            tripped: false,
            rng: seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407),
        }
    }

    fn stroke(&self) -> &Stroke {
        if self.thumb_rad > LATERAL / 2.0 {
            &self.lateral
        } else {
            &self.opposed
        }
    }

    /// Is the thumb in the lateral position's half of its travel?
    pub fn lateral(&self) -> bool {
        self.thumb_rad > LATERAL / 2.0
    }

    /// The finger stroke of the present grip: (contact, open stop), rad.
    pub fn finger_range(&self) -> (f64, f64) {
        (self.stroke().lo, self.stroke().hi)
    }

    /// Aperture now (mm).
    pub fn aperture_mm(&self) -> f64 {
        let s = self.stroke();
        s.at(&s.aperture_mm, self.clamped_finger())
    }

    /// Stiffness of the transmission at the grip now (N/mm).
    pub fn transmission_n_per_mm(&self) -> f64 {
        let s = self.stroke();
        s.at(&s.transmission_n_per_mm, self.clamped_finger())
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

    /// Makes a sensor read wrong from now on (`None`: right again).
    pub fn set_sensor_fault(&mut self, sensor: Sensor, fault: Option<SensorFault>) {
        self.faults[sensor as usize] = fault;
    }

    pub fn sensor_fault(&self, sensor: Sensor) -> Option<SensorFault> {
        self.faults[sensor as usize]
    }

    /// The peak true force since the last call (N) and whether the thumb was lateral at it;
    /// a new peak window from now.
    pub fn take_peak_force_n(&mut self) -> (f64, bool) {
        let peak = (self.peak_force_n, self.peak_in_lateral);
        self.peak_force_n = 0.0;
        self.peak_in_lateral = self.lateral();
        peak
    }

    fn note_force(&mut self, force: f64) {
        self.grip_force_n = force;
        if force >= self.peak_force_n {
            self.peak_force_n = force;
            self.peak_in_lateral = self.lateral();
        }
    }

    fn noise(&mut self) -> f64 {
        self.rng = self.rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.rng >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
    }

    /// Contact force from the object at this aperture: the object, the glove's padding
    /// (unless the object is rigid) and the transmission in series, all springs.
    fn contact_force_n(&self, aperture_mm: f64, transmission_n_per_mm: f64) -> f64 {
        match self.object {
            Some(o) if aperture_mm < o.size_mm => {
                let mut compliance = 1.0 / transmission_n_per_mm;
                if !o.rigid {
                    compliance += 1.0 / o.stiffness_n_per_mm + 1.0 / self.p.padding_n_per_mm;
                }
                (o.size_mm - aperture_mm) / compliance
            }
            _ => 0.0,
        }
    }

    /// Advances `dt_s` with the H-bridge at `duty_permille` (brake when 0 and `brake`), in
    /// SUBSTEPS integration steps.
    pub fn step(&mut self, dt_s: f64, duty_permille: i16, brake: bool) {
        let h = dt_s / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            self.substep(h, duty_permille, brake);
        }
        self.end_step(dt_s);
    }

    /// The over-current trip for the next tick's drive: its threshold (A), re-armed when the
    /// drive is off or opening (TIM1's break is cleared then).
    pub fn set_trip(&mut self, duty_permille: i16, trip_a: f64) {
        self.trip_a = trip_a;
        if duty_permille <= 0 {
            self.tripped = false;
        }
    }

    /// One integration step of `h` s (a tenth of a control tick): the motor, gear, fingers,
    /// battery and heating. A tick's `step` is SUBSTEPS of them, then [`Plant::end_step`].
    pub fn substep(&mut self, h: f64, duty_permille: i16, brake: bool) {
        let p = self.p;
        // The trip's break holds the bridge braked.
        let (duty_permille, brake) = if self.tripped { (0, true) } else { (duty_permille, brake) };
        {
            let (lo, hi) = self.finger_range();
            let fin = self.clamped_finger();
            let s = self.stroke();
            let (fpn, aperture, k_trans) =
                (s.at(&s.force_per_nm, fin), s.at(&s.aperture_mm, fin), s.at(&s.transmission_n_per_mm, fin));
            let object_force = self.contact_force_n(aperture, k_trans);
            self.note_force(object_force);
            // Torque the fingers need against the object and the glove (N.m at the fingers).
            let finger_load = object_force / (p.transmission_efficiency * fpn) + p.glove_finger_nm_per_rad * (hi - fin);
            let v_batt = self.battery_v;
            let v = duty_permille as f64 / 1000.0 * v_batt;
            let open_circuit = duty_permille == 0 && !brake;
            self.current_a = if open_circuit { 0.0 } else { (v - p.kt_nm_per_a * self.motor_rad_s) / p.resistance_ohm };
            let drive = p.kt_nm_per_a * self.current_a;
            if duty_permille > 0 {
                let seen = match self.faults[Sensor::Trip as usize] {
                    None => Some(self.current_a),
                    Some(f) => f.apply(self.current_a),
                };
                self.tripped = seen.is_some_and(|i| i > self.trip_a);
            }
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
            // Battery and motor heating. A braked bridge (both low sides on, after a stop or a
            // trip) shorts the motor through itself: its current heats the winding but is
            // drawn from no battery.
            let i = self.current_a.abs();
            let i_pack = if duty_permille == 0 { 0.0 } else { i };
            self.charge_ah = (self.charge_ah - i_pack * h / 3600.0).max(0.0);
            let soc = self.charge_ah / p.battery_capacity_ah;
            let ocv = p.battery_empty_v + (p.battery_full_v - p.battery_empty_v) * soc;
            self.battery_v = ocv - p.battery_resistance_ohm * i_pack;
            let power = p.resistance_ohm * i * i;
            let (c_r, c_s) = (9.0 / 6.0, 750.0 / 7.0);
            let r_s = (self.rotor_c - self.stator_c) / 6.0;
            let s_a = (self.stator_c - p.ambient_c) / 7.0;
            self.rotor_c += (power - r_s) / c_r * h;
            self.stator_c += (r_s - s_a) / c_s * h;
        }
    }

    /// The end of a tick's step of `dt_s`: the contact force at its end, the thumb.
    pub fn end_step(&mut self, dt_s: f64) {
        if let Some(patient) = self.patient.as_mut() {
            patient.step(dt_s);
        }
        let p = self.p;
        let (fin, s) = (self.clamped_finger(), self.stroke());
        let force = self.contact_force_n(s.at(&s.aperture_mm, fin), s.at(&s.transmission_n_per_mm, fin));
        self.note_force(force);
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

    /// A reading through its fault, if any, as ADC counts of `gain` units per count.
    fn reading(&self, sensor: Sensor, truth: f64, counts_at: impl Fn(f64) -> f64) -> u16 {
        match self.faults[sensor as usize] {
            None => counts_at(truth),
            Some(f) => f.apply(truth).map_or(0.0, counts_at),
        }
        .round()
        .clamp(0.0, 1023.0) as u16
    }

    /// The sensor readings the firmware sees (default calibration of 0x2600).
    pub fn sensors(&mut self) -> Sensors {
        let noise = self.noise() * self.p.current_noise_counts;
        let current_counts = self.reading(Sensor::Current, self.current_a.abs(), |a| (a / 34.912e-3 + noise).floor());
        let battery_counts = self.reading(Sensor::Battery, self.battery_v, |v| (v / 9.775e-3).floor());
        let finger_counts = if self.finger_sensor_broken {
            0
        } else {
            self.reading(Sensor::Finger, self.finger_rad.to_degrees(), |d| (d - 40.0) / 0.1)
        };
        let thumb_counts = self.reading(Sensor::Thumb, self.thumb_rad.to_degrees(), |d| (d + 5.0) / 0.1);
        let temperature_counts = self.reading(Sensor::Temperature, self.p.ambient_c, |c| c / 0.488);
        let emg = self.patient.as_mut().map_or(self.emg, |p| p.envelopes());
        let emg_close = self.reading(Sensor::EmgClose, emg.0 as f64, |c| c);
        let emg_open = self.reading(Sensor::EmgOpen, emg.1 as f64, |c| c);
        Sensors {
            current_counts,
            battery_counts,
            finger_counts,
            thumb_counts,
            temperature_counts,
            emg_close,
            emg_open,
            tripped: self.tripped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transmission_is_stiffest_in_the_opposed_grip_and_dominated_by_the_cable() {
        let p = PlantParams::default();
        let mut plant = Plant::new(p, 1, 1);
        let opposed = plant.transmission_n_per_mm();
        // Lever 7.7-9.6 mm on a 52 mm thumb: 537 N/mm of cable give 11.6-17.9 N/mm at the grip
        // (the softest at the open stop).
        assert!((11.0..19.0).contains(&opposed), "{opposed}");
        plant.thumb_rad = LATERAL;
        let lateral = plant.transmission_n_per_mm();
        assert!(lateral < opposed, "lateral {lateral} N/mm");
        assert!(p.transmission_n_per_mm(None) > 1000.0, "the four-bar's rod is nearly rigid");
    }

    #[test]
    fn a_rigid_object_is_held_by_the_transmission_alone() {
        let mut plant = Plant::new(PlantParams::default(), 1, 1);
        let a = plant.aperture_mm();
        plant.set_object(Some(Object::rigid(a + 1.0)));
        plant.step(1e-3, 0, true);
        let k = plant.transmission_n_per_mm();
        assert!((plant.grip_force_n - k).abs() < 0.01, "1 mm of the transmission: {} N", plant.grip_force_n);
        plant.set_object(Some(Object::soft(a + 1.0, 1e9)));
        plant.step(1e-3, 0, true);
        let with_glove = 1.0 / (1.0 / k + 1.0 / 8.0);
        assert!((plant.grip_force_n - with_glove).abs() < 0.01, "{}", plant.grip_force_n);
    }

    #[test]
    fn sensor_faults_stick_scale_or_open_the_reading() {
        let mut plant = Plant::new(PlantParams::default(), 1, 1);
        let good = plant.sensors();
        plant.set_sensor_fault(Sensor::Battery, Some(SensorFault::Stuck(0.3)));
        assert_eq!(plant.sensors().battery_counts, (0.3f64 / 9.775e-3).floor() as u16);
        plant.set_sensor_fault(Sensor::Battery, Some(SensorFault::Offset(-0.2)));
        let low = plant.sensors().battery_counts as f64;
        assert!((low / good.battery_counts as f64 - 0.8).abs() < 0.01, "{low}");
        plant.set_sensor_fault(Sensor::Finger, Some(SensorFault::Open));
        assert_eq!(plant.sensors().finger_counts, 0);
        plant.set_sensor_fault(Sensor::Finger, None);
        assert_eq!(plant.sensors().finger_counts, good.finger_counts);
    }

    #[test]
    fn the_peak_force_is_sampled_within_the_control_step() {
        let mut plant = Plant::new(PlantParams::default(), 1, 1);
        let a = plant.aperture_mm();
        plant.set_object(Some(Object::rigid(a - 0.5)));
        for _ in 0..200 {
            plant.step(1e-3, 1000, false);
        }
        let (peak, lateral) = plant.take_peak_force_n();
        assert!(peak >= plant.grip_force_n && peak > 0.0 && !lateral, "{peak}");
    }

    #[test]
    fn the_trip_brakes_above_its_threshold_and_holds_until_the_drive_is_off() {
        let mut plant = Plant::new(PlantParams::default(), 1, 1);
        // From rest at 30 % the current starts at V / R (3.9 A): over a 1 A threshold.
        plant.set_trip(300, 1.0);
        plant.step(1e-3, 300, false);
        assert!(plant.tripped && plant.sensors().tripped);
        let w = plant.motor_rad_s;
        for _ in 0..5 {
            plant.set_trip(300, 1.0);
            plant.step(1e-3, 300, false);
        }
        assert!(plant.tripped && plant.motor_rad_s < w.max(0.1) && plant.current_a <= 0.0, "braked: {plant:?}");
        // The drive off re-arms it; under a threshold the motor runs.
        plant.set_trip(0, f64::INFINITY);
        assert!(!plant.tripped);
        plant.set_trip(300, 10.0);
        for _ in 0..50 {
            plant.step(1e-3, 300, false);
        }
        assert!(!plant.tripped && plant.motor_rad_s > 100.0, "{}", plant.motor_rad_s);
        // An open comparator never trips.
        plant.set_sensor_fault(Sensor::Trip, Some(SensorFault::Open));
        plant.set_trip(300, 0.0);
        plant.step(1e-3, 300, false);
        assert!(!plant.tripped);
    }
}
