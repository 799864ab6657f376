//! The tridigital reference: a planar four-bar (paper section 2, Table 1), read as
//! `../shared/reference/kinematics.md` specifies (crossed branch, alpha = +8 deg, beta = 180 deg).

use nalgebra::Vector2;

use crate::solve::{bisect, golden_min};
use crate::{KinError, Mechanism, State};

type V2 = Vector2<f64>;

fn e(t: f64) -> V2 {
    V2::new(libm::cos(t), libm::sin(t))
}
fn e_perp(t: f64) -> V2 {
    V2::new(-libm::sin(t), libm::cos(t))
}
fn angle(v: V2) -> f64 {
    libm::atan2(v.y, v.x)
}

/// Table 1 of the paper (mm, rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourBar {
    pub l_f: f64,
    pub l_th: f64,
    pub l_1: f64,
    pub l_2: f64,
    pub l_r: f64,
    pub ab: f64,
    pub alpha: f64,
    pub beta: f64,
    /// Aperture at the open end stop (mm).
    pub open_stop_mm: f64,
    open_rad: f64,
    closed_rad: f64,
}

/// The linkage's points at one finger angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub c: V2,
    pub d: V2,
    pub m: V2,
    pub t: V2,
    pub theta_1: f64,
    pub theta_2: f64,
    pub theta_3: f64,
    pub theta_t: f64,
    /// omega_t / omega_f.
    pub k: f64,
}

impl FourBar {
    /// The VariPlus Speed of the paper, open end stop at 110 mm.
    pub fn paper() -> FourBar {
        FourBar::new(75.0, 52.0, 14.0, 13.0, 40.0, 43.8, 8f64.to_radians(), 180f64.to_radians(), 110.0)
    }

    /// A four-bar with its stops solved: closed = the minimum aperture (contact), open = the
    /// angle where the aperture reaches `open_stop_mm`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        l_f: f64,
        l_th: f64,
        l_1: f64,
        l_2: f64,
        l_r: f64,
        ab: f64,
        alpha: f64,
        beta: f64,
        open_stop_mm: f64,
    ) -> Self {
        let mut fb =
            FourBar { l_f, l_th, l_1, l_2, l_r, ab, alpha, beta, open_stop_mm, open_rad: 0.0, closed_rad: 0.0 };
        let geometry = fb;
        let d = |t: f64| geometry.pose(t).map(|p| (p.t - p.m).norm()).unwrap_or(f64::INFINITY);
        fb.closed_rad = golden_min(10f64.to_radians(), 80f64.to_radians(), d, 1e-12);
        fb.open_rad =
            bisect(fb.closed_rad, 116f64.to_radians(), |t| Some(d(t) - open_stop_mm), 1e-13).unwrap_or(fb.closed_rad);
        fb
    }

    /// Pose by loop closure, any finger angle where the linkage assembles.
    pub fn pose(&self, theta_f: f64) -> Result<Pose, KinError> {
        if !theta_f.is_finite() {
            return Err(KinError::NotFinite);
        }
        let b = V2::new(self.ab, 0.0);
        let m = self.l_f * e(theta_f);
        let theta_1 = theta_f + self.alpha;
        let c = self.l_1 * e(theta_1);
        let r = b - c;
        let rho = r.norm();
        let x = (self.l_r * self.l_r - self.l_2 * self.l_2 + rho * rho) / (2.0 * rho);
        let h2 = self.l_r * self.l_r - x * x;
        if h2.is_nan() || h2 < 0.0 || rho < 1e-12 {
            return Err(KinError::Unreachable);
        }
        let h = libm::sqrt(h2);
        let r_hat = r / rho;
        let r_perp = V2::new(-r_hat.y, r_hat.x);
        let d = c + x * r_hat - h * r_perp; // sigma = -1: the crossed branch
        let theta_2 = angle(d - b);
        let theta_t = theta_2 - self.beta;
        let t = b + self.l_th * e(theta_t);
        let theta_3 = angle(d - c);
        let k = self.l_1 * libm::sin(theta_3 - theta_1) / (self.l_2 * libm::sin(theta_3 - theta_2));
        Ok(Pose { c, d, m, t, theta_1, theta_2, theta_3, theta_t, k })
    }

    /// Residual of the loop closure: | |CD| - l_r | + | |BD| - l_2 | (mm).
    pub fn closure_residual(&self, p: &Pose) -> f64 {
        let b = V2::new(self.ab, 0.0);
        libm::fabs((p.d - p.c).norm() - self.l_r) + libm::fabs((p.d - b).norm() - self.l_2)
    }

    /// Transmission angle between rod and thumb crank (rad, 0..pi/2).
    pub fn transmission_angle(&self, p: &Pose) -> f64 {
        let s = libm::fabs(libm::sin(p.theta_3 - p.theta_2));
        libm::asin(s.min(1.0))
    }
}

