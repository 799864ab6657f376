//! `myohand log`: candump-format logs recorded, checked, replayed; bad logs refused.

use std::process::Command;

fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_myohand")).args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

#[test]
fn a_recorded_log_is_candump_format_and_replays() {
    let f = std::env::temp_dir().join(format!("myohand-log-{}.log", std::process::id()));
    let (ok, out, err) = run(&["log", "record", f.to_str().unwrap(), "--duration", "500ms", "--start"]);
    assert!(ok && out.contains("recorded"), "{err}");
    let text = std::fs::read_to_string(&f).unwrap();
    let first = text.lines().next().unwrap();
    assert!(first.starts_with('(') && first.contains(") vcan0 000#0110"), "{first}");
    let (ok, out, _) = run(&["log", "check", f.to_str().unwrap(), "--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["by_id"]["0x190"].as_u64().unwrap() >= 20, "TPDO1 every 20 ms: {v}");
    let (ok, out, err) = run(&["log", "replay", f.to_str().unwrap(), "--speed", "2"]);
    assert!(ok && out.contains("replayed"), "{err}");
    let _ = std::fs::remove_file(f);
}

#[test]
fn a_corrupt_log_is_refused_with_its_line() {
    let f = std::env::temp_dir().join(format!("myohand-badlog-{}.log", std::process::id()));
    std::fs::write(&f, "(1436509052.249713) vcan0 123#DEADBEEF\n(1436509052.249714) vcan0 123#DEADBEE\n").unwrap();
    let (ok, _, err) = run(&["log", "check", f.to_str().unwrap()]);
    assert!(!ok && err.contains("line 2") && err.contains("0 to 8 bytes of hex"), "{err}");
    let (ok, _, err) = run(&["log", "replay", f.to_str().unwrap(), "--speed", "0"]);
    assert!(!ok && err.contains("--speed"), "{err}");
    let _ = std::fs::remove_file(f);
}
