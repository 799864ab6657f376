//! Patient profiles: export, diff, import all or nothing, and every bad input refused with
//! nothing written.

use std::path::PathBuf;
use std::process::Command;

use myohand_tests::ServedHand;

fn run(port: Option<u16>, args: &[&str]) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand"));
    if let Some(p) = port {
        c.args(["--socketcand", &format!("127.0.0.1:{p}")]);
    }
    let o = c.args(args).env("MYOHAND_KEY", "0x4D594F48").output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("myohand-profile-{}-{name}.toml", std::process::id()))
}

fn edit(path: &PathBuf, from: &str, to: &str) {
    let t = std::fs::read_to_string(path).unwrap();
    assert!(t.contains(from), "{from} not in the profile:\n{t}");
    std::fs::write(path, t.replace(from, to)).unwrap();
}

fn value(port: u16, name: &str) -> f64 {
    let (ok, out, err) = run(Some(port), &["get", name, "--json"]);
    assert!(ok, "{err}");
    serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"].as_f64().unwrap()
}

#[test]
fn export_writes_the_header_and_every_setting_with_units() {
    let f = tmp("export");
    let (ok, out, err) = run(None, &["profile", "export", f.to_str().unwrap(), "--comment", "left hand"]);
    assert!(ok, "{err}");
    assert!(out.contains("exported"));
    let t = std::fs::read_to_string(&f).unwrap();
    for want in [
        "product = \"myohand\"",
        "comment = \"left hand\"",
        "\"grip.max-force.opposed\" = \"40.0 N\"",
        "\"grip.timeout\" = \"300 ms\"",
    ] {
        assert!(t.contains(want), "{want} missing:\n{t}");
    }
    let _ = std::fs::remove_file(f);
}

