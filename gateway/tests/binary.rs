//! The `myohand-gateway` binary itself: `--sim` serves 309-3 and HTTP; every TCP listener
//! asks for the token, and one is made (in the user's token file) when none is given; bad
//! arguments are clear.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn gateway() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand-gateway"));
    c.env_remove("MYOHAND_GATEWAY_TOKEN").env_remove("MYOHAND_KEY").env("RUST_LOG", "myohand_gateway=info");
    c
}

/// A gateway started by [`started`]: the process, the token it made (in its user's token
/// file, under a state directory of the test's own), and that directory.
struct Started {
    child: std::process::Child,
    token: String,
    token_file: std::path::PathBuf,
    _state: tempfile::TempDir,
}

/// Starts the gateway with `args` (and no token of its own) and waits for the log line with
/// `ready` in it (its listener is up); the rest of its log is drained in the background.
fn started(args: &[&str], ready: &str) -> Started {
    let state = tempfile::tempdir().unwrap();
    let mut child = gateway().args(args).env("MYOHAND_STATE_DIR", state.path()).stderr(Stdio::piped()).spawn().unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    let mut token_file = None;
    while !line.contains(ready) {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the gateway ended before \"{ready}\"");
        if let Some((_, rest)) = line.split_once("the clients' token is in ") {
            token_file = rest.split_whitespace().next().map(std::path::PathBuf::from);
        }
    }
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    let token_file = token_file.expect("the token file named before the listeners");
    let token = std::fs::read_to_string(&token_file).unwrap().trim().to_string();
    Started { child, token, token_file, _state: state }
}

