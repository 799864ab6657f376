//! `myohand --socketcand` against a simulated hand served in real time: settings persist
//! from one command to the next, as on a real hand.

use std::process::Command;

use myohand_tests::ServedHand;

fn myohand(port: u16, args: &[&str]) -> (bool, String, String) {
    let addr = format!("127.0.0.1:{port}");
    let o = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(["--socketcand", &addr])
        .args(args)
        .env("MYOHAND_KEY", "0x4D594F48")
        .output()
        .unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

#[test]
fn a_setting_made_by_one_command_is_read_by_the_next() {
    let hand = ServedHand::start(16);
    let (ok, _, err) = myohand(hand.port, &["set", "grip.max-force.lateral", "25.5N"]);
    assert!(ok, "{err}");
    let (ok, out, err) = myohand(hand.port, &["get", "grip.max-force.lateral", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["value"].as_f64(), Some(25.5));
}

#[test]
fn grip_and_info_in_real_time() {
    let hand = ServedHand::start(16);
    let (ok, out, err) = myohand(hand.port, &["grip", "close", "--duration", "900ms", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["aperture_mm"].as_f64().unwrap() < 5.0, "{v}");
    let (ok, out, _) = myohand(hand.port, &["info"]);
    assert!(ok && out.contains("myohand node 16"), "{out}");
}

#[test]
fn no_server_is_a_clear_error() {
    let (ok, _, err) = myohand(1, &["info"]);
    assert!(!ok);
    assert!(err.contains("cannot reach socketcand"), "{err}");
}