#[test]
fn import_changes_diff_then_applies_stores_and_verifies() {
    let hand = ServedHand::start(16);
    let f = tmp("import");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"45.5 N\"");
    edit(&f, "\"grip.timeout\" = \"300 ms\"", "\"grip.timeout\" = \"0.25 s\"");
    let (ok, out, _) = run(Some(hand.port), &["profile", "diff", f.to_str().unwrap()]);
    assert!(ok && out.contains("40.0 N -> 45.5 N") && out.contains("300 ms -> 250 ms"), "{out}");
    let (ok, out, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(ok, "{err}");
    assert!(out.contains("imported 2 settings, stored and verified"), "{out}");
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 45.5);
    let (ok, out, _) = run(Some(hand.port), &["profile", "diff", f.to_str().unwrap()]);
    assert!(ok && out.contains("already has every setting"), "{out}");
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_bad_profile_is_refused_with_every_reason_and_nothing_written() {
    let hand = ServedHand::start(16);
    let f = tmp("bad");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"450 N\"");
    edit(&f, "\"grip.timeout\" = \"300 ms\"", "\"grip.timeout\" = \"300 mm\"");
    let t = std::fs::read_to_string(&f)
        .unwrap()
        .replace("[values]", "[values]\n\"no.such-entry\" = \"1\"\n\"status.aperture\" = \"1 mm\"");
    std::fs::write(&f, t).unwrap();
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok);
    for want in [
        "nothing was written",
        "out of range",
        "wrong unit",
        "no.such-entry: no such entry",
        "status.aperture: not a profile setting",
    ] {
        assert!(err.contains(want), "{want}:\n{err}");
    }
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 40.0);
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_profile_for_another_product_or_firmware_or_a_malformed_file_is_refused() {
    let f = tmp("other");
    assert!(run(None, &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "product_code = 1", "product_code = 2");
    edit(&f, "firmware = \"0.1.0\"", "firmware = \"2.0.0\"");
    let (ok, _, err) = run(None, &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok && err.contains("product code 2") && err.contains("firmware 2.0.0"), "{err}");
    std::fs::write(&f, "[profile]\nproduct = \"myohand\"\nthis is not toml").unwrap();
    let (ok, _, err) = run(None, &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok && err.contains("is not a valid profile"), "{err}");
    let (ok, _, err) = run(None, &["profile", "import", "/nonexistent/profile.toml", "--yes"]);
    assert!(!ok && err.contains("cannot read"), "{err}");
    let _ = std::fs::remove_file(f);
}

#[test]
fn without_yes_and_without_a_terminal_nothing_is_written() {
    let f = tmp("noyes");
    assert!(run(None, &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"41.0 N\"");
    let (ok, _, err) = run(None, &["profile", "import", f.to_str().unwrap()]);
    assert!(!ok && err.contains("--yes") && err.contains("nothing was written"), "{err}");
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_value_the_hand_refuses_undoes_the_whole_import() {
    // Dead zone 700 counts above any full scale the profile sets: the hand refuses it in any
    // order, so everything already written is put back.
    let hand = ServedHand::start(16);
    let f = tmp("undo");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"45.0 N\"");
    edit(&f, "\"emg.dead-zone.close\" = \"80 counts\"", "\"emg.dead-zone.close\" = \"700 counts\"");
    edit(&f, "\"emg.full-scale.close\" = \"600 counts\"", "\"emg.full-scale.close\" = \"650 counts\"");
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok && err.contains("undone"), "{err}");
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 40.0);
    assert_eq!(value(hand.port, "emg.full-scale.close"), 600.0);
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_reset_of_the_hand_half_way_leaves_its_previous_settings() {
    let hand = ServedHand::with_fault(16, Some(4)); // the unlock, then two settings, then a reset
    let f = tmp("reset");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    edit(&f, "\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"45.0 N\"");
    edit(&f, "\"grip.max-force.lateral\" = \"30.0 N\"", "\"grip.max-force.lateral\" = \"25.0 N\"");
    edit(&f, "\"grip.timeout\" = \"300 ms\"", "\"grip.timeout\" = \"250 ms\"");
    edit(&f, "\"grip.accel\" = \"35 permille/10ms\"", "\"grip.accel\" = \"40 permille/10ms\"");
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok, "the import must report the interruption");
    assert!(err.contains("0x08000020"), "the node's refusal: {err}");
    assert!(err.ends_with("the import was undone: the hand has its previous settings\n"), "{err:?}");
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 40.0);
    assert_eq!(value(hand.port, "grip.max-force.lateral"), 30.0);
    assert_eq!(value(hand.port, "grip.timeout"), 300.0);
    assert_eq!(value(hand.port, "grip.accel"), 35.0);
    let _ = std::fs::remove_file(f);
}

fn dcf(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("myohand-profile-{}-{name}.dcf", std::process::id()))
}

/// `INDEX:SUB=RAW` of an entry, as the python helper takes it.
fn spec(name: &str, raw: i64) -> String {
    let e = myohand_od::by_name(name).unwrap();
    format!("{:04X}:{:X}={raw}", e.index(), e.subindex())
}

#[test]
fn a_dcf_profile_goes_through_python_canopen_both_ways_and_imports() {
    // Exported as a DCF by us, read by python-canopen (values found), changed and written
    // back by python-canopen's exporter, then imported by us into the hand.
    let hand = ServedHand::start(16);
    let (ours, theirs) = (dcf("ours"), dcf("theirs"));
    let (ok, out, err) = run(Some(hand.port), &["profile", "export", ours.to_str().unwrap(), "--comment", "left hand"]);
    assert!(ok && out.contains("exported"), "{err}");
    let text = std::fs::read_to_string(&ours).unwrap();
    assert!(text.contains("[DeviceComissioning]\nNodeID=16") && text.contains("Line1=left hand"), "{text}");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let python = myohand_tests::python();
    let res = Command::new(&python)
        .arg(root.join("tests/python/dcf_roundtrip.py"))
        .args([ours.to_str().unwrap(), theirs.to_str().unwrap(), "16"])
        .args([spec("grip.max-force.opposed", 400), spec("grip.timeout", 300), "1018:2=1".into()])
        .arg("--")
        .args([spec("grip.max-force.opposed", 455), spec("grip.timeout", 250)])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}; run tools/setup --tests"));
    let said = format!("{}{}", String::from_utf8_lossy(&res.stdout), String::from_utf8_lossy(&res.stderr));
    assert!(res.status.success() && said.contains("3 values checked, 2 set"), "python-canopen:\n{said}");
    let (ok, out, err) = run(Some(hand.port), &["profile", "diff", theirs.to_str().unwrap()]);
    assert!(ok && out.contains("40.0 N -> 45.5 N") && out.contains("300 ms -> 250 ms"), "{out}{err}");
    let (ok, out, err) = run(Some(hand.port), &["profile", "import", theirs.to_str().unwrap(), "--yes"]);
    assert!(ok && out.contains("imported 2 settings, stored and verified"), "{out}{err}");
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 45.5);
    assert_eq!(value(hand.port, "grip.timeout"), 250.0);
    let _ = (std::fs::remove_file(ours), std::fs::remove_file(theirs));
}

