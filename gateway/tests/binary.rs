//! The `myohand-gateway` binary itself: `--sim` serves 309-3 and HTTP; listening beyond
//! loopback without a token is refused before anything is opened; bad arguments are clear.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn gateway() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand-gateway"));
    c.env_remove("MYOHAND_GATEWAY_TOKEN").env_remove("MYOHAND_KEY").env("RUST_LOG", "myohand_gateway=info");
    c
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn beyond_loopback_without_a_token_is_refused() {
    for args in [&["--sim", "--listen", "0.0.0.0:0"][..], &["--sim", "--http", "0.0.0.0:0"][..]] {
        let o = gateway().args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("needs a token"), "{args:?}: {err}");
    }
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
    let mut child = gateway()
        .args([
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
        ])
        .args(["--seconds", "20"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    let end = Instant::now() + Duration::from_secs(10);
    while !line.contains("HTTP API") && Instant::now() < end {
        line.clear();
        err.read_line(&mut line).unwrap();
    }
    std::thread::sleep(Duration::from_millis(300));
    let mut s = std::net::TcpStream::connect(("127.0.0.1", a)).unwrap();
    s.write_all(b"[1] 16 read 0x1018 4 u32\n").unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut answer = String::new();
    r.read_line(&mut answer).unwrap();
    assert_eq!(answer, "[1] 77\r\n");
    // Booting until its first heartbeat after the start (1 s by default), then operational.
    let end = Instant::now() + Duration::from_secs(5);
    let body = loop {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", h)).unwrap();
        s.write_all(b"GET /api/nodes HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n").unwrap();
        let mut body = String::new();
        s.read_to_string(&mut body).unwrap();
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
    child.kill().unwrap();
    child.wait().unwrap();
    let _ = std::fs::remove_file(&sock);
}
