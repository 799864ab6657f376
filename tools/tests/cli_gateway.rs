//! `myohand --gateway HOST:PORT`: every command that works through the gateway's CiA 309-3
//! interface, against a simulated hand behind an in-process gateway; the commands that need
//! the bus say so; an unreachable gateway, a refused token and an interrupted import.

use std::process::Command;

use myohand_tests::ServedGateway;

fn myohand(gw: &ServedGateway, args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let addr = format!("127.0.0.1:{}", gw.port);
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand"));
    c.args(["--gateway", &addr]).args(args).env("MYOHAND_KEY", "0x4D594F48").env_remove("MYOHAND_GATEWAY_TOKEN");
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn info_params_get_set_store_and_scan_through_the_gateway() {
    let gw = ServedGateway::start(None, None);
    let (code, out, err) = myohand(&gw, &["info", "--json"], &[]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["identity"]["serial"], 7);

    let (code, out, err) = myohand(&gw, &["params", "grip", "--json"], &[]);
    assert_eq!(code, 0, "{err}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert!(rows.iter().any(|r| r["name"] == "grip.max-force.opposed" && r["value"] == 40.0));

    let (code, _, err) = myohand(&gw, &["set", "grip.timeout", "250ms"], &[]);
    assert_eq!(code, 0, "{err}");
    let (code, out, _) = myohand(&gw, &["get", "grip.timeout", "--json"], &[]);
    assert_eq!(code, 0);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"], 250.0);
    let (code, _, err) = myohand(&gw, &["set", "label", "left hand, fitted today"], &[]);
    assert_eq!(code, 0, "{err}");
    let (_, out, _) = myohand(&gw, &["get", "label", "--json"], &[]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"], "left hand, fitted today");
    let (code, _, err) = myohand(&gw, &["store"], &[]);
    assert_eq!(code, 0, "{err}");

    // Bad values are refused before anything is sent, as on the bus.
    let (code, _, err) = myohand(&gw, &["set", "grip.max-force.opposed", "400N"], &[]);
    assert_ne!(code, 0);
    assert!(err.contains("grip.max-force.opposed = 400N: out of range: allowed 5 to 100 N"), "{err}");

    let (code, out, err) = myohand(&gw, &["scan", "--json"], &[]);
    assert_eq!(code, 0, "{err}");
    let found: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(found.len(), 1);
    assert_eq!((found[0]["node"].as_u64(), found[0]["myohand"].as_bool()), (Some(16), Some(true)));
    // The state is the gateway's, not "unknown": its boot-up, or its first heartbeat since
    // the gateway started it (one a second).
    let state = found[0]["state"].as_str().unwrap();
    assert!(["booting", "operational"].contains(&state), "{out}");
    assert_eq!(found[0]["serial"], 7);
}

#[test]
fn grip_and_monitor_through_the_gateway() {
    let gw = ServedGateway::start(None, None);
    let (code, out, err) = myohand(&gw, &["grip", "close", "--duration", "900ms", "--json"], &[]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["aperture_mm"].as_f64().unwrap() < 5.0, "closed by SDO commands: {v}");
    let csv = std::env::temp_dir().join(format!("myohand-gw-monitor-{}.csv", std::process::id()));
    let (code, _, err) =
        myohand(&gw, &["monitor", "--duration", "500ms", "--every", "100ms", "--csv", csv.to_str().unwrap()], &[]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.lines().count() >= 4, "{text}");
    std::fs::remove_file(csv).unwrap();
}

#[test]
fn profiles_round_trip_through_the_gateway_and_an_interrupted_import_changes_nothing() {
    let dir = std::env::temp_dir().join(format!("myohand-gw-profile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("patient.toml");
    let f = file.to_str().unwrap();
    {
        let gw = ServedGateway::start(None, None);
        let (code, _, err) = myohand(&gw, &["profile", "export", f, "--comment", "patient B"], &[]);
        assert_eq!(code, 0, "{err}");
    }
    let text = std::fs::read_to_string(&file).unwrap();
    let edited = text
        .replace("\"grip.max-force.opposed\" = \"40.0 N\"", "\"grip.max-force.opposed\" = \"35.0 N\"")
        .replace("\"grip.max-force.lateral\" = \"30.0 N\"", "\"grip.max-force.lateral\" = \"20.0 N\"")
        .replace("\"grip.timeout\" = \"300 ms\"", "\"grip.timeout\" = \"500 ms\"");
    std::fs::write(&file, &edited).unwrap();

    // A hand that resets after the second write of the import: the previous values stay.
    let gw = ServedGateway::start(None, Some(3));
    let (code, _, err) = myohand(&gw, &["profile", "import", f, "--yes"], &[]);
    assert_ne!(code, 0, "an interrupted import fails");
    assert!(!err.is_empty());
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (_, out, _) = myohand(&gw, &["get", "grip.max-force.opposed", "--json"], &[]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"], 40.0, "previous value kept");
    let (_, out, _) = myohand(&gw, &["get", "grip.timeout", "--json"], &[]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"], 300.0, "previous value kept");
    drop(gw);

    let gw = ServedGateway::start(None, None);
    let (code, out, err) = myohand(&gw, &["profile", "diff", f], &[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("grip.max-force.opposed") && out.contains("35.0 N"), "{out}");
    let (code, _, err) = myohand(&gw, &["profile", "import", f, "--yes"], &[]);
    assert_eq!(code, 0, "{err}");
    let (_, out, _) = myohand(&gw, &["get", "grip.max-force.lateral", "--json"], &[]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["value"], 20.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bus_only_commands_an_unreachable_gateway_and_the_token_are_clear_errors() {
    let gw = ServedGateway::start(Some("t0ken-cli-test"), None);
    let (code, _, err) = myohand(&gw, &["info"], &[]);
    assert_ne!(code, 0);
    assert!(err.contains("102 #Authentication required") && err.contains("--token or MYOHAND_GATEWAY_TOKEN"), "{err}");
    let (code, _, err) = myohand(&gw, &["info"], &[("MYOHAND_GATEWAY_TOKEN", "wrong")]);
    assert_ne!(code, 0);
    assert!(err.contains("token"), "{err}");
    let (code, out, err) = myohand(&gw, &["info", "--json"], &[("MYOHAND_GATEWAY_TOKEN", "t0ken-cli-test")]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"serial\": 7"));

    for args in [&["test", "closing-time"][..], &["log", "record", "/tmp/x.log", "--duration", "100ms"][..]] {
        let (code, _, err) = myohand(&gw, args, &[("MYOHAND_GATEWAY_TOKEN", "t0ken-cli-test")]);
        assert_ne!(code, 0, "{args:?}");
        assert!(err.contains("needs the bus"), "{args:?}: {err}");
    }

    let o = Command::new(env!("CARGO_BIN_EXE_myohand")).args(["--gateway", "127.0.0.1:1", "info"]).output().unwrap();
    assert_ne!(o.status.code(), Some(0));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cannot reach the gateway at 127.0.0.1:1") && err.contains("myohand-gateway"), "{err}");
}

/// A minimal foreign CiA 309-3 gateway (as CANopenLinux's canopend could answer): no
/// `_nodes`, numbers in hex, one node (20) on its bus; every connection served.
fn foreign_gateway() -> u16 {
    use std::io::{BufRead, BufReader, Write};
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for s in l.incoming().flatten() {
            std::thread::spawn(move || {
                let mut w = s.try_clone().unwrap();
                for line in BufReader::new(s).lines().map_while(Result::ok) {
                    let (seq, rest) = line.split_once(' ').unwrap_or((&line, ""));
                    let words: Vec<&str> = rest.split_whitespace().collect();
                    let answer = match words.as_slice() {
                        ["set", "sdo_timeout", _] => "OK".to_string(),
                        ["20", "read", "0x1000", ..] => "0x00000191".to_string(),
                        ["20", "read", "0x1018", sub, ..] => format!("0x{:08X}", 0x100 + sub.parse::<u32>().unwrap()),
                        [_, "read", ..] => "ERROR: 103 #Time-out.".to_string(),
                        _ => "ERROR: 100 #Request not supported.".to_string(),
                    };
                    if w.write_all(format!("{seq} {answer}\r\n").as_bytes()).is_err() {
                        return;
                    }
                }
            });
        }
    });
    port
}

#[test]
fn scan_through_another_309_3_gateway_without_our_extension() {
    let port = foreign_gateway();
    let o = Command::new(env!("CARGO_BIN_EXE_myohand"))
        .args(["--gateway", &format!("127.0.0.1:{port}"), "scan", "--up-to", "30", "--json"])
        .env_remove("MYOHAND_GATEWAY_TOKEN")
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{err}");
    let found: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(found.len(), 1, "{out}");
    assert_eq!(found[0]["node"], 20);
    assert_eq!(found[0]["state"], "unknown", "no `_nodes` there: {out}");
    assert_eq!(found[0]["device_type"], 0x191);
    assert_eq!(found[0]["serial"], 0x104, "hex answers read: {out}");
}

#[test]
fn fit_reads_the_levels_through_the_gateway() {
    let gw = ServedGateway::start(None, None);
    gw.patient.contract(myohand_sim::patient::Effort { close: 0.0, open: 0.8, ramp_ms: 0 }).unwrap();
    let (code, out, err) = myohand(&gw, &["fit", "--duration", "1s"], &[]);
    assert_eq!(code, 0, "{err}");
    // By SDO through the gateway (it keeps the bus); 80 % on the open site: 20 + 560 = 580,
    // +/- 5 % of noise, less what a few seconds of fatigue take (0.8 % a second).
    let levels = myohand_tests::fit_levels(&out);
    assert!(levels.len() >= 5, "{out}");
    assert!(levels.iter().all(|&(c, o)| c < 100 && (500..=610).contains(&o)), "{levels:?}");
}