/// A 309-3 session, authenticated with `token`.
fn session(port: u16, token: &str) -> (std::net::TcpStream, BufReader<std::net::TcpStream>) {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all(format!("auth {token}\n").as_bytes()).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut ok = String::new();
    r.read_line(&mut ok).unwrap();
    assert_eq!(ok, "OK\r\n");
    (s, r)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Issue 29, item 1: started as the README says, with no token, the gateway makes one (128
/// random bits, in a file only its user can read, named for its 309-3 port) and asks every
/// TCP client for it, loopback included; the next start replaces it.
#[test]
fn every_tcp_listener_asks_for_the_token_and_one_is_made_when_none_is_given() {
    use std::os::unix::fs::PermissionsExt;
    let (a, h) = (free_port(), free_port());
    let args = ["--sim", "--listen", &format!("127.0.0.1:{a}"), "--http", &format!("127.0.0.1:{h}"), "--seconds", "20"];
    let mut g = started(&args, "the fitting page on");
    assert!(g.token_file.ends_with(format!("gateway-{a}.token")), "{}", g.token_file.display());
    assert_eq!(std::fs::metadata(&g.token_file).unwrap().permissions().mode() & 0o777, 0o600);
    assert!(g.token.len() == 32 && g.token.chars().all(|c| c.is_ascii_hexdigit()), "{}", g.token);
    // Loopback, without the token: refused on both listeners.
    let mut s = std::net::TcpStream::connect(("127.0.0.1", a)).unwrap();
    s.write_all(b"[1] 16 read 0x1018 4 u32\n").unwrap();
    let mut answer = String::new();
    BufReader::new(s).read_line(&mut answer).unwrap();
    assert!(answer.starts_with("[1] ERROR: 102 #Authentication required"), "{answer}");
    let (status, _) = http_as(h, None, "GET", "/api/nodes", "");
    assert_eq!(status, 401);
    // With it: served.
    let (mut s, mut r) = session(a, &g.token);
    s.write_all(b"[2] 16 read 0x1018 4 u32\n").unwrap();
    answer.clear();
    r.read_line(&mut answer).unwrap();
    assert_eq!(answer, "[2] 1\r\n");
    assert_eq!(http_as(h, Some(&g.token), "GET", "/api/nodes", "").0, 200);
    g.child.kill().unwrap();
    g.child.wait().unwrap();
    // The next start: another token, in the same file; the old one opens nothing.
    std::thread::sleep(Duration::from_millis(200));
    let state = g._state;
    let mut child = gateway().args(args).env("MYOHAND_STATE_DIR", state.path()).stderr(Stdio::piped()).spawn().unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("the fitting page on") {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the second gateway ended");
    }
    let token = std::fs::read_to_string(&g.token_file).unwrap().trim().to_string();
    assert_ne!(token, g.token, "replaced at the next start");
    assert_eq!(http_as(h, Some(&g.token), "GET", "/api/nodes", "").0, 401, "the old token is gone");
    assert_eq!(http_as(h, Some(&token), "GET", "/api/nodes", "").0, 200);
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn bad_arguments_are_clear_errors() {
    let garbage_key = std::env::temp_dir().join(format!("myohand-gw-key-{}", std::process::id()));
    std::fs::write(&garbage_key, "not a key\n").unwrap();
    let key = garbage_key.to_str().unwrap();
    // A path that is not a socket is never removed, and a weak token never means none.
    let not_a_socket = std::env::temp_dir().join(format!("myohand-gw-notsock-{}", std::process::id()));
    std::fs::write(&not_a_socket, "a patient's notes\n").unwrap();
    let sock = not_a_socket.to_str().unwrap();
    let empty_token = std::env::temp_dir().join(format!("myohand-gw-token-{}", std::process::id()));
    std::fs::write(&empty_token, "\n").unwrap();
    let token_file = empty_token.to_str().unwrap();
    let port = format!("127.0.0.1:{}", free_port());
    let cases: [(&[&str], &str); 12] = [
        (&["--sim", "--listen", &port, "--unix", sock], "exists and is not a socket: not removed"),
        (&["--sim", "--token", ""], "the token is empty"),
        (&["--sim", "--token", "short"], "shorter than 8"),
        (&["--sim", "--token-file", token_file], "the token is empty"),
        (&["--sim", "--token-file", "/nonexistent/token"], "cannot read the token file /nonexistent/token"),
        (&["--sim", "--key-file", key], "the access key must be a number"),
        (&["--sim", "--key-file", "/nonexistent/key"], "cannot read the key file /nonexistent/key"),
        (&["--sim", "--record", "/nonexistent/dir/bus.log"], "cannot record to /nonexistent/dir/bus.log"),
        (&["--sim", "--event-log", "/nonexistent/dir/events.jsonl"], "cannot write /nonexistent/dir/events.jsonl"),
        (&["--sim", "--eds", "banana"], "NODE=FILE"),
        (&["--sim", "--eds", "300=x.eds"], "1-127"),
        (&["--sim", "--eds", "32=/nonexistent.eds"], "cannot read"),
    ];
    for (args, want) in cases {
        let o = gateway().args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
    let o = gateway().args(["--bus", "nosuchcan0"]).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot open SocketCAN nosuchcan0"));
    let o = gateway().output().unwrap();
    assert_eq!(o.status.code(), Some(2), "neither --bus nor --sim: a usage error");
    std::fs::remove_file(garbage_key).unwrap();
    assert_eq!(std::fs::read_to_string(&not_a_socket).unwrap(), "a patient's notes\n", "left as it was");
    std::fs::remove_file(not_a_socket).unwrap();
    std::fs::remove_file(empty_token).unwrap();
}

#[test]
fn the_simulated_bus_and_hand_answer_on_309_3_and_http() {
    let (a, h) = (free_port(), free_port());
    let sock = std::env::temp_dir().join(format!("myohand-gw-{}.sock", std::process::id()));
    let gid = std::fs::metadata(std::env::temp_dir()).map(|m| std::os::unix::fs::MetadataExt::gid(&m)).unwrap();
    let mut g = started(
        &[
            "--sim",
            "--sim-serial",
            "77",
            "--listen",
            &format!("127.0.0.1:{a}"),
            "--http",
            &format!("127.0.0.1:{h}"),
            "--unix",
            sock.to_str().unwrap(),
            "--unix-group",
            &gid.to_string(),
            "--seconds",
            "20",
        ],
        "HTTP API",
    );
    std::thread::sleep(Duration::from_millis(300));
    let (mut s, mut r) = session(a, &g.token);
    s.write_all(b"[1] 16 read 0x1018 4 u32\n").unwrap();
    let mut answer = String::new();
    r.read_line(&mut answer).unwrap();
    assert_eq!(answer, "[1] 77\r\n");
    // Booting until its first heartbeat after the start (1 s by default), then operational.
    let end = Instant::now() + Duration::from_secs(5);
    let body = loop {
        let (_, body) = http_as(h, Some(&g.token), "GET", "/api/nodes", "");
        if body.contains("\"state\":\"operational\"") || Instant::now() > end {
            break body;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(body.contains("\"node\":16") && body.contains("\"state\":\"operational\""), "{body}");
    // The Unix socket: a socket, mode 0660, the group asked for; it answers too.
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let m = std::fs::symlink_metadata(&sock).unwrap();
    assert!(m.file_type().is_socket());
    assert_eq!(m.mode() & 0o777, 0o660, "mode {:o}", m.mode() & 0o777);
    assert_eq!(m.gid(), gid);
    let mut u = std::os::unix::net::UnixStream::connect(&sock).unwrap();
    u.write_all(b"[2] 16 read 0x1018 4 u32\n").unwrap();
    let mut answer = String::new();
    BufReader::new(u).read_line(&mut answer).unwrap();
    assert_eq!(answer, "[2] 77\r\n");
    g.child.kill().unwrap();
    g.child.wait().unwrap();
    let _ = std::fs::remove_file(&sock);
}

/// One HTTP request to 127.0.0.1:`port` with the bearer `token`: the status and the body.
fn http_as(port: u16, token: Option<&str>, method: &str, path: &str, body: &str) -> (u16, String) {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Connection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).unwrap();
    let status = answer.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b).to_string();
    (status, body)
}

/// The close channel's level (0x2002:1) read through the gateway's HTTP API.
fn close_level(port: u16, token: &str) -> i64 {
    let (status, body) = http_as(port, Some(token), "GET", "/api/nodes/16/sdo/0x2002/1", "");
    assert_eq!(status, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    v["value"].as_i64().unwrap_or_else(|| panic!("{body}"))
}

#[test]
fn with_sim_an_endpoint_drives_the_simulated_patient_and_refuses_impossible_efforts() {
    let h = free_port();
    let mut g = started(
        &["--sim", "--listen", "127.0.0.1:0", "--http", &format!("127.0.0.1:{h}"), "--seconds", "20"],
        "HTTP API",
    );
    let token = g.token.clone();
    let http = |h: u16, method: &str, path: &str, body: &str| http_as(h, Some(&token), method, path, body);
    let until = |what: &str, ok: &dyn Fn(i64) -> bool| {
        let mut seen = vec![];
        for _ in 0..50 {
            let v = close_level(h, &token);
            if ok(v) {
                return;
            }
            seen.push(v);
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("{what}: the close channel read {seen:?}");
    };
    // The patient at rest: the close site's noise floor (25 counts, 5 % noise).
    until("at rest", &|v| (20..=30).contains(&v));

    let (status, body) = http(h, "POST", "/api/sim/patient/effort", r#"{"close": 1.5, "open": 0}"#);
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("fractions of a maximal contraction, 0 to 1"), "{body}");
    let (status, body) = http(h, "POST", "/api/sim/patient/effort", r#"{"close": 0.5, "elbow": 1}"#);
    assert!(status == 400 && body.contains("unknown field"), "{status} {body}");
    let (_, body) = http(h, "GET", "/api/sim/patient", "");
    assert!(body.contains(r#""close":0.0"#), "nothing changed: {body}");

    // 80 % of a maximal contraction: 25 + 0.8 x 800 = 665 counts, give or take 5 % of noise,
    // less what a few seconds of fatigue take (0.8 % a second).
    let (status, body) = http(h, "POST", "/api/sim/patient/effort", r#"{"close": 0.8, "open": 0, "ramp_ms": 100}"#);
    assert_eq!(status, 200, "{body}");
    until("at 80 % of MVC", &|v| (580..=700).contains(&v));
    let (status, _) = http(h, "POST", "/api/sim/patient/lift-off", r#"{"close": true, "open": false}"#);
    assert_eq!(status, 200);
    until("the electrode off the skin", &|v| v == 1023);
    let (_, body) = http(h, "GET", "/api/sim/patient", "");
    assert!(body.contains(r#""close_lifted_off":true"#), "{body}");
    g.child.kill().unwrap();
    g.child.wait().unwrap();
}

#[test]
fn the_fitting_pages_api_refuses_bad_requests_in_words_and_changes_nothing() {
    let h = free_port();
    let mut g = started(
        &["--sim", "--listen", "127.0.0.1:0", "--http", &format!("127.0.0.1:{h}"), "--seconds", "30"],
        "the fitting page on",
    );
    let token = g.token.clone();
    let http = |h: u16, method: &str, path: &str, body: &str| http_as(h, Some(&token), method, path, body);
    let force = || {
        let (_, b) = http(h, "GET", "/api/nodes/16/sdo/0x2100/1", "");
        serde_json::from_str::<serde_json::Value>(&b).unwrap()["value"].as_i64().unwrap()
    };
    let before = force();
    for (method, path, body, status, words) in [
        (
            "PUT",
            "/api/nodes/16/params/grip.max-force.opposd",
            r#"{"value": 40}"#,
            404,
            "did you mean `grip.max-force.opposed`",
        ),
        (
            "PUT",
            "/api/nodes/16/params/grip.max-force.opposed",
            r#"{"value": "40 mm"}"#,
            400,
            "grip.max-force.opposed = 40 mm",
        ),
        ("PUT", "/api/nodes/16/params/grip.max-force.opposed", r#"{"value": 150}"#, 400, "allowed 5 to 100 N"),
        ("PUT", "/api/nodes/16/params/grip.max-force.opposed", r#"{"valu": 40}"#, 400, "give `value`"),
        ("PUT", "/api/nodes/16/params/grip.max-force.opposed", "not json", 400, "not JSON"),
        ("PUT", "/api/nodes/16/params/status.force", r#"{"value": 1}"#, 400, "read-only"),
        // The unit's calibration: the gateway holds no manufacturer's key, and says so.
        (
            "PUT",
            "/api/nodes/16/params/drive.gear-efficiency",
            r#"{"value": 380}"#,
            400,
            "the unit's calibration: it needs the manufacturer's key",
        ),
        ("PUT", "/api/nodes/99/params/grip.max-force.opposed", r#"{"value": 40}"#, 404, "not a myohand"),
        ("PUT", "/api/nodes/16/profile", "[profile]\nproduct = 7", 400, "not a valid profile"),
        ("POST", "/api/nodes/16/profile/diff", "\u{0}\u{1}", 400, "not a valid profile"),
        ("POST", "/api/nodes/16/calibration/write", "{}", 409, "no calibration with a proposal"),
        ("POST", "/api/nodes/16/calibration", r#"{"positions": 5}"#, 400, "2 or 3 arm positions"),
        ("POST", "/api/nodes/16/calibration", r#"{"rest_ms": 10}"#, 400, "rest_ms is 1000..30000 ms"),
        ("POST", "/api/nodes/16/training", r#"{"site": "elbow"}"#, 400, "close or open"),
        ("POST", "/api/nodes/16/training", r#"{"target": 2}"#, 400, "a share of the span"),
        ("POST", "/api/nodes/16/tests/jump", "{}", 404, "closing-time or grip-force"),
        ("POST", "/api/nodes/16/emg", r#"{"on": "yes"}"#, 400, "true|false}"),
        ("POST", "/api/sim/object", r#"{"size_mm": 500, "stiffness_n_per_mm": 10}"#, 400, "5 to 110 mm"),
    ] {
        let (got, text) = http(h, method, path, body);
        assert_eq!(got, status, "{method} {path} {body}: {text}");
        assert!(text.contains(words), "{method} {path} {body}: {text}");
    }
    assert_eq!(force(), before, "nothing was changed");
    // The page's files need no token and say where they may load from.
    let mut s = std::net::TcpStream::connect(("127.0.0.1", h)).unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").unwrap();
    let mut page = String::new();
    s.read_to_string(&mut page).unwrap();
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    assert!(page.to_lowercase().contains("content-security-policy: default-src 'self'"), "{page}");
    g.child.kill().unwrap();
    g.child.wait().unwrap();
}

#[test]
fn through_an_slcan_adapter_the_gateway_masters_the_hand() {
    // The simulated hand behind an SLCAN adapter on a pty; the gateway opens its other end.
    let bus = myohand_bus::slcan::AdapterBus::pty().unwrap();
    let path = bus.slave_path.clone().unwrap();
    let _hand = myohand_sim::serve::Background::on_bus(myohand_sim::serve::Options::hand(16, 77), bus);
    let a = free_port();
    let mut g =
        started(&["--slcan", &path, "--listen", &format!("127.0.0.1:{a}"), "--seconds", "20"], "CiA 309-3 gateway on");
    let (mut s, mut r) = session(a, &g.token);
    s.write_all(b"[1] 16 read 0x1018 4 u32\n").unwrap();
    let mut answer = String::new();
    r.read_line(&mut answer).unwrap();
    assert_eq!(answer, "[1] 77\r\n");
    // The node table: the hand heard (its heartbeats over the adapter), started.
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        s.write_all(b"[2] _nodes\n").unwrap();
        answer.clear();
        r.read_line(&mut answer).unwrap();
        if answer.contains("16:operational") || Instant::now() > end {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(answer.contains("16:operational"), "{answer}");
    g.child.kill().unwrap();
    g.child.wait().unwrap();
}

#[test]
fn an_slcan_adapter_that_is_not_there_is_a_clear_error() {
    let o = gateway().args(["--slcan", "/dev/nonexistent-slcan", "--seconds", "1"]).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cannot open the SLCAN adapter /dev/nonexistent-slcan"), "{err}");
}
