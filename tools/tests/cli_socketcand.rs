//! `myohand --socketcand` against a simulated hand served in real time: settings persist
//! from one command to the next, as on a real hand.

use myohand_tests::ServedHand;

fn myohand(port: u16, args: &[&str]) -> (bool, String, String) {
    let addr = format!("127.0.0.1:{port}");
    myohand_tests::run_cli(env!("CARGO_BIN_EXE_myohand"), &["--socketcand", &addr], args)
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

#[test]
fn monitor_on_a_terminal_is_full_screen_and_q_ends_it_with_the_terminal_restored() {
    // A real pseudo-terminal (util-linux `script`), the hand in real time: the monitor takes
    // the alternate screen, draws the hand, ends at `q` long before its 60 s, and gives the
    // terminal back (leaves the alternate screen, shows the cursor).
    use std::time::{Duration, Instant};
    let hand = ServedHand::start(16);
    let cmd = format!(
        "{} --socketcand 127.0.0.1:{} monitor --duration 60s --every 100ms",
        env!("CARGO_BIN_EXE_myohand"),
        hand.port
    );
    let start = Instant::now();
    let mut pty = myohand_tests::Pty::spawn(&cmd, &[]);
    pty.wait_for(0, &["aperture"], 15);
    let drawn = pty.text();
    assert!(drawn.contains("\x1b[?1049h"), "the alternate screen is taken");
    assert!(drawn.contains("myohand node 16") && drawn.contains("aperture"), "{drawn}");
    pty.send(b"q");
    let status = pty.wait_exit(10);
    let all = pty.text();
    assert!(status.success(), "exit {status}:\n{all}");
    assert!(start.elapsed() < Duration::from_secs(40), "ended by `q`, not by its duration");
    assert!(all.contains("\x1b[?1049l") && all.contains("\x1b[?25h"), "the terminal is given back");
}

#[test]
fn fit_shows_the_patients_contraction_live_over_socketcand() {
    let hand = ServedHand::start(16);
    hand.patient.contract(myohand_sim::patient::Effort { close: 0.8, open: 0.0, ramp_ms: 0 }).unwrap();
    let (ok, out, err) = myohand(hand.port, &["fit", "--duration", "1s"]);
    assert!(ok, "{err}");
    let levels = myohand_tests::fit_levels(&out);
    // TPDO4 every 10 ms; 80 % of MVC on the close site: 25 + 640 = 665 counts, +/- 5 % of
    // noise, less what a few seconds of fatigue take (0.8 % a second).
    assert!(levels.len() >= 50, "{} samples in 1 s:\n{out}", levels.len());
    assert!(levels.iter().all(|&(c, o)| (580..=700).contains(&c) && o < 100), "{levels:?}");
}

#[test]
fn fit_on_a_terminal_moves_a_threshold_by_key_runs_the_calibration_and_ends_at_q() {
    // The built-in simulated hand and patient, paced to real time on a terminal.
    let hand = ServedHand::start(16);
    let cmd = format!("{} --socketcand 127.0.0.1:{} fit", env!("CARGO_BIN_EXE_myohand"), hand.port);
    let mut pty = myohand_tests::Pty::spawn(&cmd, &[("MYOHAND_KEY", "0x4D594F48")]);
    pty.wait_for(0, &["myohand", "fit", "thresholds"], 15);
    // Up: the close dead zone from 80 to 85 counts, written to the hand with its limits.
    let at = pty.seen.len();
    pty.send(b"\x1b[A");
    pty.wait_for(at, &["85", "limits"], 10);
    let (ok, out, err) = myohand(hand.port, &["get", "emg.dead-zone.close", "--json"]);
    assert!(ok, "{err}");
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"].as_f64(), Some(85.0));
    // c: the calibration's first step, read out.
    let at = pty.seen.len();
    pty.send(b"c");
    pty.wait_for(at, &["calibration:", "relax", "completely"], 10);
    pty.send(b"q");
    let status = pty.wait_exit(10);
    assert!(status.success(), "exit {status}:\n{}", pty.text());
    assert!(pty.text().contains("\x1b[?1049l"), "the terminal is given back");
}

/// Issue 30, item 1: the CLI writes the unit's calibration only with the manufacturer's key.
/// The prosthetist's key is refused by the CLI itself, saying why, and the hand keeps its
/// value; the manufacturer's key writes it; a value outside the band is refused with it.
#[test]
fn a_calibration_entry_needs_the_manufacturers_key() {
    let hand = ServedHand::start(16);
    let addr = format!("127.0.0.1:{}", hand.port);
    let with_key = |key: &str, args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_myohand"))
            .args(["--socketcand", &addr])
            .args(args)
            .env("MYOHAND_KEY", key)
            .output()
            .unwrap();
        (o.status.success(), String::from_utf8_lossy(&o.stderr).to_string())
    };
    let (ok, _, err) = myohand(hand.port, &["set", "drive.gear-efficiency", "380permille"]);
    assert!(!ok && err.contains("the manufacturer's key opens it") && err.contains("nothing was written"), "{err}");
    let value = || {
        let (ok, out, err) = myohand(hand.port, &["get", "drive.gear-efficiency", "--json"]);
        assert!(ok, "{err}");
        serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"].as_f64().unwrap()
    };
    assert_eq!(value(), 345.0);
    let (ok, err) = with_key("0x4D594F4D", &["set", "drive.gear-efficiency", "500permille"]);
    assert!(!ok && err.contains("allowed 293 to 397"), "{err}");
    let (ok, err) = with_key("0x4D594F4D", &["set", "drive.gear-efficiency", "380permille"]);
    assert!(ok, "{err}");
    assert_eq!(value(), 380.0);
}
