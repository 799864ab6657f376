//! Interoperability: python-canopen as the master (over python-can's socketcand interface)
//! against the simulated hand: NMT, heartbeat, SDO expedited/segmented/block, abort codes,
//! PDO configuration of the remote node, EMCY, store. Over SocketCAN the same scenario runs
//! with `--interface socketcan --channel vcan0`.

use std::process::Command;

use myohand_tests::{python, root, ServedHand};

/// python-canopen's nine checks (tests/python/interop_node.py) on `connection`; their output.
fn interop(connection: &[&str]) -> String {
    let out = Command::new(python())
        .arg(root().join("tests/python/interop_node.py"))
        .arg(root().join("od/myohand.eds"))
        .args(connection)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; run tools/setup --tests", python()));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "python-canopen failed (canopen, python-can, pyserial installed? tools/setup --tests):\n{text}"
    );
    text
}

#[test]
fn python_canopen_drives_the_hand_nmt_heartbeat_sdo_block_pdo_emcy_store() {
    let hand = ServedHand::start(16);
    let text = interop(&["--interface", "socketcand", "--host", "127.0.0.1", "--port", &hand.port.to_string()]);
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}

#[test]
fn python_canopen_drives_the_hand_through_python_cans_slcan_interface() {
    // The hand behind an SLCAN adapter on a pty; python-can's slcan (over pyserial) is the
    // peer, python-canopen on top of it, the same nine checks.
    let hand = myohand_tests::SlcanHand::start(16);
    let text = interop(&["--interface", "slcan", "--channel", &hand.path]);
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}

#[test]
fn python_canopen_drives_the_firmware_on_the_emulated_target_through_the_bridge() {
    // Processor-in-the-loop: the firmware on QEMU's Cortex-M4F, the plant on the host in
    // lock-step, the bus through an SLCAN adapter on a pty. The same nine checks.
    let hand = myohand_tests::PilSlcanHand::start();
    let text = interop(&["--interface", "slcan", "--channel", &hand.path]);
    assert_eq!(hand.stop(), None, "the target ran throughout");
    assert!(text.contains("9 passed, 0 failed"), "{text}");
}
