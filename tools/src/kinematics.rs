//! `myohand kinematics`: the mechanism's figures, the axis optimiser, and the paper's plots.

use std::path::Path;

use anyhow::{bail, Context};
use myohand_kinematics::optimize::{evaluate, optimize_axis, Evaluation};
use myohand_kinematics::{CableHand, CableParams, FourBar, GripMode, Mechanism, Summary};
use serde_json::{json, Value};

/// Finger speed of the paper's closing time (deg/s).
pub const FINGER_SPEED_DEG_S: f64 = 150.0;

fn summary_json(mechanism: &str, grip: &str, s: &Summary, extra: Value) -> Value {
    let mut v = json!({
        "mechanism": mechanism,
        "grip": grip,
        "finger_speed_deg_s": FINGER_SPEED_DEG_S,
        "stroke_deg": s.stroke_deg,
        "closing_time_s": s.closing_time_s,
        "opening_max_mm": s.opening_max_mm,
        "opening_min_mm": s.opening_min_mm,
        "force_per_nm_min_n": s.force_per_nm_min_n,
        "force_per_nm_max_n": s.force_per_nm_max_n,
        "force_variation_pct": s.force_variation_pct,
        "force_min_at_mm": s.force_min_at_mm,
        "force_range_from_aperture_mm": myohand_kinematics::FORCE_RANGE_MIN_APERTURE_MM,
    });
    if let (Value::Object(a), Value::Object(b)) = (&mut v, extra) {
        a.extend(b);
    }
    v
}

/// The tridigital reference's figures.
pub fn tridigital() -> Value {
    let fb = FourBar::paper();
    let s = fb.summary(FINGER_SPEED_DEG_S);
    let (closed, open) = fb.finger_range();
    summary_json(
        "tridigital four-bar",
        "opposed",
        &s,
        json!({
            "finger_open_deg": open.to_degrees(),
            "finger_closed_deg": closed.to_degrees(),
            "force_at_6nm_min_n": s.force_per_nm_min_n * 6.0,
            "force_at_6nm_max_n": s.force_per_nm_max_n * 6.0,
            "paper_closing_time_s": 0.37,
        }),
    )
}

/// The cable hand's figures in one grip.
pub fn cable(mode: GripMode) -> Value {
    let h = CableHand::paper(mode);
    let s = h.summary(FINGER_SPEED_DEG_S);
    let (closed, open) = h.finger_range();
    let eta = h.params.efficiency;
    let mismatch = (0..=100)
        .map(|i| closed + (open - closed) * i as f64 / 100.0)
        .filter_map(|t| h.extensor_mismatch_mm(t).ok())
        .fold(0.0f64, |m, x| m.max(x.abs()));
    let mid = h.grip_force_n(0.5 * (closed + open), 6.0).unwrap_or(f64::NAN);
    summary_json(
        "cable hand",
        grip_name(mode),
        &s,
        json!({
            "finger_open_deg": open.to_degrees(),
            "finger_closed_deg": closed.to_degrees(),
            "efficiency": eta,
            "force_at_6nm_min_n": s.force_per_nm_min_n * 6.0 * eta,
            "force_at_6nm_max_n": s.force_per_nm_max_n * 6.0 * eta,
            "force_at_6nm_mid_stroke_n": mid,
            "extensor_thumb_radius_mm": h.extensor_thumb_mm(),
            "extensor_mismatch_max_mm": mismatch,
        }),
    )
}

pub fn grip_name(mode: GripMode) -> &'static str {
    match mode {
        GripMode::Opposed => "opposed",
        GripMode::Lateral => "lateral",
    }
}

fn evaluation_json(params: &CableParams, e: &Evaluation, evaluations: Option<usize>) -> Value {
    json!({
        "axis_point_mm": [params.axis_point[0], params.axis_point[1], 0.0],
        "axis_azimuth_deg": params.axis_azimuth_rad.to_degrees(),
        "axis_elevation_deg": params.axis_elevation_rad.to_degrees(),
        "pulley_mm": params.pulley,
        "feasible": e.feasible(),
        "evaluations": evaluations,
        "criteria": e.criteria.iter().map(|c| json!({"name": c.name, "value": c.value, "margin": c.margin})).collect::<Vec<_>>(),
    })
}

