//! The paper's figures and the mechanisms' invariants.

use myohand_kinematics::optimize::{evaluate, optimize_axis};
use myohand_kinematics::{CableHand, CableParams, FourBar, GripMode, KinError, Mechanism};
use proptest::prelude::*;

fn opposed() -> CableHand {
    CableHand::paper(GripMode::Opposed)
}
fn lateral() -> CableHand {
    CableHand::paper(GripMode::Lateral)
}

#[test]
fn cable_hand_opens_100_mm_opposed_and_35_to_40_mm_lateral() {
    let o = opposed().summary(150.0);
    let l = lateral().summary(150.0);
    assert!((o.opening_max_mm - 100.0).abs() <= 2.0, "{o:?}");
    assert!((35.0..=40.0).contains(&l.opening_max_mm), "{l:?}");
}

#[test]
fn cable_hand_closes_to_contact_in_both_grips() {
    assert!(opposed().summary(150.0).opening_min_mm < 1.0);
    let l = lateral();
    assert!(l.has_contact());
    assert!(l.summary(150.0).opening_min_mm < 1.0);
    let along = l.contact_along_index_mm().unwrap();
    assert!((25.0..=80.0).contains(&along), "the thumb lands on the side of the index: {along}");
}

#[test]
fn cable_hand_closes_in_under_0_4_s_at_150_deg_s_in_both_grips() {
    assert!(opposed().summary(150.0).closing_time_s < 0.4);
    assert!(lateral().summary(150.0).closing_time_s < 0.4);
}

#[test]
fn cable_hand_force_varies_no_more_than_25_pct_in_both_grips() {
    assert!(opposed().summary(150.0).force_variation_pct <= 25.0);
    assert!(lateral().summary(150.0).force_variation_pct <= 25.0);
}

#[test]
fn cable_hand_grips_about_40_n_at_6_nm_like_the_prototype() {
    let h = opposed();
    let (lo, hi) = h.finger_range();
    let f = h.grip_force_n(0.5 * (lo + hi), 6.0).unwrap();
    assert!((36.0..=44.0).contains(&f), "{f}");
}

#[test]
fn the_closed_finger_position_differs_between_opposed_and_lateral() {
    // The paper's observation: the eyelet turns about the retropulsion axis without lying on it.
    let (co, _) = opposed().finger_range();
    let (cl, _) = lateral().finger_range();
    assert!((co - cl).abs().to_degrees() > 1.0);
}

#[test]
fn the_default_design_meets_every_criterion_with_its_margins() {
    let e = evaluate(&CableParams::paper());
    for c in e.criteria {
        assert!(c.margin >= 0.0, "{} = {} (margin {})", c.name, c.value, c.margin);
    }
}

#[test]
fn the_optimiser_finds_a_feasible_axis_from_a_naive_placement() {
    let mut naive = CableParams::paper();
    naive.axis_point = [44.0, 0.0];
    naive.axis_azimuth_rad = 0.0;
    naive.axis_elevation_rad = 0.0;
    assert!(!evaluate(&naive).feasible());
    let best = optimize_axis(&naive);
    assert!(best.evaluation.feasible(), "{:?}", best.evaluation);
}

#[test]
fn the_extensor_matches_the_flexor_within_a_cable_stretch_in_opposed() {
    let h = opposed();
    let (lo, hi) = h.finger_range();
    for i in 0..=40 {
        let t = lo + (hi - lo) * i as f64 / 40.0;
        assert!(h.extensor_mismatch_mm(t).unwrap().abs() < 0.5);
    }
}

#[test]
fn cable_errors_are_typed() {
    let h = opposed();
    assert_eq!(h.state(f64::NAN), Err(KinError::NotFinite));
    assert!(matches!(h.state(3.0), Err(KinError::OutOfRange { .. })));
    assert_eq!(h.thumb(0.8, f64::INFINITY), Err(KinError::NotFinite));
}

