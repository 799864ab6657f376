//! `myohand` against the built-in simulated hand: the interfaces scripts rely on, and every
//! bad input gets a clear message and a non-zero exit.

use std::process::{Command, Output};

fn myohand(args: &[&str], key: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand"));
    c.args(args).env_remove("MYOHAND_KEY");
    if let Some(k) = key {
        c.env("MYOHAND_KEY", k);
    }
    c.output().unwrap()
}

fn ok_json(args: &[&str], key: Option<&str>) -> serde_json::Value {
    let o = myohand(args, key);
    assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn err(args: &[&str], key: Option<&str>) -> String {
    let o = myohand(args, key);
    assert_eq!(o.status.code(), Some(1), "{args:?} should fail: {}", String::from_utf8_lossy(&o.stdout));
    String::from_utf8_lossy(&o.stderr).to_string()
}

#[test]
fn params_json_has_the_keys_scripts_rely_on() {
    let v = ok_json(&["params", "grip", "--json"], None);
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 10);
    for k in ["name", "index", "subindex", "value", "unit", "min", "max", "default"] {
        assert!(rows.iter().all(|r| r.get(k).is_some()), "{k}");
    }
    let f = rows.iter().find(|r| r["name"] == "grip.max-force.opposed").unwrap();
    assert_eq!((f["index"].as_u64(), f["subindex"].as_u64()), (Some(0x2100), Some(1)));
    assert_eq!(f["value"].as_f64(), Some(40.0));
    assert_eq!(f["unit"], "N");
    assert_eq!(f["max"].as_f64(), Some(100.0));
}

#[test]
fn get_reads_one_entry_from_the_hand() {
    let v = ok_json(&["get", "comm.heartbeat.producer", "--json"], None);
    assert_eq!(v["value"].as_f64(), Some(1000.0));
    assert_eq!(v["unit"], "ms");
}

#[test]
fn set_converts_units_unlocks_and_reads_back() {
    let v = ok_json(&["set", "grip.max-force.opposed", "45N", "--json"], Some("0x4D594F48"));
    assert_eq!(v[0]["value"].as_f64(), Some(45.0));
    let v = ok_json(&["set", "grip.timeout", "0.25s", "--json"], Some("0x4D594F48"));
    assert_eq!(v[0]["value"].as_f64(), Some(250.0));
}

#[test]
fn a_wrong_unit_a_missing_unit_and_out_of_range_are_refused_before_sending() {
    assert!(err(&["set", "grip.max-force.opposed", "45mm"], Some("0x4D594F48")).contains("wrong unit"));
    assert!(err(&["set", "grip.max-force.opposed", "45"], Some("0x4D594F48")).contains("missing unit"));
    assert!(err(&["set", "grip.max-force.opposed", "450N"], Some("0x4D594F48"))
        .contains("out of range: allowed 5 to 100 N"));
}

#[test]
fn an_unknown_name_suggests_the_nearest() {
    assert!(err(&["get", "grip.max-forse.opposed"], None).contains("did you mean `grip.max-force.opposed`"));
}

#[test]
fn a_locked_entry_without_a_key_says_how_to_give_it() {
    let e = err(&["set", "grip.max-force.opposed", "45N"], None);
    assert!(e.contains("--key-file") && e.contains("MYOHAND_KEY"), "{e}");
}

#[test]
fn a_wrong_key_is_refused_by_the_hand() {
    assert!(err(&["set", "grip.max-force.opposed", "45N"], Some("1234")).contains("refused the access key"));
}

#[test]
fn a_read_only_entry_cannot_be_set() {
    assert!(err(&["set", "status.aperture", "10mm"], None).contains("read-only"));
}

#[test]
fn grip_close_then_status() {
    let v = ok_json(&["grip", "close", "--json"], None);
    assert!(v["aperture_mm"].as_f64().unwrap() < 2.0, "{v}");
    let v = ok_json(&["grip", "aperture", "60mm", "--duration", "1.5s", "--json"], None);
    assert!((v["aperture_mm"].as_f64().unwrap() - 60.0).abs() < 2.0, "{v}");
}

