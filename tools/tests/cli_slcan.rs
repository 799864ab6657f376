//! `myohand --slcan PORT`: the CLI through an SLCAN adapter (here the simulated hand behind
//! one, on a pty): settings persist from one command to the next; malformed lines on the
//! link are refused by the adapter and lose nothing; a port that is not there is a clear
//! error.

use std::io::Write;

use myohand_tests::SlcanHand;

fn myohand(port: &str, args: &[&str]) -> (bool, String, String) {
    myohand_tests::run_cli(env!("CARGO_BIN_EXE_myohand"), &["--slcan", port], args)
}

#[test]
fn through_an_slcan_adapter_settings_persist_and_malformed_lines_lose_nothing() {
    let hand = SlcanHand::start(16);
    let (ok, out, err) = myohand(&hand.path, &["set", "grip.max-force.lateral", "25.5N"]);
    assert!(ok, "{out}{err}");
    // Garbage on the line: unknown commands, an 12-bit identifier, an extended frame, bytes
    // that are no text, an overlong line; each refused by the adapter, none reaches the bus.
    use std::os::unix::fs::OpenOptionsExt;
    let mut line =
        std::fs::OpenOptions::new().read(true).write(true).custom_flags(libc::O_NONBLOCK).open(&hand.path).unwrap();
    myohand_bus::slcan::raw_mode(&line, 115_200).unwrap();
    line.write_all(b"Qxx\rt8001\rT1234567800\r\x00\xff\r").unwrap();
    line.write_all(&[b'7'; 300]).unwrap();
    line.write_all(b"\r").unwrap();
    // The adapter's answers: a BEL (refused) for each of the five lines, and nothing else.
    let mut answers = vec![];
    let end = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while answers.len() < 5 && std::time::Instant::now() < end {
        let mut buf = [0u8; 64];
        match std::io::Read::read(&mut line, &mut buf) {
            Ok(n) => answers.extend_from_slice(&buf[..n]),
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(10)),
        }
    }
    assert_eq!(answers, vec![0x07; 5], "each malformed line refused once");
    drop(line);
    let (ok, out, err) = myohand(&hand.path, &["get", "grip.max-force.lateral", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["value"].as_f64(), Some(25.5), "the setting of the first command");
    let (ok, out, err) = myohand(&hand.path, &["info", "--json"]);
    assert!(ok, "{err}");
    assert!(out.contains("\"serial\": 7"), "{out}");
}

#[test]
fn an_slcan_port_that_is_not_there_is_a_clear_error() {
    let (ok, _, err) = myohand("/dev/nonexistent-slcan", &["info"]);
    assert!(!ok);
    assert!(err.contains("cannot open the SLCAN adapter /dev/nonexistent-slcan"), "{err}");
}

#[test]
fn myohand_tunes_the_firmware_on_the_emulated_target_through_the_bridge() {
    // The firmware on QEMU's Cortex-M4F behind an SLCAN adapter (myohand_sim::pil): a
    // setting written, read back by the next command, refused out of range.
    let hand = myohand_tests::PilSlcanHand::start();
    let (ok, out, err) = myohand(&hand.path, &["set", "grip.max-force.lateral", "25.5N"]);
    assert!(ok, "{out}{err}");
    let (ok, out, err) = myohand(&hand.path, &["get", "grip.max-force.lateral", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["value"].as_f64(), Some(25.5), "{out}");
    let (ok, _, err) = myohand(&hand.path, &["set", "grip.max-force.lateral", "900N"]);
    assert!(!ok, "out of range refused");
    assert!(err.contains("out of range: allowed 5 to 100 N"), "{err}");
    let (ok, out, _) = myohand(&hand.path, &["get", "grip.max-force.lateral", "--json"]);
    assert!(ok && out.contains("25.5"), "unchanged: {out}");
    assert_eq!(hand.stop(), None, "the target ran throughout");
}