fn finite_difference<M: Mechanism>(m: &M, t: f64) -> (f64, f64) {
    let h = 1e-6;
    let s = m.state(t).unwrap();
    let a = m.state(t - h).unwrap().aperture_mm;
    let b = m.state(t + h).unwrap().aperture_mm;
    (s.aperture_rate_mm_per_rad, (b - a) / (2.0 * h))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn fourbar_loop_closes_within_1e_9_mm(u in 0.0f64..=1.0) {
        let fb = FourBar::paper();
        let (lo, hi) = fb.finger_range();
        let p = fb.pose(lo + (hi - lo) * u).unwrap();
        prop_assert!(fb.closure_residual(&p) < 1e-9);
    }

    #[test]
    fn fourbar_analytic_derivative_equals_finite_difference(u in 0.02f64..=0.98) {
        let fb = FourBar::paper();
        let (lo, hi) = fb.finger_range();
        let (a, n) = finite_difference(&fb, lo + (hi - lo) * u);
        prop_assert!((a - n).abs() < 1e-4 * (1.0 + a.abs()), "{a} vs {n}");
    }

    #[test]
    fn cable_analytic_derivative_equals_finite_difference(u in 0.02f64..=0.98, lat in any::<bool>()) {
        let h = if lat { lateral() } else { opposed() };
        let (lo, hi) = h.finger_range();
        let (a, n) = finite_difference(&h, lo + (hi - lo) * u);
        prop_assert!((a - n).abs() < 1e-4 * (1.0 + a.abs()), "{a} vs {n}");
    }

    #[test]
    fn virtual_work_force_times_approach_equals_torque_times_angle(u in 0.1f64..=0.95, tau in 0.1f64..6.0) {
        for m in [&FourBar::paper() as &dyn MechDyn, &opposed(), &lateral()] {
            let (lo, hi) = m.range();
            let t = lo + (hi - lo) * u;
            let dt = 1e-5;
            let f = m.force(t, tau);
            let approach_mm = (m.aperture(t + dt) - m.aperture(t - dt)).abs() / 2.0;
            // F [N] x approach [m] = tau [N.m] x dtheta [rad]
            let lhs = f * approach_mm / 1000.0;
            prop_assert!((lhs - tau * dt).abs() < 1e-4 * tau * dt);
        }
    }

    #[test]
    fn cable_thumb_is_continuous_over_stroke_and_retropulsion(u in 0.0f64..=1.0, phi in 0.0f64..=90.0) {
        // Over the finger range every retropulsion position reaches: the lateral one (the
        // lateral thumb meets the index before the fingers get to the opposed contact).
        let h = opposed();
        let (lo, hi) = lateral().finger_range();
        let t = lo + (hi - lo) * u;
        let a = h.thumb(t, phi.to_radians()).unwrap();
        let b = h.thumb(t + 1e-4, phi.to_radians()).unwrap();
        let c = h.thumb(t, (phi + 0.01).to_radians()).unwrap();
        prop_assert!((a.thumb_rad - b.thumb_rad).abs() < 1e-3);
        prop_assert!((a.thumb_rad - c.thumb_rad).abs() < 1e-3);
        prop_assert!((a.tip - b.tip).norm() < 0.05 && (a.tip - c.tip).norm() < 0.05);
    }

    #[test]
    fn out_of_range_angles_never_leak_nan(t in -10.0f64..10.0) {
        for m in [&FourBar::paper() as &dyn MechDyn, &opposed(), &lateral()] {
            if let Ok(s) = m.state_dyn(t) {
                prop_assert!(s.aperture_mm.is_finite() && s.aperture_rate_mm_per_rad.is_finite());
            }
        }
    }
}

/// Object-safe view of a mechanism for the table-driven properties.
trait MechDyn {
    fn range(&self) -> (f64, f64);
    fn aperture(&self, t: f64) -> f64;
    fn force(&self, t: f64, tau: f64) -> f64;
    fn state_dyn(&self, t: f64) -> Result<myohand_kinematics::State, KinError>;
}
impl<M: Mechanism> MechDyn for M {
    fn range(&self) -> (f64, f64) {
        self.finger_range()
    }
    fn aperture(&self, t: f64) -> f64 {
        self.state(t).unwrap().aperture_mm
    }
    fn force(&self, t: f64, tau: f64) -> f64 {
        self.state(t).unwrap().grip_force_n(tau)
    }
    fn state_dyn(&self, t: f64) -> Result<myohand_kinematics::State, KinError> {
        self.state(t)
    }
}
