//! Scripted scenarios: parsed strictly, run deterministically on the in-process bus.

use myohand_sim::scenario::{run_in_process, Scenario};

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

#[test]
fn the_grip_scenario_ends_in_a_lateral_grip_at_its_target() {
    let text = std::fs::read_to_string(root().join("tests/scenarios/grip_ball.toml")).unwrap();
    let s = Scenario::parse(&text).unwrap();
    let a = run_in_process(&s);
    assert_eq!((a.state, a.grip_mode, a.faults, a.grip_cycles), (3, 2, 0, 1), "{a:?}");
    assert!((a.force_n - 20.0).abs() < 1.5, "{a:?}");
    assert_eq!(a, run_in_process(&s), "deterministic");
}

#[test]
fn bad_scenarios_say_what_is_wrong() {
    for (text, want) in [
        ("duration_ms = 10", "missing field `name`"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 20", "after duration_ms"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nthumb_deg = 120.0", "thumb_deg"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\ncommand = { code = 9 }", "code 9"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nobject = { size_mm = -3.0, stiffness_n_per_mm = 1.0 }", "object"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsquash = true", "unknown field"),
    ] {
        let e = Scenario::parse(text).unwrap_err();
        assert!(e.contains(want), "{text}: {e}");
    }
}
