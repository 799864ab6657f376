//! The paper's hand (sections 3 and 4): fingers about axis A (z), the thumb's flexion joint
//! carried by a passive retropulsion joint, a flexor cable from the finger winder over an
//! idler pulley to an eyelet on the thumb, and an antagonist extensor cable.
//!
//! Frame: A = origin, fingers turn about +z in the plane z = 0 (the tridigital plane), the
//! thumb pivot B is on +x. x runs from the back of the hand to the palm (A dorsal, B
//! palmar), y from the wrist to the finger tips (the grasp region is y > 0), z across the
//! hand towards the thumb's side of the index. The palm plane is x = |AB|.
//!
//! The flexor is inextensible: the finger winder (radius `finger_winder_mm`, a wrapping
//! surface, so its lever arm is constant) takes in `r dtheta_f` of cable as the fingers close,
//! and the free length from the pulley P to the thumb eyelet E shrinks by as much:
//! `|P - E(theta_t, phi)| = L0 + r (theta_f - theta_f,contact)`. That fixes the thumb angle for
//! every finger angle and retropulsion angle phi; `L0` is set at assembly so that, in the
//! opposed grip, thumb and fingers meet exactly at the contact point.
//!
//! Grip force by virtual work, as for the four-bar: `F = eta 1000 tau / |d'|`, `eta` the
//! transmission efficiency of the cable path.

use nalgebra::{Matrix3, Vector3};

use crate::solve::bisect;
use crate::{KinError, Mechanism, State};

type V3 = Vector3<f64>;

/// The thumb's two indexed positions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GripMode {
    /// Retropulsion 0 deg: the thumb in the fingers' plane, tripod grip.
    Opposed,
    /// Retropulsion 90 deg: the thumb presses on the side of the index, key grip.
    Lateral,
}

/// Design parameters of the cable hand; [`CableParams::paper`] documents each choice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CableParams {
    /// Finger axis to thumb flexion axis (CAD: 44.0 mm).
    pub ab_mm: f64,
    /// Finger contact point M from A (the four-bar's l_f).
    pub finger_mm: f64,
    /// Thumb contact point T from the flexion axis (the four-bar's l_th).
    pub thumb_mm: f64,
    /// Finger cable winder groove radius (CAD: 10.0 mm).
    pub finger_winder_mm: f64,
    /// Idler pulley position (a point: its radius only adds a constant wrap).
    pub pulley: [f64; 3],
    /// Eyelet on the thumb: distance from the flexion axis.
    pub eyelet_radius_mm: f64,
    /// Eyelet angle from the thumb line, about the flexion axis (rad).
    pub eyelet_angle_rad: f64,
    /// Retropulsion axis: the point where it crosses the plane z = 0 (x, y, mm).
    pub axis_point: [f64; 2],
    /// Retropulsion axis direction: azimuth in the plane (rad) and elevation out of it (rad).
    pub axis_azimuth_rad: f64,
    pub axis_elevation_rad: f64,
    /// Retropulsion angle of the lateral position (rad).
    pub lateral_rad: f64,
    /// Half thickness of the index finger: its side face is at z = this.
    pub index_half_thickness_mm: f64,
    /// Half of the fingers' palmar-dorsal thickness (in the finger plane).
    pub index_half_width_mm: f64,
    /// The part of the index's side the thumb can press on, as distances from A.
    pub index_side_mm: [f64; 2],
    /// Opening at the open end stop in the opposed grip (sets the stop).
    pub opening_opposed_mm: f64,
    /// Efficiency of the cable transmission (pulley, eyelets, wrapping) from finger torque to
    /// grip force.
    pub efficiency: f64,
    /// Extensor winder radius on the fingers.
    pub extensor_finger_mm: f64,
}