impl Mechanism for FourBar {
    fn finger_range(&self) -> (f64, f64) {
        (self.closed_rad, self.open_rad)
    }

    fn state(&self, theta_f: f64) -> Result<State, KinError> {
        self.check(theta_f)?;
        let p = self.pose(theta_f)?;
        let diff = p.t - p.m;
        let dist = diff.norm();
        let v_m = self.l_f * e_perp(theta_f);
        let v_t = p.k * self.l_th * e_perp(p.theta_t);
        let rate = if dist > 1e-12 { diff.dot(&(v_t - v_m)) / dist } else { 0.0 };
        Ok(State {
            finger_rad: theta_f,
            aperture_mm: dist,
            aperture_rate_mm_per_rad: rate,
            thumb_rad: p.theta_t,
            velocity_ratio: p.k,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: V2, x: f64, y: f64) {
        assert!((a.x - x).abs() < 0.01 && (a.y - y).abs() < 0.01, "{a:?} != ({x}, {y})");
    }

    #[test]
    fn open_pose_matches_the_reference_check_pose() {
        let fb = FourBar::paper();
        let (_, open) = fb.finger_range();
        assert!((open.to_degrees() - 94.47).abs() < 0.01, "{}", open.to_degrees());
        let p = fb.pose(open).unwrap();
        close(p.c, -3.02, 13.67);
        close(p.d, 32.05, -5.56);
        close(p.m, -5.85, 74.77);
        close(p.t, 90.80, 22.25);
    }

    #[test]
    fn closed_pose_matches_the_reference_check_pose_and_is_contact() {
        let fb = FourBar::paper();
        let (closed, _) = fb.finger_range();
        assert!((closed.to_degrees() - 43.04).abs() < 0.01, "{}", closed.to_degrees());
        let p = fb.pose(closed).unwrap();
        close(p.c, 8.80, 10.89);
        close(p.d, 41.10, -12.72);
        close(p.m, 54.81, 51.19);
        close(p.t, 54.62, 50.86);
        let s = fb.state(closed).unwrap();
        assert!(s.aperture_mm < 1.0 && (s.aperture_mm - 0.38).abs() < 0.01, "{}", s.aperture_mm);
    }

    #[test]
    fn summary_reproduces_the_paper() {
        let s = FourBar::paper().summary(150.0);
        assert!((s.stroke_deg - 51.4).abs() < 0.3, "stroke {}", s.stroke_deg);
        assert!((s.closing_time_s - 0.343).abs() < 0.343 * 0.02, "time {}", s.closing_time_s);
        assert!((s.opening_max_mm - 110.0).abs() < 1e-6);
        assert!(s.opening_min_mm < 1.0);
        assert!((s.force_per_nm_min_n - 7.62).abs() < 0.02, "fmin {}", s.force_per_nm_min_n);
        assert!((s.force_per_nm_max_n - 9.53).abs() < 0.02, "fmax {}", s.force_per_nm_max_n);
        assert!((s.force_variation_pct - 25.2).abs() < 1.0, "var {}", s.force_variation_pct);
        assert!((s.force_min_at_mm - 17.0).abs() < 2.0, "at {}", s.force_min_at_mm);
    }

    #[test]
    fn transmission_angle_stays_above_54_deg_and_toggle_is_beyond_the_stop() {
        let fb = FourBar::paper();
        let (lo, hi) = fb.finger_range();
        for i in 0..=100 {
            let t = lo + (hi - lo) * i as f64 / 100.0;
            let p = fb.pose(t).unwrap();
            assert!(fb.transmission_angle(&p).to_degrees() >= 54.0 - 0.5);
        }
        // The toggle (assembly limit) is near 116.5 deg: the 110 mm stop is a real stop.
        assert!(fb.pose(116.3f64.to_radians()).is_ok());
        assert_eq!(fb.pose(117.0f64.to_radians()), Err(KinError::Unreachable));
    }

    #[test]
    fn out_of_range_and_nan_are_typed_errors() {
        let fb = FourBar::paper();
        assert!(matches!(fb.state(120f64.to_radians()), Err(KinError::OutOfRange { .. })));
        assert!(matches!(fb.state(0.1), Err(KinError::OutOfRange { .. })));
        assert_eq!(fb.state(f64::NAN), Err(KinError::NotFinite));
        assert_eq!(fb.pose(f64::INFINITY), Err(KinError::NotFinite));
    }
}