#[test]
fn a_bad_dcf_is_refused_with_its_lines_and_nothing_written() {
    let hand = ServedHand::start(16);
    let f = dcf("bad");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    let e = myohand_od::by_name("grip.max-force.opposed").unwrap();
    let t = std::fs::read_to_string(&f).unwrap();
    let section = format!("[{:04X}sub{:X}]\n", e.index(), e.subindex());
    let at = t.find(&section).expect("the entry's section");
    let start = at + t[at..].find("ParameterValue=").unwrap();
    let end = start + t[start..].find('\n').unwrap();
    // Far above the limits, a value that is no number, a line that is no key=value.
    let bad = format!("{}ParameterValue=60000{}", &t[..start], &t[end..]).replacen(
        "[1017]\n",
        "[1017]\nParameterValue=often\n",
        1,
    );
    std::fs::write(&f, &bad).unwrap();
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok, "a DCF out of the limits must be refused");
    assert!(err.contains("not a valid DCF profile") && err.contains("above the entry's limits"), "{err}");
    assert!(err.contains("`often` is not a number") && err.contains("line "), "{err}");
    std::fs::write(&f, bad.replacen("[1017]\n", "[1017]\nnonsense\n", 1)).unwrap();
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok && err.contains("EDS line"), "{err}");
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 40.0);
    let _ = std::fs::remove_file(f);
}

/// Issue 30, item 1: the unit's calibration is never part of a patient profile. Export leaves
/// it out; a profile that names a calibration entry (the old unit's, restored to a
/// replacement hand) is refused with its name and why, and nothing is written.
#[test]
fn a_profile_that_names_a_calibration_entry_is_refused() {
    let hand = ServedHand::start(16);
    let f = tmp("calibration");
    assert!(run(Some(hand.port), &["profile", "export", f.to_str().unwrap()]).0);
    let t = std::fs::read_to_string(&f).unwrap();
    for calibration in ["drive.", "calibration.", "stall.motor-resistance", "battery.full-voltage"] {
        assert!(!t.contains(&format!("\"{calibration}")), "{calibration} exported:\n{t}");
    }
    let t = t
        .replace("\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"35.0 N\"")
        .replace("[values]", "[values]\n\"drive.gear-efficiency\" = \"380 ‰\"\n\"stall.motor-resistance\" = \"0.7 Ω\"");
    std::fs::write(&f, t).unwrap();
    let (ok, _, err) = run(Some(hand.port), &["profile", "import", f.to_str().unwrap(), "--yes"]);
    assert!(!ok);
    for want in [
        "nothing was written",
        "drive.gear-efficiency: the unit's own calibration",
        "stall.motor-resistance: the unit's own calibration",
    ] {
        assert!(err.contains(want), "{want}:\n{err}");
    }
    assert_eq!(value(hand.port, "grip.max-force.opposed"), 40.0, "all or nothing");
    assert_eq!(value(hand.port, "drive.gear-efficiency"), 345.0);
    let _ = std::fs::remove_file(f);
}