impl CableParams {
    /// The defaults, chosen against the paper's criteria:
    /// - `ab_mm`, `finger_winder_mm`: the ORTHOPUS CAD (44.0 mm, 10.0 mm groove).
    /// - `finger_mm`, `thumb_mm`: the four-bar's contact points (75, 52 mm), so both hands
    ///   grasp at the same places and the two are compared like for like.
    /// - eyelet 10 mm from the flexion axis, 83 deg ahead of the thumb line: the cable leaves
    ///   it nearly perpendicular to its radius all along the stroke (lever arm 8.9-9.8 mm),
    ///   so the thumb turns about as fast as the fingers (velocity ratio near -1, like the
    ///   four-bar) and the opening force stays flat.
    /// - idler pulley at (16.3, -30.2, 12.4) mm: in the palm, 30 mm towards the wrist, so the
    ///   cable crosses and works in tension on closing (section 4, iteration 1), and 12 mm
    ///   off the finger plane so that the cable force has a component along the
    ///   retropulsion axis and still drives the thumb in the lateral grip (iteration 2: the
    ///   lever arm stays above 6 mm there). Found with the axis by
    ///   [`crate::optimize::optimize_axis`], rounded to 0.1 mm.
    /// - retropulsion axis through (40.7, 8.9, 0) mm, azimuth 85.1 deg, elevation 26.2 deg:
    ///   nearly along the hand's length, tilted towards the palm; found by the optimiser
    ///   against the section 3 criteria (lateral opening 37.5 mm in 35-40, the thumb landing
    ///   on the side of the index 59 mm from A, the lateral thumb base 0.04 mm from the palm
    ///   plane, axis 8 mm inside the tridigital envelope), rounded to 0.1 mm and 0.1 deg.
    /// - the index as a box 25-80 mm from A, 16 mm thick in the finger plane and 18 mm
    ///   across it (side face at z = 9 mm): a size 7 3/4 hand.
    /// - `efficiency` 0.87: this model gives 46 N at 6 N.m mid-stroke (opposed) without
    ///   losses; the prototype measured about 40 N. The 13 % lost in the cable path (steel
    ///   cable over an idler pulley and two eyelets) and the spur stages is close to the
    ///   ~12 % the reference attributes to the rigid four-bar, as expected of a
    ///   well-tensioned 1 mm steel cable; the paper lists measuring it as future work.
    /// - `opening_opposed_mm` 100: the paper's specification.
    pub fn paper() -> CableParams {
        CableParams {
            ab_mm: 44.0,
            finger_mm: 75.0,
            thumb_mm: 52.0,
            finger_winder_mm: 10.0,
            pulley: [16.3, -30.2, 12.4],
            eyelet_radius_mm: 10.0,
            eyelet_angle_rad: 83f64.to_radians(),
            axis_point: [40.7, 8.9],
            axis_azimuth_rad: 85.1f64.to_radians(),
            axis_elevation_rad: 26.2f64.to_radians(),
            lateral_rad: 90f64.to_radians(),
            index_half_thickness_mm: 9.0,
            index_half_width_mm: 8.0,
            index_side_mm: [25.0, 80.0],
            opening_opposed_mm: 100.0,
            efficiency: 0.87,
            extensor_finger_mm: 10.0,
        }
    }

    fn axis_dir(&self) -> V3 {
        let (ce, se) = (libm::cos(self.axis_elevation_rad), libm::sin(self.axis_elevation_rad));
        V3::new(ce * libm::cos(self.axis_azimuth_rad), ce * libm::sin(self.axis_azimuth_rad), se)
    }
}

/// Why a set of parameters does not make a working hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DesignError {
    /// The thumb cannot reach the fingers' contact point (circles do not meet).
    NoContact,
    /// The flexor loses its lever arm, or the cable constraint has no solution, on the stroke.
    CableSingular,
    /// The opposed opening is never reached before the fingers turn 90 deg.
    NoOpenStop,
}

/// Rotation by `phi` about the unit vector `u` (Rodrigues).
fn rotation(u: V3, phi: f64) -> Matrix3<f64> {
    let (s, c) = (libm::sin(phi), libm::cos(phi));
    let k = Matrix3::new(0.0, -u.z, u.y, u.z, 0.0, -u.x, -u.y, u.x, 0.0);
    Matrix3::identity() + k * s + k * k * (1.0 - c)
}

/// The retropulsion placement at one angle: rotation and translation of the thumb carrier.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Carrier {
    rot: Matrix3<f64>,
    /// Q - R Q: world = rot * local + shift.
    shift: V3,
}

impl Carrier {
    fn new(p: &CableParams, phi: f64) -> Carrier {
        let q = V3::new(p.axis_point[0], p.axis_point[1], 0.0);
        let rot = rotation(p.axis_dir(), phi);
        Carrier { rot, shift: q - rot * q }
    }
    fn point(&self, local: V3) -> V3 {
        self.rot * local + self.shift
    }
}

/// Where the thumb's parts are at one pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThumbPose {
    pub thumb_rad: f64,
    /// Flexion pivot, contact point, eyelet (world, mm).
    pub pivot: V3,
    pub tip: V3,
    pub eyelet: V3,
    /// Flexion axis (world, unit).
    pub axis: V3,
    /// Lever arm of the flexor about the flexion axis (mm, > 0 when it closes the thumb).
    pub lever_mm: f64,
}