#[test]
fn grip_with_bad_values_fails_clearly() {
    assert!(err(&["grip", "squeeze"], None).contains("unknown grip action"));
    assert!(err(&["grip", "force"], None).contains("needs a value"));
    assert!(err(&["grip", "force", "30mm"], None).contains("wrong unit"));
    assert!(err(&["grip", "close", "--speed", "150%"], None).contains("out of range"));
}

#[test]
fn info_reports_identity_status_and_usage() {
    let v = ok_json(&["info", "--json"], None);
    assert_eq!(v["identity"]["device"], "myohand");
    assert_eq!(v["status"]["grip_mode"], "opposed (tripod)");
    assert!(v["usage"]["grip_cycles"].is_number());
}

#[test]
fn the_demo_tours_the_hand_and_writes_its_plots() {
    let dir = std::env::temp_dir().join(format!("myohand-demo-{}", std::process::id()));
    let o = myohand(&["demo", "--out", dir.to_str().unwrap()], None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for step in
        ["gripping at force", "lateral (key)", "thumb left lateral while gripping", "command timeout", "master lost"]
    {
        assert!(text.contains(step), "{step} missing from the tour");
    }
    assert!(dir.join("demo_tour.png").exists());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn scan_finds_the_hand_with_its_identity_and_state() {
    let v = ok_json(&["scan", "--up-to", "20", "--json"], None);
    let nodes = v.as_array().unwrap();
    assert_eq!(nodes.len(), 1);
    assert_eq!(nodes[0]["node"], 16);
    assert_eq!(nodes[0]["myohand"], true);
    assert_eq!(nodes[0]["state"], "pre-operational");
}

#[test]
fn restore_defaults_asks_first_and_works_with_yes() {
    assert!(err(&["restore-defaults"], None).contains("not a terminal: confirm with --yes; nothing was changed"));
    assert!(err(&["restore-defaults", "--yes"], None).contains("access key"), "0x1011 is locked");
    let o = myohand(&["restore-defaults", "--yes"], Some("0x4D594F48"));
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("next reset"));
}

#[test]
fn completions_are_generated_for_bash() {
    let o = myohand(&["completions", "bash"], None);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("_myohand()") && s.contains("profile"));
}

#[test]
fn test_closing_time_measures_open_to_contact() {
    let v = ok_json(&["test", "closing-time", "--json"], None);
    let t = v["closing_time_s"].as_f64().unwrap();
    assert!(t > 0.25 && t < 0.6, "{v}");
    assert_eq!(v["meets_paper"], t < 0.4);
}

