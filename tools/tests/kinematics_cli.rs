//! The `myohand kinematics` interface that checks and scripts rely on.

use std::process::Command;

fn json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_myohand")).args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

const KEYS: [&str; 7] = [
    "stroke_deg",
    "closing_time_s",
    "opening_max_mm",
    "opening_min_mm",
    "force_per_nm_min_n",
    "force_per_nm_max_n",
    "force_variation_pct",
];

#[test]
fn tridigital_json_has_the_paper_figures() {
    let v = json(&["kinematics", "tridigital", "--json"]);
    for k in KEYS {
        assert!(v[k].is_f64(), "{k}");
    }
    assert!((v["stroke_deg"].as_f64().unwrap() - 51.4).abs() < 0.3);
    assert!((v["force_variation_pct"].as_f64().unwrap() - 25.2).abs() < 1.0);
}

#[test]
fn cable_json_for_both_grips_meets_the_targets() {
    let o = json(&["kinematics", "cable", "--grip", "opposed", "--json"]);
    let l = json(&["kinematics", "cable", "--grip", "lateral", "--json"]);
    for k in KEYS {
        assert!(o[k].is_f64() && l[k].is_f64(), "{k}");
    }
    assert!((o["opening_max_mm"].as_f64().unwrap() - 100.0).abs() <= 2.0);
    let lo = l["opening_max_mm"].as_f64().unwrap();
    assert!((35.0..=40.0).contains(&lo));
    for v in [&o, &l] {
        assert!(v["closing_time_s"].as_f64().unwrap() < 0.4);
        assert!(v["force_variation_pct"].as_f64().unwrap() <= 25.0);
    }
}

#[test]
fn an_unknown_grip_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(["kinematics", "cable", "--grip", "sideways", "--json"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("use `opposed` or `lateral`"));
}

#[test]
fn plots_are_written_as_svg_and_png() {
    let dir = std::env::temp_dir().join(format!("myohand-plots-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(["kinematics", "--plots", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for name in ["force_vs_stroke", "aperture_vs_time", "thumb_positions"] {
        let svg = std::fs::read_to_string(dir.join(format!("{name}.svg"))).unwrap();
        assert!(svg.contains("<svg") && (svg.contains("polyline") || svg.contains("path")), "{name}.svg");
        let png = std::fs::read(dir.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}.png");
        assert!(png.len() > 10_000, "{name}.png is too small to hold a plot");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn optimize_json_reports_a_feasible_placement_with_margins() {
    let v = json(&["kinematics", "optimize", "--json"]);
    assert_eq!(v["best"]["feasible"], true);
    let criteria = v["best"]["criteria"].as_array().unwrap();
    assert_eq!(criteria.len(), 10);
    for c in criteria {
        assert!(c["margin"].as_f64().unwrap() >= 0.0, "{c}");
    }
    assert!(v["best"]["axis_azimuth_deg"].is_f64());
}