/// The cable hand in one grip mode (or any retropulsion angle for [`CableHand::thumb`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CableHand {
    pub params: CableParams,
    pub mode: GripMode,
    carrier: Carrier,
    /// theta_f and theta_t where fingers and thumb meet in the opposed grip.
    contact_finger_rad: f64,
    contact_thumb_rad: f64,
    /// Free flexor length from pulley to eyelet at the opposed contact.
    l0_mm: f64,
    open_rad: f64,
    closed_rad: f64,
}

fn e3(t: f64) -> V3 {
    V3::new(libm::cos(t), libm::sin(t), 0.0)
}

impl CableHand {
    /// The paper's hand with the documented defaults, in `mode`.
    pub fn paper(mode: GripMode) -> CableHand {
        CableHand::new(CableParams::paper(), mode).expect("the default design is valid (tested)")
    }

    /// Builds the hand: contact calibration (L0), open stop, closed position of the mode.
    pub fn new(params: CableParams, mode: GripMode) -> Result<CableHand, DesignError> {
        // Opposed contact: where the finger circle (A, l_f) meets the thumb circle (B, l_th).
        let (r1, r2, ab) = (params.finger_mm, params.thumb_mm, params.ab_mm);
        let x = (r1 * r1 - r2 * r2 + ab * ab) / (2.0 * ab);
        let y2 = r1 * r1 - x * x;
        if y2.is_nan() || y2 <= 0.0 {
            return Err(DesignError::NoContact);
        }
        let contact = V3::new(x, libm::sqrt(y2), 0.0);
        let contact_finger_rad = libm::atan2(contact.y, contact.x);
        let contact_thumb_rad = libm::atan2(contact.y, contact.x - ab);
        let opposed = Carrier::new(&params, 0.0);
        let mut hand = CableHand {
            params,
            mode: GripMode::Opposed,
            carrier: opposed,
            contact_finger_rad,
            contact_thumb_rad,
            l0_mm: 0.0,
            open_rad: 0.0,
            closed_rad: contact_finger_rad,
        };
        let e = hand.eyelet_local(contact_thumb_rad);
        hand.l0_mm = (V3::from(params.pulley) - e).norm();
        // Open stop: the opposed opening reaches its specification.
        let over = |t: f64| hand.aperture_at(t).ok().map(|d| d - params.opening_opposed_mm);
        let step = 1f64.to_radians();
        let mut lo = contact_finger_rad + 1e-6;
        let mut found = None;
        for _ in 0..90 {
            let hi = lo + step;
            match over(hi) {
                Some(v) if v >= 0.0 => {
                    found = bisect(lo, hi, over, 1e-12);
                    break;
                }
                Some(_) => lo = hi,
                None => break,
            }
        }
        let open = found.ok_or(DesignError::NoOpenStop)?;
        hand.open_rad = open;
        // Every pose of the opposed stroke must be solvable with the cable pulling. (The
        // lateral grip is judged by the design criteria: see `optimize`.)
        for i in 0..=64 {
            let t = contact_finger_rad + (open - contact_finger_rad) * i as f64 / 64.0;
            let p = hand.thumb_at(t).map_err(|_| DesignError::CableSingular)?;
            if p.lever_mm < 1.0 {
                return Err(DesignError::CableSingular);
            }
        }
        Ok(hand.with_mode(mode))
    }

    /// The same hand with the thumb indexed in another position.
    pub fn with_mode(self, mode: GripMode) -> CableHand {
        let mut h = CableHand { mode, carrier: Carrier::new(&self.params, self.phi(mode)), ..self };
        h.closed_rad = match mode {
            GripMode::Opposed => self.contact_finger_rad,
            GripMode::Lateral => h.lateral_contact().unwrap_or(self.contact_finger_rad),
        };
        h
    }

    fn phi(&self, mode: GripMode) -> f64 {
        match mode {
            GripMode::Opposed => 0.0,
            GripMode::Lateral => self.params.lateral_rad,
        }
    }

    /// Eyelet in the carrier frame (= world frame in the opposed position).
    fn eyelet_local(&self, theta_t: f64) -> V3 {
        let p = &self.params;
        V3::new(p.ab_mm, 0.0, 0.0) + p.eyelet_radius_mm * e3(theta_t + p.eyelet_angle_rad)
    }

    /// Free flexor length needed at a finger angle.
    fn flexor_length(&self, theta_f: f64) -> f64 {
        self.l0_mm + self.params.finger_winder_mm * (theta_f - self.contact_finger_rad)
    }