#[test]
fn test_grip_force_stays_within_the_maximum_and_plots() {
    let dir = std::env::temp_dir().join(format!("myohand-gf-{}", std::process::id()));
    let v = ok_json(&["test", "grip-force", "--plot", dir.to_str().unwrap(), "--json"], None);
    let peak = v["peak_force_n"].as_f64().unwrap();
    assert!(peak > 30.0 && peak <= 40.0, "{v}");
    assert_eq!(v["final_state"], "gripping at force");
    assert!(dir.join("grip_force.png").exists());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn monitor_prints_the_status_and_records_csv() {
    let f = std::env::temp_dir().join(format!("myohand-monitor-{}.csv", std::process::id()));
    let o = myohand(&["monitor", "--duration", "1s", "--every", "250ms", "--csv", f.to_str().unwrap()], None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("idle / holding") && out.contains("opposed (tripod)") && out.contains("faults: none"),
        "{out}"
    );
    let csv = std::fs::read_to_string(&f).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("t_s,state,grip_mode,aperture_mm,force_n,current_a,faults,battery_v"));
    assert!(lines.count() >= 20, "TPDO1 at least every 20 ms");
    assert!(err(&["monitor", "--duration", "1 parsec"], None).contains("--duration"));
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_reader_that_stops_early_ends_the_tool_quietly() {
    use std::io::Read;
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(["dictionary", "--json"]) // 116 KB: more than a pipe holds
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut first = [0u8; 16];
    out.read_exact(&mut first).unwrap();
    drop(out); // like `| head -c 16`
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    child.wait().unwrap();
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn fit_in_a_pipe_prints_a_line_per_sample_and_calibrates_the_simulated_patient() {
    // The live view: a line per EMG sample (TPDO4, every 10 ms) for its duration.
    let o = myohand(&["fit", "--duration", "1s"], None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    let lines = out.lines().filter(|l| l.contains(" close ") && l.contains("per mille")).count();
    assert!((80..=120).contains(&lines), "{lines} samples in 1 s:\n{out}");

    // The calibration: each step in the lines, then the figures and the proposal, written
    // only with --yes (and the key).
    let o = myohand(&["fit", "--calibrate", "--positions", "2"], None);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("[1 of 26] arm hanging at the side: relax completely"), "{out}");
    assert!(out.contains("[26 of 26] elbow bent at 90 degrees: relax"), "{out}");
    assert!(out.contains("proposal: close dead zone"), "{out}");
    assert!(out.contains("the proposal is NOT written"), "{out}");
    let e = err(&["fit", "--calibrate", "--positions", "2", "--yes"], None);
    assert!(e.contains("access key"), "{e}");
    let v = ok_json(&["fit", "--calibrate", "--positions", "2", "--yes", "--json"], Some("0x4D594F48"));
    assert_eq!(v["written"], true);
    let dz = v["figures"]["proposal"]["dead_zone_close"].as_u64().unwrap();
    let rest = v["figures"]["close"]["rest_max"].as_u64().unwrap();
    assert!(dz > rest, "{v}");
}

#[test]
fn fit_training_scores_the_simulated_patient_and_bad_fit_options_are_refused() {
    let v = ok_json(&["fit", "--train", "open", "--train-for", "5s", "--json"], None);
    assert_eq!(v["training"]["site"], "open");
    let pct = v["training"]["percent"].as_f64().unwrap();
    assert!(pct > 80.0, "the simulated patient aims at the band's middle: {v}");
    // Saved with the calibration it belongs to: refused without one, added to the file's.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("patient.toml");
    let f = file.to_str().unwrap();
    let e = err(&["fit", "--train", "open", "--train-for", "2s", "--profile", f], None);
    assert!(e.contains("calibrate first"), "{e}");
    assert!(!file.exists(), "nothing saved");
    ok_json(&["fit", "--calibrate", "--positions", "2", "--yes", "--json", "--profile", f], Some("0x4D594F48"));
    ok_json(&["fit", "--train", "close", "--train-for", "2s", "--json", "--profile", f], None);
    let text = std::fs::read_to_string(&file).unwrap();
    let p: toml::Value = toml::from_str(&text).unwrap();
    let fitting = &p["fitting"];
    assert_eq!(fitting["written"].as_bool(), Some(true), "{text}");
    assert_eq!(fitting["training"].as_array().map(|t| t.len()), Some(1), "{text}");
    assert_eq!(fitting["training"][0]["site"].as_str(), Some("close"));
    // And the profile imports: the record is the clinical record's, not a setting.
    let o = myohand(&["profile", "import", f, "--yes"], Some("0x4D594F48"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(err(&["fit", "--target", "150%"], None).contains("not a share between 0 and 100 %"));
    assert!(err(&["fit", "--rest", "5 parsecs"], None).contains("--rest 5 parsecs"));
    for bad in
        [&["fit", "--positions", "4"][..], &["fit", "--train", "elbow"], &["fit", "--calibrate", "--train", "open"]]
    {
        let o = myohand(bad, None);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", String::from_utf8_lossy(&o.stderr));
    }
}
