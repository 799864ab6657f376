//! Placement of the retropulsion axis against the paper's section 3 criteria, which the
//! paper met by trial and error in CAD.
//!
//! [`evaluate`] scores a design on each criterion with a margin (>= 0: met, in the
//! criterion's unit); [`optimize_axis`] searches the four axis parameters (point in the
//! finger plane, azimuth, elevation) with Nelder-Mead from several starts. A hand-written
//! simplex keeps the crate `no_std` and allocation-free (four variables; argmin would bring
//! std and heap to the firmware's crate for no gain).

use crate::cable::{CableHand, CableParams, GripMode};
use crate::Mechanism;

/// Criteria, in the order of [`Evaluation::criteria`].
pub const CRITERIA: [&str; 10] = [
    "opening_opposed_mm",
    "opening_lateral_mm",
    "contact_opposed_mm",
    "contact_lateral_on_index_side_mm",
    "thumb_base_to_palm_plane_mm",
    "axis_inside_envelope_mm",
    "force_variation_opposed_pct",
    "force_variation_lateral_pct",
    "closing_time_max_s",
    "lateral_lever_arm_min_mm",
];

/// The tridigital hand's envelope (x dorsal to palmar, y proximal to distal, z across the
/// hand; mm) of a size 7 3/4 hand: the retropulsion axis (its point nearest the thumb pivot)
/// and the idler pulley must lie inside so the standard silicone glove still fits.
pub const ENVELOPE: [[f64; 2]; 3] = [[-5.0, 55.0], [-60.0, 10.0], [-40.0, 40.0]];
/// "Near the palm plane": the lateral thumb base within this of the palm plane, the plane
/// through the thumb pivot B perpendicular to AB (x = |AB|).
pub const PALM_PLANE_TOLERANCE_MM: f64 = 10.0;
/// The flexor must keep at least this lever arm on the thumb in the lateral grip.
pub const LATERAL_LEVER_MIN_MM: f64 = 3.0;

/// One criterion's value and margin (>= 0 when met).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Criterion {
    pub name: &'static str,
    pub value: f64,
    pub margin: f64,
}

/// A design's score on every criterion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    pub criteria: [Criterion; 10],
}

impl Evaluation {
    /// Every criterion met.
    pub fn feasible(&self) -> bool {
        self.criteria.iter().all(|c| c.margin >= 0.0)
    }
    /// The smallest margin relative to its scale (the design's weakest point).
    pub fn worst_margin(&self) -> f64 {
        self.criteria.iter().zip(SCALES).map(|(c, s)| c.margin / s).fold(f64::INFINITY, f64::min)
    }
    fn cost(&self) -> f64 {
        let mut violation = 0.0;
        for (c, s) in self.criteria.iter().zip(SCALES) {
            let m = if c.margin.is_finite() { c.margin } else { -100.0 };
            if m < 0.0 {
                violation += (m / s) * (m / s);
            }
        }
        // Feasible designs: prefer the largest weakest margin (capped: beyond it, nothing gained).
        violation * 100.0 - self.worst_margin().clamp(-10.0, 1.0)
    }
}

/// Typical size of each criterion's margin, to weigh them.
const SCALES: [f64; 10] = [2.0, 2.5, 1.0, 10.0, PALM_PLANE_TOLERANCE_MM, 5.0, 5.0, 5.0, 0.05, 2.0];

fn stroke_lever_min(h: &CableHand) -> f64 {
    let (lo, hi) = h.finger_range();
    (0..=32)
        .map(|i| lo + (hi - lo) * i as f64 / 32.0)
        .filter_map(|t| h.thumb_pose_at(t).ok().map(|p| p.lever_mm))
        .fold(f64::INFINITY, f64::min)
}

fn envelope_margin(point: nalgebra::Vector3<f64>) -> f64 {
    let c = [point.x, point.y, point.z];
    (0..3).map(|i| (c[i] - ENVELOPE[i][0]).min(ENVELOPE[i][1] - c[i])).fold(f64::INFINITY, f64::min)
}

/// Scores a design on the section 3 and 4 criteria.
pub fn evaluate(params: &CableParams) -> Evaluation {
    let bad = |name| Criterion { name, value: f64::NAN, margin: -100.0 };
    let mut criteria = CRITERIA.map(bad);
    let Ok(opp) = CableHand::new(*params, GripMode::Opposed) else { return Evaluation { criteria } };
    let lat = opp.with_mode(GripMode::Lateral);
    let so = opp.summary(150.0);
    let set = |c: &mut [Criterion; 10], i: usize, value: f64, margin: f64| {
        c[i] = Criterion { name: CRITERIA[i], value, margin: if margin.is_nan() { -100.0 } else { margin } };
    };
    set(&mut criteria, 0, so.opening_max_mm, 2.0 - libm::fabs(so.opening_max_mm - 100.0));
    set(&mut criteria, 2, so.opening_min_mm, 1.0 - so.opening_min_mm);
    set(&mut criteria, 6, so.force_variation_pct, 25.0 - so.force_variation_pct);
    // The axis point nearest the thumb pivot.
    let (q, u) = opp.retropulsion_axis();
    let b = nalgebra::Vector3::new(params.ab_mm, 0.0, 0.0);
    let nearest = q + u * (b - q).dot(&u);
    let env = envelope_margin(nearest).min(envelope_margin(params.pulley.into()));
    set(&mut criteria, 5, env, env);
    let base = lat.thumb_base();
    let off_palm = base.x - params.ab_mm;
    set(&mut criteria, 4, off_palm, PALM_PLANE_TOLERANCE_MM - libm::fabs(off_palm));
    let (_, open) = opp.finger_range();
    let lat_open = lat.state(open).map(|s| s.aperture_mm).unwrap_or(f64::NAN);
    set(&mut criteria, 1, lat_open, (lat_open - 35.0).min(40.0 - lat_open));
    if let Some(side) = lat.contact_along_index_mm() {
        let [a, z] = params.index_side_mm;
        set(&mut criteria, 3, side, (side - a).min(z - side));
        let sl = lat.summary(150.0);
        set(&mut criteria, 7, sl.force_variation_pct, 25.0 - sl.force_variation_pct);
        let t = so.closing_time_s.max(sl.closing_time_s);
        set(&mut criteria, 8, t, 0.4 - t);
        let lever = stroke_lever_min(&lat);
        set(&mut criteria, 9, lever, lever - LATERAL_LEVER_MIN_MM);
    }
    Evaluation { criteria }
}