    fn thumb_pose(&self, carrier: &Carrier, theta_t: f64) -> ThumbPose {
        let p = &self.params;
        let b = V3::new(p.ab_mm, 0.0, 0.0);
        let pivot = carrier.point(b);
        let tip = carrier.point(b + p.thumb_mm * e3(theta_t));
        let eyelet = carrier.point(self.eyelet_local(theta_t));
        let axis = carrier.rot * V3::z();
        let c = (V3::from(p.pulley) - eyelet).normalize();
        let lever_mm = (eyelet - pivot).cross(&c).dot(&axis);
        ThumbPose { thumb_rad: theta_t, pivot, tip, eyelet, axis, lever_mm }
    }

    /// The thumb's pose at a finger angle, for this hand's carrier placement.
    fn thumb_at(&self, theta_f: f64) -> Result<ThumbPose, KinError> {
        self.thumb_with(&self.carrier, theta_f)
    }

    fn thumb_with(&self, carrier: &Carrier, theta_f: f64) -> Result<ThumbPose, KinError> {
        let target = self.flexor_length(theta_f);
        let pulley = V3::from(self.params.pulley);
        let g = |t: f64| (pulley - carrier.point(self.eyelet_local(t))).norm() - target;
        // Newton from the linearised guess (lever ~ r: k ~ -1), safeguarded by bisection.
        let mut t = self.contact_thumb_rad - (theta_f - self.contact_finger_rad);
        for _ in 0..8 {
            let pose = self.thumb_pose(carrier, t);
            if pose.lever_mm.abs() < 1e-6 {
                break;
            }
            let step = g(t) / (-pose.lever_mm);
            t -= step;
            if step.abs() < 1e-12 {
                return Ok(self.thumb_pose(carrier, t));
            }
        }
        let guess = self.contact_thumb_rad - (theta_f - self.contact_finger_rad);
        let t = bisect(guess - 1.5, guess + 1.5, |t| Some(g(t)), 1e-13).ok_or(KinError::Unreachable)?;
        Ok(self.thumb_pose(carrier, t))
    }

    /// The thumb at any finger angle and retropulsion angle (for continuity and figure 4).
    pub fn thumb(&self, theta_f: f64, phi: f64) -> Result<ThumbPose, KinError> {
        if !theta_f.is_finite() || !phi.is_finite() {
            return Err(KinError::NotFinite);
        }
        self.thumb_with(&Carrier::new(&self.params, phi), theta_f)
    }

    /// Finger contact point (opposed): M.
    pub fn finger_point(&self, theta_f: f64) -> V3 {
        self.params.finger_mm * e3(theta_f)
    }

    /// Signed gap and contact data between the thumb tip and the fingers in this mode:
    /// (gap mm, unit normal from finger to thumb, finger material point).
    fn gap(&self, theta_f: f64, tip: V3) -> (f64, V3, V3) {
        match self.mode {
            GripMode::Opposed => {
                let m = self.finger_point(theta_f);
                let d = tip - m;
                let n = d.norm();
                (n, if n > 1e-12 { d / n } else { V3::zeros() }, m)
            }
            GripMode::Lateral => {
                // The index as a box in the finger frame: along the finger (a), across it in
                // the plane (w), out of the plane (z); signed distance, < 0 inside.
                let p = &self.params;
                let (dir, across) = (e3(theta_f), V3::z().cross(&e3(theta_f)));
                let local = [tip.dot(&dir), tip.dot(&across), tip.z];
                let lo = [p.index_side_mm[0], -p.index_half_width_mm, -p.index_half_thickness_mm];
                let hi = [p.index_side_mm[1], p.index_half_width_mm, p.index_half_thickness_mm];
                let mut near = [0.0; 3];
                let mut outside = false;
                for i in 0..3 {
                    near[i] = local[i].clamp(lo[i], hi[i]);
                    outside |= near[i] != local[i];
                }
                let m = near[0] * dir + near[1] * across + V3::new(0.0, 0.0, near[2]);
                let d = tip - m;
                if outside {
                    let n = d.norm();
                    (n, d / n, m)
                } else {
                    // Inside: depth to the nearest face, normal out of that face.
                    let mut best = (f64::INFINITY, V3::zeros());
                    let axes = [dir, across, V3::z()];
                    for i in 0..3 {
                        for (bound, sign) in [(lo[i], -1.0), (hi[i], 1.0)] {
                            let depth = libm::fabs(local[i] - bound);
                            if depth < best.0 {
                                best = (depth, axes[i] * sign);
                            }
                        }
                    }
                    (-best.0, best.1, tip)
                }
            }
        }
    }

