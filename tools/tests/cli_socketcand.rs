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

#[test]
fn monitor_on_a_terminal_is_full_screen_and_q_ends_it_with_the_terminal_restored() {
    // A real pseudo-terminal (util-linux `script`), the hand in real time: the monitor takes
    // the alternate screen, draws the hand, ends at `q` long before its 60 s, and gives the
    // terminal back (leaves the alternate screen, shows the cursor).
    use std::io::{Read, Write};
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let hand = ServedHand::start(16);
    let cmd = format!(
        "stty rows 30 cols 100; exec {} --socketcand 127.0.0.1:{} monitor --duration 60s --every 100ms",
        env!("CARGO_BIN_EXE_myohand"),
        hand.port
    );
    let mut child = Command::new("script")
        .args(["-qefc", &cmd, "/dev/null"])
        .env("TERM", "xterm-256color")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("util-linux `script` (bsdutils)");
    let mut out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = out.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let start = Instant::now();
    let mut seen = Vec::new();
    let text = |b: &[u8]| String::from_utf8_lossy(b).to_string();
    // (ratatui moves the cursor over blanks: words, not phrases, are in the stream.)
    while !text(&seen).contains("aperture") {
        assert!(start.elapsed() < Duration::from_secs(15), "no screen drawn:\n{}", text(&seen));
        if let Ok(b) = rx.recv_timeout(Duration::from_millis(100)) {
            seen.extend(b);
        }
    }
    let drawn = text(&seen);
    assert!(drawn.contains("\x1b[?1049h"), "the alternate screen is taken");
    assert!(drawn.contains("myohand node 16") && drawn.contains("aperture"), "{drawn}");
    child.stdin.as_mut().unwrap().write_all(b"q").unwrap();
    let asked = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(asked.elapsed() < Duration::from_secs(10), "`q` did not end the monitor");
        std::thread::sleep(Duration::from_millis(50));
    };
    while let Ok(b) = rx.recv_timeout(Duration::from_millis(300)) {
        seen.extend(b);
    }
    let all = text(&seen);
    assert!(status.success(), "exit {status}:\n{all}");
    assert!(start.elapsed() < Duration::from_secs(40), "ended by `q`, not by its duration");
    assert!(all.contains("\x1b[?1049l") && all.contains("\x1b[?25h"), "the terminal is given back");
}
