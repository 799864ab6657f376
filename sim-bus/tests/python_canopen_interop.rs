//! Interoperability: python-canopen as the master, over python-can's socketcand interface,
//! against the simulated hand's node (`myohand-sim`). The same scenario runs over SocketCAN
//! (`--interface socketcan --channel vcan0`) where the kernel has vcan.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

#[test]
fn python_canopen_drives_the_node_nmt_heartbeat_sdo_block_pdo_emcy_store() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut sim = Command::new(env!("CARGO_BIN_EXE_myohand-sim"))
        .args(["--socketcand", "127.0.0.1:0", "--seconds", "120"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(sim.stderr.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.split("socketcand on ").nth(1).and_then(|r| r.split_whitespace().next()).expect(&line).to_string();
    let port = addr.rsplit(':').next().unwrap();
    let python = std::env::var("MYOHAND_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&python)
        .arg(root.join("tests/python/interop_node.py"))
        .arg(root.join("od/myohand.eds"))
        .args(["--interface", "socketcand", "--host", "127.0.0.1", "--port", port])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}; run tools/setup"));
    let _ = sim.kill();
    let _ = sim.wait();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python-canopen scenario failed (is canopen installed? tools/setup):\n{text}");
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}
