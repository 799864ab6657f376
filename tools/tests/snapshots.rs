//! Snapshots of the human output (tables, messages, errors) on the built-in simulated hand:
//! a change in what prosthetists read is seen in review. They are `insta` snapshots: after a
//! deliberate change, `INSTA_UPDATE=always cargo test -p myohand-tools --test snapshots`
//! rewrites them (or `cargo insta review`, where cargo-insta is installed).

use std::process::Command;

fn check(name: &str, args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(args)
        .env("MYOHAND_KEY", "0x4D594F48")
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let text = format!(
        "$ myohand {}\n{}{}[exit {}]\n",
        args.join(" "),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
        o.status.code().unwrap_or(-1)
    );
    insta::with_settings!({ snapshot_path => "snapshots", prepend_module_to_snapshot => false, omit_expression => true }, {
        insta::assert_snapshot!(name, text);
    });
}

#[test]
fn info() {
    check("info", &["info"]);
}

#[test]
fn params_of_a_group() {
    check("params-grip", &["params", "grip"]);
}

#[test]
fn get_and_set_with_units() {
    check("get", &["get", "grip.max-force.opposed"]);
    check("set", &["set", "grip.timeout", "250ms"]);
}

#[test]
fn scan() {
    check("scan", &["scan"]);
}

#[test]
fn bad_inputs_read_clearly() {
    check("err-unknown-name", &["get", "grip.max-force.oposed"]);
    check("err-out-of-range", &["set", "grip.max-force.opposed", "400N"]);
    check("err-wrong-unit", &["set", "grip.max-force.opposed", "45mm"]);
    check("err-missing-unit", &["set", "grip.max-force.opposed", "45"]);
    check("err-read-only", &["set", "status.force", "10N"]);
    check("err-bad-grip", &["grip", "squeeze"]);
}
