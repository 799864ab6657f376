//! Interoperability: python-canopen as the master (over python-can's socketcand interface)
//! against the simulated hand: NMT, heartbeat, SDO expedited/segmented/block, abort codes,
//! PDO configuration of the remote node, EMCY, store. Over SocketCAN the same scenario runs
//! with `--interface socketcan --channel vcan0`.

use std::process::Command;

use myohand_tests::{python, root, ServedHand};

#[test]
fn python_canopen_drives_the_hand_nmt_heartbeat_sdo_block_pdo_emcy_store() {
    let hand = ServedHand::start(16);
    let out = Command::new(python())
        .arg(root().join("tests/python/interop_node.py"))
        .arg(root().join("od/myohand.eds"))
        .args(["--interface", "socketcand", "--host", "127.0.0.1", "--port", &hand.port.to_string()])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; run tools/setup", python()));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python-canopen scenario failed (is canopen installed? tools/setup):\n{text}");
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}

#[test]
fn python_canopen_drives_the_hand_through_python_cans_slcan_interface() {
    // The hand behind an SLCAN adapter on a pty; python-can's slcan (over pyserial) is the
    // peer, python-canopen on top of it, the same nine checks.
    let hand = myohand_tests::SlcanHand::start(16);
    let out = Command::new(python())
        .arg(root().join("tests/python/interop_node.py"))
        .arg(root().join("od/myohand.eds"))
        .args(["--interface", "slcan", "--channel", &hand.path])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; run tools/setup", python()));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python-canopen over slcan failed (pyserial installed? tools/setup):\n{text}");
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}

#[test]
fn python_canopen_drives_the_firmware_on_the_emulated_target_through_the_bridge() {
    // Processor-in-the-loop: the firmware on QEMU's Cortex-M4F, the plant on the host in
    // lock-step, the bus through an SLCAN adapter on a pty. The same nine checks.
    let hand = myohand_tests::PilSlcanHand::start();
    let out = Command::new(python())
        .arg(root().join("tests/python/interop_node.py"))
        .arg(root().join("od/myohand.eds"))
        .args(["--interface", "slcan", "--channel", &hand.path])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; run tools/setup", python()));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(hand.stop(), None, "the target ran throughout");
    assert!(out.status.success(), "python-canopen against the target failed:\n{text}");
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}
