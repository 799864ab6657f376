//! # myohand-kinematics
//!
//! The mechanism of the paper, as functions of the finger angle:
//! - [`fourbar`]: the tridigital reference (section 2, Table 1): a planar four-bar whose rod
//!   drives the thumb from the fingers.
//! - [`cable`]: the paper's hand (sections 3 and 4): the thumb on a passive retropulsion
//!   joint (opposed or lateral), driven by a flexor cable over an idler pulley, opened by an
//!   antagonist extensor cable.
//! - [`optimize`]: places the retropulsion axis against the section 3 criteria.
//!
//! Both mechanisms implement [`Mechanism`]: aperture (distance MT between the finger and
//! thumb contact points) and its derivative, and the static grip force by virtual work.
//! Lengths in mm, angles in radians unless a name says `_deg`, torques in N.m, forces in N.
//! `no_std`, no allocation; every out-of-range input is a typed [`KinError`], never a NaN.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

pub mod cable;
pub mod fourbar;
pub mod optimize;
mod solve;

pub use cable::{CableHand, CableParams, GripMode};
pub use fourbar::FourBar;

/// Why a pose cannot be computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KinError {
    /// The input is NaN or infinite.
    NotFinite,
    /// The finger angle is outside the mechanism's range (radians).
    OutOfRange { min: f64, max: f64 },
    /// The linkage cannot be assembled there (circles do not meet, cable slack).
    Unreachable,
}

impl core::fmt::Display for KinError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            KinError::NotFinite => write!(f, "input is not a finite number"),
            KinError::OutOfRange { min, max } => {
                write!(f, "finger angle outside {:.2}..{:.2} deg", min.to_degrees(), max.to_degrees())
            }
            KinError::Unreachable => write!(f, "the mechanism cannot reach this pose"),
        }
    }
}

/// What the firmware and the simulator need from a mechanism at one finger angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// Finger angle (rad).
    pub finger_rad: f64,
    /// Distance between the contact points M and T (mm).
    pub aperture_mm: f64,
    /// d(aperture)/d(finger angle) (mm/rad); positive when opening.
    pub aperture_rate_mm_per_rad: f64,
    /// Thumb flexion angle (rad).
    pub thumb_rad: f64,
    /// Thumb angular speed per finger angular speed.
    pub velocity_ratio: f64,
}

impl State {
    /// Static grip force for an input torque on the fingers (virtual work, lossless):
    /// F |d'| = tau, with d' in m/rad.
    pub fn grip_force_n(&self, torque_nm: f64) -> f64 {
        let rate = libm::fabs(self.aperture_rate_mm_per_rad);
        if rate < 1e-9 {
            return f64::INFINITY;
        }
        1000.0 * torque_nm / rate
    }
}

/// A one-degree-of-freedom hand mechanism driven by the finger angle.
pub trait Mechanism {
    /// Finger angle range: (closed contact, open end stop), radians.
    fn finger_range(&self) -> (f64, f64);
    /// The state at a finger angle inside the range.
    fn state(&self, finger_rad: f64) -> Result<State, KinError>;

    /// Checks an input angle against the range; a tolerance of 1e-9 rad absorbs rounding.
    fn check(&self, finger_rad: f64) -> Result<(), KinError> {
        if !finger_rad.is_finite() {
            return Err(KinError::NotFinite);
        }
        let (min, max) = self.finger_range();
        if finger_rad < min - 1e-9 || finger_rad > max + 1e-9 {
            return Err(KinError::OutOfRange { min, max });
        }
        Ok(())
    }

    /// Summary figures over the stroke (see [`Summary`]).
    fn summary(&self, finger_speed_deg_s: f64) -> Summary {
        Summary::of(self, finger_speed_deg_s)
    }
}

/// The figures the paper reports for a mechanism.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub stroke_deg: f64,
    /// Kinematic closing time at the given finger speed (no motor acceleration).
    pub closing_time_s: f64,
    pub opening_max_mm: f64,
    pub opening_min_mm: f64,
    /// Grip force per N.m of finger torque over the force range, lossless.
    pub force_per_nm_min_n: f64,
    pub force_per_nm_max_n: f64,
    /// (max - min) / min x 100.
    pub force_variation_pct: f64,
    /// Aperture at which the force is lowest (mm).
    pub force_min_at_mm: f64,
}

/// Apertures below this are "in contact": the paper's force curves stop where the fingers
/// start to touch (a grasped object is at least a few mm thick), and there the force of a
/// tangential approach (four-bar) grows without bound. Force ranges are taken above it.
pub const FORCE_RANGE_MIN_APERTURE_MM: f64 = 10.0;

impl Summary {
    fn of<M: Mechanism + ?Sized>(m: &M, finger_speed_deg_s: f64) -> Summary {
        let (lo, hi) = m.finger_range();
        let stroke_deg = (hi - lo).to_degrees();
        let n = 2000;
        let mut fmin = f64::INFINITY;
        let mut fmax = 0.0f64;
        let mut at = 0.0;
        let mut dmin = f64::INFINITY;
        let mut dmax = 0.0f64;
        for i in 0..=n {
            let t = lo + (hi - lo) * i as f64 / n as f64;
            let Ok(s) = m.state(t) else { continue };
            dmin = dmin.min(s.aperture_mm);
            dmax = dmax.max(s.aperture_mm);
            if s.aperture_mm >= FORCE_RANGE_MIN_APERTURE_MM {
                let f = s.grip_force_n(1.0);
                if f < fmin {
                    fmin = f;
                    at = s.aperture_mm;
                }
                fmax = fmax.max(f);
            }
        }
        Summary {
            stroke_deg,
            closing_time_s: stroke_deg / finger_speed_deg_s,
            opening_max_mm: dmax,
            opening_min_mm: dmin,
            force_per_nm_min_n: fmin,
            force_per_nm_max_n: fmax,
            force_variation_pct: (fmax - fmin) / fmin * 100.0,
            force_min_at_mm: at,
        }
    }
}

impl core::error::Error for KinError {}