    fn aperture_at(&self, theta_f: f64) -> Result<f64, KinError> {
        let p = self.thumb_at(theta_f)?;
        Ok(self.gap(theta_f, p.tip).0)
    }

    /// Lateral contact: the first finger angle, closing from the open stop, where the thumb
    /// touches the side of the index.
    fn lateral_contact(&self) -> Option<f64> {
        let n = 200;
        let span = self.open_rad - (self.contact_finger_rad - 20f64.to_radians());
        let mut prev = self.open_rad;
        for i in 1..=n {
            let t = self.open_rad - span * i as f64 / n as f64;
            let g = self.aperture_at(t).ok()?;
            if g <= 0.0 {
                return bisect(t, prev, |x| self.aperture_at(x).ok(), 1e-12);
            }
            prev = t;
        }
        None
    }

    /// Where the lateral thumb lands on the index side (distance from A along the finger).
    pub fn contact_along_index_mm(&self) -> Option<f64> {
        if self.mode != GripMode::Lateral {
            return None;
        }
        let t = self.lateral_contact()?;
        let tip = self.thumb_at(t).ok()?.tip;
        Some(tip.dot(&e3(t)))
    }

    /// Does the thumb meet the fingers in this mode (contact at the closed end)?
    pub fn has_contact(&self) -> bool {
        match self.mode {
            GripMode::Opposed => true,
            GripMode::Lateral => self.lateral_contact().is_some(),
        }
    }

    /// Thumb flexion pivot in the current mode (for the "near the palm plane" criterion).
    pub fn thumb_base(&self) -> V3 {
        self.carrier.point(V3::new(self.params.ab_mm, 0.0, 0.0))
    }

    /// The retropulsion axis: a point on it and its direction.
    pub fn retropulsion_axis(&self) -> (V3, V3) {
        let p = &self.params;
        (V3::new(p.axis_point[0], p.axis_point[1], 0.0), p.axis_dir())
    }

    /// Thumb pose at a finger angle in this mode.
    pub fn thumb_pose_at(&self, theta_f: f64) -> Result<ThumbPose, KinError> {
        self.check(theta_f)?;
        self.thumb_at(theta_f)
    }

    /// Extensor radius on the thumb's wrapping surface that matches the flexor end to end in
    /// the opposed grip (the hyperstatic pair is exact at both stops).
    pub fn extensor_thumb_mm(&self) -> f64 {
        let o = self.with_mode(GripMode::Opposed);
        let t_open = o.thumb_at(o.open_rad).map(|p| p.thumb_rad).unwrap_or(0.0);
        let t_closed = o.contact_thumb_rad;
        self.params.extensor_finger_mm * (o.open_rad - o.closed_rad) / libm::fabs(t_closed - t_open)
    }

    /// Extensor/flexor length mismatch at a finger angle (mm): the length the extensor would
    /// have to stretch (> 0) or go slack (< 0) for the thumb the flexor places.
    pub fn extensor_mismatch_mm(&self, theta_f: f64) -> Result<f64, KinError> {
        let p = self.thumb_at(theta_f)?;
        let open = self.thumb_at(self.open_rad)?;
        let r_t = self.extensor_thumb_mm();
        Ok(r_t * libm::fabs(p.thumb_rad - open.thumb_rad)
            - self.params.extensor_finger_mm * libm::fabs(self.open_rad - theta_f))
    }

    /// Grip force at a finger angle for a finger torque, with the transmission efficiency.
    pub fn grip_force_n(&self, theta_f: f64, torque_nm: f64) -> Result<f64, KinError> {
        Ok(self.state(theta_f)?.grip_force_n(torque_nm * self.params.efficiency))
    }
}

impl Mechanism for CableHand {
    fn finger_range(&self) -> (f64, f64) {
        (self.closed_rad, self.open_rad)
    }

    fn state(&self, theta_f: f64) -> Result<State, KinError> {
        self.check(theta_f)?;
        let p = self.thumb_at(theta_f)?;
        let (gap, normal, m) = self.gap(theta_f, p.tip);
        let k = -self.params.finger_winder_mm / p.lever_mm;
        let v_t = k * p.axis.cross(&(p.tip - p.pivot));
        let v_m = V3::z().cross(&m);
        let rate = normal.dot(&(v_t - v_m));
        Ok(State {
            finger_rad: theta_f,
            aperture_mm: gap.max(0.0),
            aperture_rate_mm_per_rad: rate,
            thumb_rad: p.thumb_rad,
            velocity_ratio: k,
        })
    }
}
