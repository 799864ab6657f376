//! The gateway's scenarios over real SocketCAN (run with vcan0 up: inside `tools/vcan-vm`
//! by `tests/vcan/run.sh`): `myohand-gateway --bus vcan0` with `myohand-sim --bus vcan0`
//! and a wrist rotator served from its EDS by python-canopen. Each check prints `ok` or
//! `FAIL`; the last line is `gateway: N passed, N failed`; the exit code is 0 when all pass.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use myohand_tests::{env_or as env, Proc};

const ASCII: &str = "127.0.0.1:60100";
const HTTP: &str = "127.0.0.1:18100";
const PROFILES: &str = "/tmp/vcan-gw-profiles";
const RECORD: &str = "/tmp/vcan-gw-bus.log";
const EVENTS: &str = "/tmp/vcan-gw-events.jsonl";

fn spawn(cmd: &str, args: &[&str], log: &str) -> Proc {
    let log = std::fs::File::create(log).expect("log file");
    let child = Command::new(cmd)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {cmd}: {e}"));
    Proc(child)
}

fn hand(serial: u32) -> Proc {
    let s = serial.to_string();
    spawn(
        &env("MYOHAND_SIM", "target/debug/myohand-sim"),
        &["--bus", "vcan0", "--serial", &s, "--seconds", "300"],
        "/tmp/vcan-gw-sim.log",
    )
}

/// The token the gateway made at its start, from this user's token file (as the CLI finds it).
fn token() -> Result<String, String> {
    let port: u16 = ASCII.rsplit_once(':').and_then(|(_, p)| p.parse().ok()).expect("a port");
    myohand_master::token_file::read(port)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("no token file for the gateway on {ASCII}"))
}