/// Runs the optimiser from the default design and reports the best placement.
pub fn optimize() -> Value {
    let base = CableParams::paper();
    let best = optimize_axis(&base);
    json!({
        "best": evaluation_json(&best.params, &best.evaluation, Some(best.evaluations)),
        "default": evaluation_json(&base, &evaluate(&base), None),
    })
}

/// Human-readable summary lines.
pub fn print_summary(v: &Value) {
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    println!("{} ({} grip)", v["mechanism"].as_str().unwrap_or(""), v["grip"].as_str().unwrap_or(""));
    println!("  stroke              {:8.2} deg", f("stroke_deg"));
    println!("  closing time        {:8.3} s at {} deg/s (kinematic)", f("closing_time_s"), FINGER_SPEED_DEG_S);
    println!("  opening             {:8.2} mm open, {:.2} mm closed", f("opening_max_mm"), f("opening_min_mm"));
    println!(
        "  force per N.m       {:8.2} to {:.2} N (variation {:.1} %)",
        f("force_per_nm_min_n"),
        f("force_per_nm_max_n"),
        f("force_variation_pct")
    );
    println!("  force at 6 N.m      {:8.1} to {:.1} N", f("force_at_6nm_min_n"), f("force_at_6nm_max_n"));
}

pub fn print_optimize(v: &Value) {
    let b = &v["best"];
    println!(
        "best axis through ({:.1}, {:.1}, 0) mm, azimuth {:.1} deg, elevation {:.1} deg; pulley {:?} mm ({} evaluations)",
        b["axis_point_mm"][0].as_f64().unwrap_or(0.0),
        b["axis_point_mm"][1].as_f64().unwrap_or(0.0),
        b["axis_azimuth_deg"].as_f64().unwrap_or(0.0),
        b["axis_elevation_deg"].as_f64().unwrap_or(0.0),
        b["pulley_mm"].as_array().map(|a| a.iter().map(|x| format!("{:.1}", x.as_f64().unwrap_or(0.0))).collect::<Vec<_>>()),
        b["evaluations"]
    );
    println!("{:40} {:>10} {:>10}", "criterion", "value", "margin");
    for c in b["criteria"].as_array().into_iter().flatten() {
        println!(
            "{:40} {:>10.3} {:>10.3}{}",
            c["name"].as_str().unwrap_or(""),
            c["value"].as_f64().unwrap_or(f64::NAN),
            c["margin"].as_f64().unwrap_or(f64::NAN),
            if c["margin"].as_f64().unwrap_or(-1.0) >= 0.0 { "" } else { "  NOT MET" }
        );
    }
}