/// The search variables: the four axis parameters, x, y (mm), azimuth, elevation (rad),
/// then the idler pulley's position (mm).
fn with_axis(base: &CableParams, x: &[f64; 7]) -> CableParams {
    let mut p = *base;
    p.axis_point = [x[0], x[1]];
    p.axis_azimuth_rad = x[2];
    p.axis_elevation_rad = x[3];
    p.pulley = [x[4], x[5], x[6]];
    p
}

/// Result of the search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub params: CableParams,
    pub evaluation: Evaluation,
    pub evaluations: usize,
}

/// Searches the retropulsion axis of `base` (other parameters kept) for the best design.
pub fn optimize_axis(base: &CableParams) -> Placement {
    let cost = |x: &[f64; 7]| evaluate(&with_axis(base, x)).cost();
    let [px, py, pz] = base.pulley;
    let deg = |d: f64| d.to_radians();
    let starts: [[f64; 7]; 6] = [
        [base.axis_point[0], base.axis_point[1], base.axis_azimuth_rad, base.axis_elevation_rad, px, py, pz],
        [40.0, 0.0, deg(100.0), 0.0, px, py, 15.0],
        [40.0, 0.0, deg(-80.0), 0.0, px, py, -15.0],
        [35.0, 5.0, deg(120.0), deg(20.0), px, py, 20.0],
        [35.0, 5.0, deg(-60.0), deg(-20.0), px, py, -20.0],
        [45.0, -5.0, deg(160.0), 0.0, px, py, 0.0],
    ];
    let steps = [5.0, 5.0, 0.3, 0.3, 5.0, 5.0, 5.0];
    let mut best = (f64::INFINITY, starts[0]);
    let mut evaluations = 0;
    for s in starts {
        let (x, c, n) = nelder_mead(&cost, s, steps, 700);
        evaluations += n;
        if c < best.0 {
            best = (c, x);
        }
    }
    // Polish the winner.
    let (x, _, n) = nelder_mead(&cost, best.1, [1.0, 1.0, 0.05, 0.05, 1.0, 1.0, 1.0], 700);
    evaluations += n;
    let params = with_axis(base, &x);
    Placement { params, evaluation: evaluate(&params), evaluations }
}

const N: usize = 7;

/// Nelder-Mead simplex minimisation; returns (x, f(x), evaluations).
fn nelder_mead(
    f: &impl Fn(&[f64; N]) -> f64,
    x0: [f64; N],
    step: [f64; N],
    max_evals: usize,
) -> ([f64; N], f64, usize) {
    let mut pts = [x0; N + 1];
    for i in 0..N {
        pts[i + 1][i] += step[i];
    }
    let mut vals = pts.map(|p| f(&p));
    let mut evals = N + 1;
    while evals < max_evals {
        // Order: insertion sort of the N + 1 vertices by value.
        for i in 1..=N {
            let mut j = i;
            while j > 0 && vals[j] < vals[j - 1] {
                vals.swap(j, j - 1);
                pts.swap(j, j - 1);
                j -= 1;
            }
        }
        if libm::fabs(vals[N] - vals[0]) < 1e-10 {
            break;
        }
        let mut centroid = [0.0; N];
        for p in &pts[..N] {
            for j in 0..N {
                centroid[j] += p[j] / N as f64;
            }
        }
        let along = |t: f64| core::array::from_fn::<f64, N, _>(|j| centroid[j] + t * (pts[N][j] - centroid[j]));
        let xr = along(-1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            evals += 1;
            (pts[N], vals[N]) = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < vals[N - 1] {
            (pts[N], vals[N]) = (xr, fr);
        } else {
            let xc = along(0.5);
            let fc = f(&xc);
            evals += 1;
            if fc < vals[N] {
                (pts[N], vals[N]) = (xc, fc);
            } else {
                for i in 1..=N {
                    pts[i] = core::array::from_fn(|j| pts[0][j] + 0.5 * (pts[i][j] - pts[0][j]));
                    vals[i] = f(&pts[i]);
                }
                evals += N;
            }
        }
    }
    let mut b = 0;
    for i in 1..=N {
        if vals[i] < vals[b] {
            b = i;
        }
    }
    (pts[b], vals[b], evals)
}
