//! Interoperability: python-canopen (an implementation nobody here wrote) imports the EDS
//! and finds every entry of the declaration with its name, type, access, default and limits.
//! `tools/setup --tests` installs python-canopen; without it this test fails and says so.

use std::path::Path;
use std::process::Command;

#[test]
fn eds_loads_in_python_canopen_with_every_entry_intact() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_myohand")).args(["dictionary", "--json"]).output().unwrap();
    assert!(out.status.success());
    let json = std::env::temp_dir().join(format!("myohand-dict-{}.json", std::process::id()));
    std::fs::write(&json, &out.stdout).unwrap();
    let python = myohand_tests::python();
    let res = Command::new(&python)
        .arg(root.join("tests/python/check_eds.py"))
        .arg(root.join("od/myohand.eds"))
        .arg(&json)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}; run tools/setup --tests"));
    let _ = std::fs::remove_file(&json);
    let text = format!("{}{}", String::from_utf8_lossy(&res.stdout), String::from_utf8_lossy(&res.stderr));
    assert!(
        res.status.success(),
        "python-canopen check failed (is `canopen` installed? run tools/setup --tests):\n{text}"
    );
    assert!(text.contains("entries checked"), "{text}");
}

#[test]
fn eds_command_writes_the_checked_in_file() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_myohand")).arg("eds").output().unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8(out.stdout).unwrap(), std::fs::read_to_string(root.join("od/myohand.eds")).unwrap());
}

#[test]
fn dictionary_with_an_unknown_group_fails_with_a_suggestion() {
    let out =
        Command::new(env!("CARGO_BIN_EXE_myohand")).args(["dictionary", "grip.max-forse.opposed"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("did you mean `grip.max-force.opposed`"), "{err}");
}