/// Writes the plots into `dir` (SVG and PNG each); returns the files written.
pub fn plots(dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    crate::plot::register_font()?;
    let fb = FourBar::paper();
    let opp = CableHand::paper(GripMode::Opposed);
    let lat = CableHand::paper(GripMode::Lateral);
    let mechs: [(&str, &dyn MechView); 3] =
        [("tridigital four-bar", &fb), ("cable hand, opposed", &opp), ("cable hand, lateral", &lat)];
    let mut written = Vec::new();

    // Figures 3 and 6: grip force per N.m against the finger stroke (from the open stop).
    let force: Vec<(String, Vec<(f64, f64)>)> = mechs
        .iter()
        .map(|(name, m)| {
            let (lo, hi) = m.range();
            let pts = (0..=400)
                .map(|i| hi - (hi - lo) * i as f64 / 400.0)
                .filter_map(|t| m.at(t).map(|(d, f)| ((hi - t).to_degrees(), d, f)))
                .filter(|(_, d, _)| *d >= myohand_kinematics::FORCE_RANGE_MIN_APERTURE_MM)
                .map(|(s, _, f)| (s, f))
                .collect();
            (name.to_string(), pts)
        })
        .collect();
    written.extend(crate::plot::lines(
        dir,
        "force_vs_stroke",
        "Grip force per N.m of finger torque (paper figs. 3 and 6)",
        "finger stroke from the open stop (deg)",
        "grip force (N per N.m)",
        &force,
    )?);

    // Aperture against time at 150 deg/s, closing from the open stop.
    let w = FINGER_SPEED_DEG_S.to_radians();
    let aperture: Vec<(String, Vec<(f64, f64)>)> = mechs
        .iter()
        .map(|(name, m)| {
            let (lo, hi) = m.range();
            let t_end = (hi - lo) / w;
            let pts = (0..=300)
                .map(|i| t_end * i as f64 / 300.0)
                .filter_map(|t| m.at(hi - w * t).map(|(d, _)| (t, d)))
                .collect();
            (name.to_string(), pts)
        })
        .collect();
    written.extend(crate::plot::lines(
        dir,
        "aperture_vs_time",
        "Aperture while closing at 150 deg/s (kinematic)",
        "time (s)",
        "aperture MT (mm)",
        &aperture,
    )?);

    // Figure 4: the four extreme thumb positions, two projections.
    let mut segments = Vec::new();
    for (mode, h) in [("opposed", &opp), ("lateral", &lat)] {
        let (lo, hi) = h.finger_range();
        for (state, t) in [("open", hi), ("closed", lo)] {
            let p = h.thumb_pose_at(t)?;
            let m = h.finger_point(t);
            segments.push(crate::plot::Pose {
                label: format!("{mode} {state}"),
                finger: [[0.0, 0.0, 0.0], [m.x, m.y, m.z]],
                thumb: [[p.pivot.x, p.pivot.y, p.pivot.z], [p.tip.x, p.tip.y, p.tip.z]],
            });
        }
    }
    written.extend(crate::plot::poses(dir, "thumb_positions", &segments)?);
    Ok(written)
}

/// Aperture and force per N.m at one finger angle, for any mechanism.
trait MechView {
    fn range(&self) -> (f64, f64);
    fn at(&self, t: f64) -> Option<(f64, f64)>;
}
impl<M: Mechanism> MechView for M {
    fn range(&self) -> (f64, f64) {
        self.finger_range()
    }
    fn at(&self, t: f64) -> Option<(f64, f64)> {
        self.state(t).ok().map(|s| (s.aperture_mm, s.grip_force_n(1.0)))
    }
}

/// Parses `--grip`.
pub fn parse_grip(s: &str) -> anyhow::Result<GripMode> {
    match s {
        "opposed" => Ok(GripMode::Opposed),
        "lateral" => Ok(GripMode::Lateral),
        other => bail!("unknown grip `{other}`: use `opposed` or `lateral`"),
    }
}

/// Which kinematics report `myohand kinematics` prints.
pub enum Which {
    Tridigital,
    Cable(String),
    Optimize,
}

/// `myohand kinematics [tridigital|cable --grip G|optimize] [--plots DIR] [--json]`.
pub fn command(which: Option<Which>, plots_dir: Option<&Path>, json: bool) -> anyhow::Result<()> {
    if let Some(dir) = plots_dir {
        for f in plots(dir)? {
            eprintln!("wrote {}", f.display());
        }
        if which.is_none() {
            return Ok(());
        }
    }
    let values = match which {
        Some(Which::Tridigital) => vec![tridigital()],
        Some(Which::Cable(grip)) => vec![cable(parse_grip(&grip)?)],
        Some(Which::Optimize) => {
            let v = optimize();
            if json {
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print_optimize(&v);
            }
            return Ok(());
        }
        None => vec![tridigital(), cable(GripMode::Opposed), cable(GripMode::Lateral)],
    };
    if json {
        let out = if values.len() == 1 { values[0].clone() } else { Value::Array(values) };
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        values.iter().for_each(print_summary);
    }
    Ok(())
}