fn http(method: &str, path: &str) -> Result<(u16, String), String> {
    let mut s = TcpStream::connect(HTTP).map_err(|e| format!("HTTP {HTTP}: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(5))).map_err(|e| e.to_string())?;
    let t = token()?;
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {t}\r\nConnection: close\r\nContent-Length: 0\r\n\r\n"
    )
    .map_err(|e| e.to_string())?;
    let mut out = String::new();
    s.read_to_string(&mut out).map_err(|e| e.to_string())?;
    let status = out.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    Ok((status, out.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default()))
}

/// One 309-3 session: `auth` with the gateway's token, then `lines`; their answers.
fn ascii(lines: &[&str]) -> Result<Vec<String>, String> {
    let mut s = TcpStream::connect(ASCII).map_err(|e| format!("309-3 {ASCII}: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(5))).map_err(|e| e.to_string())?;
    let mut answers = Vec::new();
    let mut buf = Vec::new();
    let auth = format!("auth {}", token()?);
    for l in std::iter::once(auth.as_str()).chain(lines.iter().copied()) {
        writeln!(s, "{l}").map_err(|e| e.to_string())?;
        loop {
            if let Some(p) = buf.windows(2).position(|w| w == b"\r\n") {
                answers.push(String::from_utf8_lossy(&buf[..p]).to_string());
                buf.drain(..p + 2);
                break;
            }
            let mut b = [0u8; 512];
            let n = s.read(&mut b).map_err(|e| format!("reading the answer to `{l}`: {e}"))?;
            if n == 0 {
                return Err("the gateway closed the session".into());
            }
            buf.extend_from_slice(&b[..n]);
        }
    }
    match answers.remove(0) {
        ok if ok == "OK" => Ok(answers),
        refused => Err(format!("the gateway refused its own token: {refused}")),
    }
}

fn node(nodes: &str, id: u8) -> Option<serde_json::Value> {
    let v: serde_json::Value = serde_json::from_str(nodes).ok()?;
    v.as_array()?.iter().find(|n| n["node"] == id).cloned()
}

/// Polls `f` until it is `Ok` or `secs` pass (the last error is returned).
fn within(secs: u64, mut f: impl FnMut() -> Result<(), String>) -> Result<(), String> {
    let end = Instant::now() + Duration::from_secs(secs);
    loop {
        match f() {
            Ok(()) => return Ok(()),
            Err(e) if Instant::now() >= end => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

fn node_is(id: u8, state: &str, alive: bool) -> Result<(), String> {
    let (_, body) = http("GET", "/api/nodes")?;
    let n = node(&body, id).ok_or(format!("node {id} not in the table: {body}"))?;
    if n["state"] == state && n["alive"] == alive {
        Ok(())
    } else {
        Err(format!("node {id} is {n}, expected {state} alive={alive}"))
    }
}

fn expect(got: &str, want: &str) -> Result<(), String> {
    if got == want {
        Ok(())
    } else {
        Err(format!("got `{got}`, expected `{want}`"))
    }
}

fn sh(cmd: &str) -> Result<(), String> {
    let st = Command::new("sh").arg("-c").arg(cmd).status().map_err(|e| e.to_string())?;
    if st.success() {
        Ok(())
    } else {
        Err(format!("`{cmd}` failed: {st}"))
    }
}

fn main() {
    let py = myohand_tests::python();
    let tool = env("MYOHAND_TOOL", "target/debug/myohand");
    let _ = std::fs::remove_dir_all(PROFILES);
    let _ = std::fs::remove_file(RECORD);
    let _ = std::fs::remove_file(EVENTS);
    // The hands' access key (the simulated hands keep the factory one): the gateway is given
    // it, as a deployment's configuration does; it never assumes it (issue 29).
    std::env::set_var("MYOHAND_KEY", "0x4D594F48");
    let _gw = spawn(
        &env("MYOHAND_GATEWAY", "target/debug/myohand-gateway"),
        &[
            "--bus",
            "vcan0",
            "--listen",
            ASCII,
            "--http",
            HTTP,
            "--profiles",
            PROFILES,
            "--eds",
            "32=tests/data/wrist.eds",
            "--record",
            RECORD,
            "--event-log",
            EVENTS,
            "--seconds",
            "600",
        ],
        "/tmp/vcan-gw.log",
    );
    let mut h = Some(hand(1));
    let mut checks: Vec<(&str, Result<(), String>)> = Vec::new();
    let mut check = |desc: &'static str, r: Result<(), String>| {
        match &r {
            Ok(()) => println!("ok   {desc}"),
            Err(e) => println!("FAIL {desc}\n     {e}"),
        }
        checks.push((desc, r));
    };

    check("the gateway sees the hand boot on SocketCAN and starts it", within(8, || node_is(16, "operational", true)));

    check(
        "a 309-3 session over SocketCAN: read, write, read back, an abort, a timeout",
        (|| {
            let a = ascii(&[
                "[1] 16 read 0x1018 4 u32",
                "[2] 16 write 0x1017 0 u16 200",
                "[3] 16 read 0x1017 0 u16",
                "[4] 16 read 0x1018 9 u8",
                "[5] 99 read 0x1000 0 u32",
            ])?;
            expect(&a[0], "[1] 1")?;
            expect(&a[1], "[2] OK")?;
            expect(&a[2], "[3] 200")?;
            if !a[3].starts_with("[4] ERROR: 0x06090011") {
                return Err(format!("no sub: {}", a[3]));
            }
            expect(&a[4], "[5] ERROR: 103 #Time-out.")
        })(),
    );

    let wrist = Proc(
        Command::new(&py)
            .args(["tests/python/wrist_node.py", "tests/data/wrist.eds", "--node", "32", "--seconds", "120"])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create("/tmp/vcan-gw-wrist.log").expect("log"))
            .spawn()
            .expect("python wrist node"),
    );
    check(
        "a second node type from its EDS (python-canopen wrist rotator): started, SDO, PDO signals by name",
        (|| {
            within(40, || node_is(32, "operational", true))?; // python-canopen starting under TCG: up to ~20 s on a loaded host
            let a = ascii(&["[1] 32 read 0x1018 4 u32"])?;
            expect(&a[0], "[1] 901")?;
            let mut s = TcpStream::connect(HTTP).map_err(|e| e.to_string())?;
            s.set_read_timeout(Some(Duration::from_millis(500))).map_err(|e| e.to_string())?;
            write!(s, "GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {}\r\n\r\n", token()?)
                .map_err(|e| e.to_string())?;
            let mut seen = String::new();
            within(10, || {
                let mut b = [0u8; 4096];
                if let Ok(n) = s.read(&mut b) {
                    seen.push_str(&String::from_utf8_lossy(&b[..n]));
                }
                if seen.contains("\"node\":32") && seen.contains("Position actual value") {
                    Ok(())
                } else {
                    Err(format!("no decoded wrist PDO in the stream: {}", &seen[..seen.len().min(300)]))
                }
            })
        })(),
    );
    drop(wrist);

    check(
        "EMCY over SocketCAN: a too-short RPDO from cansend, logged with its meaning",
        (|| {
            sh("cansend vcan0 210#01")?;
            within(5, || {
                let (_, body) = http("GET", "/api/emcy")?;
                if body.contains("\"code\":\"0x8210\"") && body.contains("\"node\":16") {
                    Ok(())
                } else {
                    Err(format!("no EMCY 0x8210: {body}"))
                }
            })
        })(),
    );

    check(
        "heartbeat loss and return: the hand's process killed, then started again",
        (|| {
            h = None;
            within(8, || node_is(16, "pre-operational", false).or_else(|_| node_is(16, "operational", false)))?;
            h = Some(hand(1));
            within(8, || node_is(16, "operational", true))
        })(),
    );

    check(
        "a replacement hand (new serial) gets the approved profile restored, stored and verified",
        (|| {
            sh(&format!("{tool} --bus vcan0 set grip.max-force.opposed 45N > /dev/null"))?;
            sh(&format!("{tool} --bus vcan0 profile export {PROFILES}/node-16.toml > /dev/null"))?;
            h = None;
            // The gateway reads its profile directory every 0.25 s: a profile counts from the
            // node's next boot after that (the hand goes for repair meanwhile).
            std::thread::sleep(Duration::from_millis(1000));
            h = Some(hand(2));
            within(15, || {
                let a = ascii(&["[1] 16 read 0x2100 1 u16"])?;
                expect(&a[0], "[1] 450")
            })?;
            within(5, || {
                let text = std::fs::read_to_string(format!("{PROFILES}/node-16.toml")).map_err(|e| e.to_string())?;
                if text.contains("serial = 2") {
                    Ok(())
                } else {
                    Err(format!("the profile file was not moved to serial 2:\n{}", &text[..text.len().min(200)]))
                }
            })
        })(),
    );

    check(
        "myohand --gateway over SocketCAN: info, set with a unit, read back, grip by SDO, scan with the gateway's states",
        (|| {
            sh(&format!("{tool} --gateway {ASCII} info --json | grep -q '\"serial\": 2'"))?;
            sh(&format!("{tool} --gateway {ASCII} set grip.timeout 400ms > /dev/null"))?;
            sh(&format!("{tool} --gateway {ASCII} get grip.timeout --json | grep -q '\"value\": 400'"))?;
            sh(&format!("{tool} --gateway {ASCII} grip close --duration 900ms --json | grep -q '\"aperture_mm\"'"))?;
            sh(&format!("{tool} --gateway {ASCII} scan --json | grep -q '\"state\": \"operational\"'"))
        })(),
    );

    check(
        "vcan0 goes down and up: the gateway and the hand talk again",
        (|| {
            sh("ip link set vcan0 down && sleep 1 && ip link set vcan0 up")?;
            within(10, || {
                let a = ascii(&["[1] 16 read 0x1018 4 u32"])?;
                expect(&a[0], "[1] 2")
            })
        })(),
    );

    check(
        "vcan0 deleted and created again (an adapter unplugged): both reopen it",
        (|| {
            sh("ip link del vcan0 && sleep 1 && ip link add dev vcan0 type vcan && ip link set up vcan0")?;
            within(10, || {
                let a = ascii(&["[1] 16 read 0x1018 4 u32"])?;
                expect(&a[0], "[1] 2")
            })?;
            let (_, body) = http("GET", "/api/stats")?;
            let v: serde_json::Value = serde_json::from_str(&body).map_err(|e| e.to_string())?;
            if v["reconnects"].as_u64().unwrap_or(0) >= 1 {
                Ok(())
            } else {
                Err(format!("no reconnect counted: {body}"))
            }
        })(),
    );

    check(
        "the gateway's event log: JSON lines of what happened",
        (|| {
            let text = std::fs::read_to_string(EVENTS).map_err(|e| e.to_string())?;
            let events: Vec<serde_json::Value> =
                text.lines().map(serde_json::from_str).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
            let has = |kind: &str, node: u64| events.iter().any(|e| e["event"] == kind && e["node"] == node);
            for (kind, node) in [("node-up", 16), ("node-down", 16), ("rebooted", 16), ("emcy", 16), ("node-up", 32)] {
                if !has(kind, node) {
                    return Err(format!("no {kind} of node {node} in {} events", events.len()));
                }
            }
            if !events
                .iter()
                .any(|e| e["event"] == "config" && e["outcome"].as_str().is_some_and(|o| o.starts_with("restored")))
            {
                return Err("no configuration restore logged".into());
            }
            Ok(())
        })(),
    );

    check(
        "the gateway's recording is a candump log of the traffic",
        (|| {
            std::thread::sleep(Duration::from_millis(300));
            let text = std::fs::read_to_string(RECORD).map_err(|e| e.to_string())?;
            let entries = myohand_bus::candump::parse(&text).map_err(|e| e.to_string())?;
            let ids: std::collections::BTreeSet<u16> = entries.iter().map(|e| e.frame.id()).collect();
            for want in [0x710u16, 0x590, 0x610, 0x701, 0x090] {
                if !ids.contains(&want) {
                    return Err(format!("no 0x{want:03X} in the recording ({} frames)", entries.len()));
                }
            }
            Ok(())
        })(),
    );
    drop(h);

    let failed = checks.iter().filter(|(_, r)| r.is_err()).count();
    if failed > 0 {
        for f in ["/tmp/vcan-gw.log", "/tmp/vcan-gw-sim.log", "/tmp/vcan-gw-wrist.log"] {
            println!("--- {f}");
            println!(
                "{}",
                std::fs::read_to_string(f).unwrap_or_default().lines().rev().take(15).collect::<Vec<_>>().join("\n")
            );
        }
    }
    println!("gateway: {} passed, {failed} failed", checks.len() - failed);
    std::process::exit(i32::from(failed > 0));
}
