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
    // At its target less the estimate's margin for the drive train's tolerances (18 %), the
    // stop's timing on a 35 mA current count (1.2 % of 20 N each) and the kinematics window
    // that covers the angle sensors' calibration bands (1.5 deg; 0.73 of the target with it).
    assert!((0.70 * 20.0..=20.0).contains(&a.force_n), "{a:?}");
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
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nobject = { size_mm = 30.0 }", "rigid = true"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsensor = { name = \"pressure\", mode = \"open\" }", "does not exist"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsensor = { name = \"battery\", mode = \"stuck\" }", "needs a finite value (V)"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsensor = { name = \"current\", mode = \"melted\", value = 1.0 }", "not stuck, offset or open"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsensor_clear = \"nose\"", "no sensor"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsdo_write = { index = 0x2100, sub = 1, value = 5000 }", "outside"),
        ("name = \"x\"\nduration_ms = 10\n[[step]]\nat_ms = 1\nsdo_write = { index = 0x2001, sub = 4, value = 1 }", "not a writable number"),
        ("name = \"x\"\nduration_ms = 10\n[plant]\nkt_scale = 0.0", "kt_scale"),
    ] {
        let e = Scenario::parse(text).unwrap_err();
        assert!(e.contains(want), "{text}: {e}");
    }
}

#[test]
fn a_scenario_sets_the_plant_the_sensors_and_the_settings_and_reports_the_true_peak() {
    let base = |extra: &str| {
        format!(
            "name = \"rigid\"\nduration_ms = 1500\n{extra}\n[[step]]\nat_ms = 0\nnmt_start = true\n\
             sdo_write = {{ index = 0x2100, sub = 1, value = 200 }}\n[[step]]\nat_ms = 100\n\
             object = {{ size_mm = 40.0, rigid = true }}\ncommand = {{ code = 4, force_dn = 1500 }}\n\
             repeat_every_ms = 50\nuntil_ms = 1500\n"
        )
    };
    let nominal = run_in_process(&Scenario::parse(&base("")).unwrap());
    assert_eq!(nominal.observed.max_force_setting_n, 20.0, "the write took effect (after the key)");
    assert!(nominal.observed.peak_true_force_n > 10.0, "{nominal:?}");
    let strong = run_in_process(&Scenario::parse(&base("[plant]\nkt_scale = 1.2\nefficiency_scale = 1.15")).unwrap());
    assert_ne!(strong.observed.peak_true_force_n, nominal.observed.peak_true_force_n, "the plant varied");
    let open = run_in_process(
        &Scenario::parse(&(base("") + "[[step]]\nat_ms = 300\nsensor = { name = \"finger\", mode = \"open\" }\n"))
            .unwrap(),
    );
    assert_eq!(open.final_state, "fault");
    assert_ne!(open.faults & myohand_od::table::fault::SENSOR, 0);
    assert!(open.observed.emcy.contains(&myohand_device::hand::emcy_code::SENSOR), "{:?}", open.observed.emcy);
}

/// Every scenario file of `dir` (from the repository's root), run in process.
fn run_scenarios_in(dir: &str) -> Vec<(std::path::PathBuf, Scenario, myohand_sim::scenario::Observed)> {
    let mut runs = vec![];
    for entry in std::fs::read_dir(root().join(dir)).unwrap() {
        let path = entry.unwrap().path();
        let s = Scenario::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let o = run_in_process(&s).observed;
        runs.push((path, s, o));
    }
    runs
}

/// The plant's true peak within 1.10 x the tuned maximum at that peak.
fn assert_within_the_bound(path: &std::path::Path, o: &myohand_sim::scenario::Observed) {
    assert!(
        o.peak_true_force_n <= 1.10 * o.max_force_setting_n,
        "{}: {:.2} N against {:.1} N tuned",
        path.display(),
        o.peak_true_force_n,
        o.max_force_setting_n
    );
}

/// The counterexamples the force-limit properties found, kept as scenario files: each one's
/// true peak stays within 1.10 x the tuned maximum of the grip it happened in.
#[test]
fn the_force_limit_regressions_stay_within_the_bound() {
    let mut n = 0;
    for (path, s, o) in run_scenarios_in("tests/scenarios/regressions") {
        // Each ran to its end: the grip made, or the injected fault found before it.
        let sensor_fault_seen = o.emcy.iter().any(|c| c & 0xFF00 == 0x7300);
        let injected = s.steps.iter().any(|st| st.sensor.is_some());
        if injected {
            assert!(o.peak_true_force_n > 1.0 || sensor_fault_seen, "{}: neither a grip nor a fault", path.display());
        } else {
            // Good sensors: none may be blamed.
            assert!(!sensor_fault_seen, "{}: a sensor blamed with good sensors: {:04X?}", path.display(), o.emcy);
        }
        assert_within_the_bound(&path, &o);
        n += 1;
    }
    assert!(n >= 4, "the regressions are there: {n}");
}

/// The simulated patient drives the hand through the EMG input (issue 16, item 3): a
/// contraction of the close site grips the ball, rest holds it, one of the open site releases
/// it. The oracle is the plant's trace (its true aperture and contact force), not the firmware.
#[test]
fn the_simulated_patient_grips_holds_and_releases_by_emg() {
    let text = "name = \"emg\"\nduration_ms = 3000\n\
        [[step]]\nat_ms = 0\nnmt_start = true\nsdo_write = { index = 0x2200, sub = 1, value = 1 }\n\
        [[step]]\nat_ms = 100\nobject = { size_mm = 70.0, stiffness_n_per_mm = 3.0 }\n\
        emg = { close = 0.6, open = 0.0, ramp_ms = 200 }\n\
        [[step]]\nat_ms = 1500\nemg = { close = 0.0, open = 0.0, ramp_ms = 100 }\n\
        [[step]]\nat_ms = 2000\nemg = { close = 0.0, open = 0.7, ramp_ms = 100 }\n";
    let s = Scenario::parse(text).unwrap();
    let (summary, trace) = myohand_sim::scenario::run_in_process_traced(&s);
    let at = |ms: u64| *trace.iter().find(|p| p.t_us >= ms * 1000).expect("traced");
    let (gripped, held, released) = (at(1400), at(1950), at(2990));
    assert!(gripped.force_n > 10.0 && gripped.aperture_mm < 70.0, "the close site gripped: {gripped:?}");
    assert!((held.aperture_mm - gripped.aperture_mm).abs() < 0.5 && held.force_n > 10.0, "rest holds: {held:?}");
    assert!(released.aperture_mm > 90.0 && released.force_n == 0.0, "the open site released: {released:?}");
    let peak = trace.iter().map(|p| p.force_n).fold(0.0, f64::max);
    assert!(peak <= 1.10 * summary.observed.max_force_setting_n, "within the force limit: {peak:.1} N");
    assert!(Scenario::parse(&text.replace("close = 0.6", "close = 1.6")).is_err(), "a fraction above 1 is refused");
}
