//! The gateway's tokio shell end to end on the in-process bus in real time, with simulated
//! hands: boot and start, 309-3 sessions (and their bad requests), heartbeat loss and
//! return, EMCY, the HTTP API and its event stream, the token, a hand swapped for another
//! (its approved profile restored), a babbling node, malformed frames, 127 nodes.

use myohand_wire::nmt::{Heartbeat, NmtState};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use myohand_bus::canbus::{CanBus, Hub};
use myohand_bus::fault::{FaultControl, Faults, Faulty};
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::shell::{Gateway, GwEvent, Options};
use myohand_gateway::{cia309_server, config, http};
use myohand_sim::serve::{Background, Options as SimOptions};
use myohand_wire::CanFrame;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A simulated hand on the hub, behind a fault injector the test controls.
struct SimHand {
    _hand: Background,
    faults: FaultControl,
}

impl SimHand {
    fn start(hub: &Hub, serial: u32) -> SimHand {
        SimHand::with_id(hub, serial, 16)
    }

    fn with_id(hub: &Hub, serial: u32, node_id: u8) -> SimHand {
        SimHand::with_glitch(hub, serial, node_id, None)
    }

    /// With an NMT reset of the hand right after its `reset_after`-th SDO download.
    fn with_glitch(hub: &Hub, serial: u32, node_id: u8, reset_after: Option<u32>) -> SimHand {
        let port = Faulty::new(hub.port(), Faults::default());
        let faults = port.control();
        let opts = SimOptions { reset_after_downloads: reset_after, ..SimOptions::hand(node_id, serial) };
        SimHand { _hand: Background::on_bus(opts, port), faults }
    }
}

/// Every frame on the bus, from a port of its own: an oracle independent of the gateway.
struct Sniffer {
    frames: Arc<std::sync::Mutex<Vec<CanFrame>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Sniffer {
    fn start(hub: &Hub) -> Sniffer {
        let mut port = hub.port();
        let (frames, stop) = (Arc::new(std::sync::Mutex::new(vec![])), Arc::new(AtomicBool::new(false)));
        let (f, s) = (frames.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::SeqCst) {
                if let Ok(Some(r)) = port.recv(Duration::from_millis(20)) {
                    if let Some(frame) = r.frame() {
                        f.lock().unwrap().push(*frame);
                    }
                }
            }
        });
        Sniffer { frames, stop, thread: Some(thread) }
    }
    fn frames(&self) -> Vec<CanFrame> {
        self.frames.lock().unwrap().clone()
    }
    /// The frames once the hand's heartbeat has said operational (the gateway may see it
    /// before this port's thread has logged it).
    fn frames_once_operational(&self) -> Vec<CanFrame> {
        let end = std::time::Instant::now() + Duration::from_secs(3);
        loop {
            let f = self.frames();
            let operational = |f: &CanFrame| {
                Heartbeat::decode(f).is_some_and(|h| h.node == 16 && h.nmt_state() == Some(NmtState::Operational))
            };
            if f.iter().any(operational) || std::time::Instant::now() > end {
                return f;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Sniffer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The frames of the hand (node 16) from its last boot-up on: checks that it was never
/// operational before the NMT start, and that the start came only after the approved force
/// (0x2100:1) was written, stored (0x1010) and read back after that boot. Returns how many
/// boot-ups the hand sent.
fn started_only_after_the_restore(frames: &[CanFrame]) -> usize {
    let boot_up = |f: &CanFrame| f.id() == 0x710 && f.data() == [0x00];
    let boots = frames.iter().filter(|f| boot_up(f)).count();
    let last_boot = frames.iter().rposition(boot_up).expect("the hand booted");
    let after = &frames[last_boot..];
    let find = |what: &str, p: &dyn Fn(&CanFrame) -> bool| {
        after.iter().position(p).unwrap_or_else(|| panic!("no {what} after the last boot-up"))
    };
    use myohand_wire::sdo::SdoRequest;
    // A download (`write`) or an upload request to the hand for `index` (and `sub`, if given).
    let sdo_to = |f: &CanFrame, write: bool, index: u16, sub: Option<u8>| {
        let req = (f.id() == 0x610).then(|| SdoRequest::decode(f.data()).ok()).flatten();
        let at = match req {
            Some(SdoRequest::InitiateDownload { at, .. }) if write => at,
            Some(SdoRequest::InitiateUpload { at }) if !write => at,
            _ => return false,
        };
        at.index == index && sub.is_none_or(|s| at.sub == s)
    };
    // The start, and before it the last store, the last write of the force before that
    // store, and a read back between the store and the start.
    // The master starts the hand by its id, once it is verified (never every node at once).
    let start = find("NMT start", &|f| f.id() == 0 && f.data() == [0x01, 16]);
    let store = after[..start].iter().rposition(|f| sdo_to(f, true, 0x1010, None)).unwrap_or_else(|| {
        let shown: Vec<String> = after[..=start]
            .iter()
            .filter(|f| f.id() != 0x94)
            .map(|f| format!("{:03X}:{:02X?}", f.id(), f.data()))
            .collect();
        panic!("no store before the start: {shown:?}")
    });
    let write = after[..store].iter().rposition(|f| sdo_to(f, true, 0x2100, Some(1)));
    assert!(write.is_some(), "the approved force written before the store");
    assert!(
        after[store..start].iter().any(|f| sdo_to(f, false, 0x2100, Some(1))),
        "read back between the store and the start"
    );
    let operational = after.iter().position(|f| f.id() == 0x710 && f.data()[0] & 0x7F == 0x05);
    assert!(operational.is_some_and(|o| o > start), "operational only after the start: {operational:?} vs {start}");
    // And between an earlier boot-up and this one, nothing started it either.
    let first_boot = frames.iter().position(boot_up).unwrap();
    assert!(
        !frames[first_boot..last_boot].iter().any(|f| f.id() == 0 && f.data() == [0x01, 16]),
        "a start during an interrupted restore"
    );
    boots
}

struct Rig {
    hub: Hub,
    gw: Gateway,
    ascii: std::net::SocketAddr,
    http: std::net::SocketAddr,
    auth: Arc<Auth>,
}

/// The rig's token where a test does not name one: every TCP listener asks for one.
const RIG_TOKEN: &str = "rig-token-1234";

fn rig_auth() -> Arc<Auth> {
    Arc::new(Auth::with_token(Token::new(RIG_TOKEN).unwrap()))
}

async fn rig(token: Option<&str>) -> Rig {
    let hub = Hub::new(1_000_000);
    let h = hub.clone();
    let opts = Options { node_timeout_ms: 400, ..Options::default() };
    // The gateway's endpoint is on the bus from here, before any hand boots: the gateway's
    // task opening it later, under load, missed a boot-up.
    let first = std::sync::Mutex::new(Some(hub.async_port()));
    let gw = Gateway::spawn(opts, move || Ok(first.lock().expect("port").take().unwrap_or_else(|| h.async_port())));
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let ascii = l.local_addr().unwrap();
    let auth = std::sync::Arc::new(Auth::with_token(Token::new(token.unwrap_or(RIG_TOKEN)).unwrap()));
    tokio::spawn(cia309_server::serve_tcp(gw.clone(), l, auth.clone(), cia309_server::Limits::default()));
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http_addr = l.local_addr().unwrap();
    tokio::spawn(http::serve(l, http::router(gw.clone(), auth.clone(), vec![16])));
    Rig { hub, gw, ascii, http: http_addr, auth }
}

/// Sends lines on one 309-3 session, after `auth` with the rig's token, and returns their
/// answers.
async fn session(addr: std::net::SocketAddr, lines: &[&str]) -> Vec<String> {
    let auth = format!("auth {RIG_TOKEN}");
    let mut all = vec![auth.as_str()];
    all.extend_from_slice(lines);
    let mut answers = session_raw(addr, &all).await;
    assert_eq!(answers.remove(0), "OK", "authenticated");
    answers
}

/// Sends lines on one 309-3 session as they are and returns the answers.
async fn session_raw(addr: std::net::SocketAddr, lines: &[&str]) -> Vec<String> {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut answers = Vec::new();
    let mut buf = Vec::new();
    for l in lines {
        s.write_all(format!("{l}\n").as_bytes()).await.unwrap();
        loop {
            if let Some(p) = buf.windows(2).position(|w| w == b"\r\n") {
                answers.push(String::from_utf8_lossy(&buf[..p]).to_string());
                buf.drain(..p + 2);
                break;
            }
            let mut b = [0u8; 1024];
            let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut b)).await.unwrap().unwrap();
            assert!(n > 0, "the gateway closed the session");
            buf.extend_from_slice(&b[..n]);
        }
    }
    answers
}

/// One HTTP/1.1 request with the rig's bearer token; returns (status, body).
async fn request(addr: std::net::SocketAddr, method: &str, path: &str, headers: &str, body: &str) -> (u16, String) {
    request_raw(addr, method, path, &format!("Authorization: Bearer {RIG_TOKEN}\r\n{headers}"), body).await
}

/// One HTTP/1.1 request with only the headers given (and Content-Type, Content-Length, and
/// `Host: 127.0.0.1` unless they give one).
async fn request_raw(addr: std::net::SocketAddr, method: &str, path: &str, headers: &str, body: &str) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let host = if headers.to_ascii_lowercase().contains("host:") { "" } else { "Host: 127.0.0.1\r\n" };
    let req = format!(
        "{method} {path} HTTP/1.1\r\n{host}Connection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n{headers}\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out)).await.unwrap().unwrap();
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

/// Until the gateway has started the hand (node 16): its state change to operational.
async fn hand_started(rx: &mut tokio::sync::broadcast::Receiver<Arc<GwEvent>>) {
    wait_for(rx, 2000, |e| matches!(e, GwEvent::StateChanged { node: 16, to: "operational", .. })).await;
}

async fn wait_for(
    rx: &mut tokio::sync::broadcast::Receiver<Arc<GwEvent>>,
    ms: u64,
    f: impl Fn(&GwEvent) -> bool,
) -> GwEvent {
    let end = tokio::time::Instant::now() + Duration::from_millis(ms);
    loop {
        let left = end.saturating_duration_since(tokio::time::Instant::now());
        match tokio::time::timeout(left, rx.recv()).await {
            Ok(Ok(e)) if f(&e) => return (*e).clone(),
            Ok(Ok(_)) | Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
            Ok(Err(e)) => panic!("event stream ended: {e}"),
            Err(_) => panic!("no such event within {ms} ms"),
        }
    }
}

async fn node_state(gw: &Gateway, node: u8) -> Option<(&'static str, bool)> {
    gw.nodes().await.unwrap().into_iter().find(|r| r.node == node).map(|r| (r.state, r.alive))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_boots_is_started_and_answers_309_3_sessions() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 77);
    hand_started(&mut ev).await;
    assert_eq!(node_state(&r.gw, 16).await, Some(("operational", true)));

    // One session, one row per behaviour: the request and the one answer it must get.
    use Answer::{Exact, Prefix};
    let table: &[(&str, Answer, &str)] = &[
        ("[1] 16 read 0x1018 4 u32", Exact("[1] 77"), "the serial"),
        ("[2] 16 write 0x1017 0 u16 200", Exact("[2] OK"), "a write"),
        ("[3] 16 read 0x1017 0 u16", Exact("[3] 200"), "read back"),
        ("[4] 16 read 0x1018 9 u32", Prefix("[4] ERROR: 0x06090011"), "no such sub"),
        ("[5] 16 write 0x1017 0 u8 300", Exact("[5] ERROR: 106 #Value out of range."), "a u8 of 300"),
        ("[6] 200 read 0x1000 0 u32", Exact("[6] ERROR: 106 #Value out of range."), "node 200"),
        ("[7] 16 fly away", Exact("[7] ERROR: 100 #Request not supported."), "no such command"),
        ("[8] 16 read 0x1017 0", Exact("[8] ERROR: 101 #Syntax error."), "no type"),
        ("[9] 42 read 0x1000 0 u32", Exact("[9] ERROR: 103 #Time-out."), "nobody at node 42"),
        ("[10] set sdo_timeout 100", Exact("[10] OK"), "the timeout set"),
        ("[11] 42 read 0x1000 0 u32", Exact("[11] ERROR: 103 #Time-out."), "and kept"),
        ("[12] 16 write 0x2100 1 u16 450", Prefix("[12] ERROR: 0x08000020"), "locked without the key"),
        ("help", Answer::Contains(&["read INDEX SUB TYPE", "_nodes"]), "the help"),
        ("[14] _nodes", Exact("[14] 16:operational"), "the nodes heard and their states"),
        ("[15] _nodes 16", Exact("[15] ERROR: 101 #Syntax error."), "_nodes takes nothing"),
    ];
    let requests: Vec<&str> = table.iter().map(|(req, _, _)| *req).collect();
    let a = session(r.ascii, &requests).await;
    assert_eq!(a.len(), table.len(), "one answer per line: {a:?}");
    let wrong: Vec<String> = table
        .iter()
        .zip(&a)
        .filter(|((_, want, _), got)| !want.matches(got))
        .map(|((req, want, why), got)| format!("{why}: `{req}` answered `{got}`, wanted {want:?}"))
        .collect();
    assert!(wrong.is_empty(), "{wrong:#?}");

    // Every line gets exactly one answer, as CANopenNode's gateway gives them: an oversized
    // one its error with the sequence number it started with (and the session goes on), a
    // blank or comment line an empty one; text is quoted, a quote inside doubled.
    let long = format!("[1] 16 read {}", "0".repeat(2000));
    let unlock = format!("[9] 16 write 0x2F00 1 u32 {}", myohand_od::table::FACTORY_KEY);
    let a = session(
        r.ascii,
        &[
            &long,
            &unlock,
            "[2] 16 read 0x1017 0 u16",
            "",
            "   ",
            "# a comment",
            "[3] 16 write 0x2F01 0 vs \"fit \"\"B\"\"\"",
            "[4] 16 read 0x2F01 0 vs",
            "[5] 16 read 0x1008 0 vs",
        ],
    )
    .await;
    assert_eq!(&a[..6], ["[1] ERROR: 101 #Syntax error.", "[9] OK", "[2] 200", "", "", ""]);
    assert_eq!(a[6], "[3] OK");
    assert_eq!(a[7], "[4] \"fit \"\"B\"\"\"", "the text read back as written");
    assert!(a[8].starts_with("[5] \"") && a[8].ends_with('"'), "the device name quoted: {}", a[8]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_loss_and_return_and_emcy_are_events() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let hand = SimHand::start(&r.hub, 1);
    hand_started(&mut ev).await;
    r.gw.download(16, 0x1017, 0, 100u16.to_le_bytes().to_vec()).await.unwrap();

    hand.faults.set_bus_off(true);
    wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::NodeDown { node: 16 })).await;
    assert_eq!(node_state(&r.gw, 16).await.map(|s| s.1), Some(false));
    // Long enough off the bus for the hand to miss its master too (it watches 500 ms).
    tokio::time::sleep(Duration::from_millis(600)).await;
    hand.faults.set_bus_off(false);
    wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::NodeUp { node: 16 })).await;
    // Having lost its master meanwhile, the hand went pre-operational (its error behaviour):
    // restarting it is the application's decision, taken here.
    assert_eq!(node_state(&r.gw, 16).await, Some(("pre-operational", true)));
    r.gw.nmt(0x01, 16).await.unwrap();
    hand_started(&mut ev).await;

    // A too-short RPDO: the hand answers with EMCY 0x8210, the gateway logs and streams it.
    r.gw.send_raw(CanFrame::new(0x210, &[1]).unwrap()).await.unwrap();
    let e = wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::Emcy(_))).await;
    let GwEvent::Emcy(row) = e else { unreachable!() };
    assert_eq!((row.node, row.code.as_str()), (16, "0x8210"));
    assert!(row.meaning.contains("PDO"), "{}", row.meaning);
    assert_eq!(r.gw.emcy_log().await.unwrap().last().unwrap().code, "0x8210");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_http_api_reads_writes_streams_and_refuses_bad_requests() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 5);
    hand_started(&mut ev).await;

    let (st, body) = request(r.http, "GET", "/api/nodes", "", "").await;
    assert_eq!(st, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v[0]["node"], 16);
    assert_eq!(v[0]["state"], "operational");

    let (st, body) = request(r.http, "GET", "/api/nodes/16/sdo/0x2100/1", "", "").await;
    assert_eq!(st, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!((v["name"].as_str(), v["unit"].as_str()), (Some("grip.max-force.opposed"), Some("N")));

    let (st, _) = request(r.http, "PUT", "/api/nodes/16/sdo/0x1017/0", "", r#"{"type":"u16","value":250}"#).await;
    assert_eq!(st, 200);
    let (_, body) = request(r.http, "GET", "/api/nodes/16/sdo/0x1017/0", "", "").await;
    assert!(body.contains("\"value\":250"), "{body}");

    // By block transfer: the device name.
    let (st, body) = request(r.http, "GET", "/api/nodes/16/sdo/0x1008/0?block=1", "", "").await;
    assert_eq!(st, 200, "{body}");
    assert!(body.contains("\"value\":\"myohand\""), "{body}");

    for (method, path, body, status) in [
        ("PUT", "/api/nodes/16/sdo/0x1017/0", r#"{"type":"u16","value":70000}"#, 400),
        ("PUT", "/api/nodes/16/sdo/0x1017/0", r#"{"type":"u17","value":1}"#, 400),
        ("PUT", "/api/nodes/16/sdo/0x1017/0", r#"{"raw":"zz"}"#, 400),
        // Four bytes, cut in twos inside the two-byte character by a hand-written parser.
        ("PUT", "/api/nodes/16/sdo/0x1017/0", r#"{"raw":"aéa"}"#, 400),
        ("PUT", "/api/nodes/16/sdo/0x1017/0", r#"{"raw":"f40"}"#, 400),
        ("PUT", "/api/nodes/16/sdo/0x1017/0", "not json", 400),
        ("GET", "/api/nodes/200/sdo/0x1017/0", "", 400),
        ("GET", "/api/nodes/16/sdo/0x99999/0", "", 400),
        ("GET", "/api/nodes/16/sdo/0x1018/9", "", 502),
        ("GET", "/api/nodes/42/sdo/0x1000/0", "", 504),
        ("POST", "/api/nodes/16/nmt/explode", "", 400),
    ] {
        let (st, b) = request(r.http, method, path, "", body).await;
        assert_eq!(st, status, "{method} {path} {body}: {b}");
    }
    let (_, b) = request(r.http, "GET", "/api/nodes/16/sdo/0x1018/9", "", "").await;
    assert!(b.contains("0x06090011"), "{b}");

    // The event stream: PDOs of the operational hand as named signals with units.
    let mut s = tokio::net::TcpStream::connect(r.http).await.unwrap();
    s.write_all(
        format!("GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {RIG_TOKEN}\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut seen = String::new();
    let end = tokio::time::Instant::now() + Duration::from_secs(3);
    while !seen.contains("\"event\":\"pdo\"") && tokio::time::Instant::now() < end {
        let mut b = [0u8; 4096];
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(500), s.read(&mut b)).await {
            seen.push_str(&String::from_utf8_lossy(&b[..n]));
        }
    }
    assert!(seen.contains("text/event-stream"), "{seen}");
    assert!(seen.contains("\"event\":\"pdo\"") && seen.contains("status."), "{}", &seen[..seen.len().min(500)]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_requests_without_it_are_refused() {
    let r = rig(Some("s3cret-token")).await;
    let (st, _) = request_raw(r.http, "GET", "/api/nodes", "", "").await;
    assert_eq!(st, 401);
    let (st, _) = request_raw(r.http, "GET", "/api/nodes", "Authorization: Bearer nope\r\n", "").await;
    assert_eq!(st, 401);
    let (st, _) = request_raw(r.http, "GET", "/api/nodes", "Authorization: Bearer s3cret-token\r\n", "").await;
    assert_eq!(st, 200, "a success clears the failures");
    let a = session_raw(
        r.ascii,
        &["[1] 16 read 0x1017 0 u16", "[2] auth wrong", "[3] auth s3cret-token", "[4] set sdo_timeout 50"],
    )
    .await;
    assert!(a[0].starts_with("[1] ERROR: 102 #Authentication required"), "{}", a[0]);
    assert_eq!(a[1], "[2] ERROR: 102 #Authentication failed.");
    assert_eq!(a[2], "[3] OK");
    assert_eq!(a[3], "[4] OK");

    // The event stream: never the token in the URL; a ticket, once.
    let bearer = "Authorization: Bearer s3cret-token\r\n";
    let (st, _) = request_raw(r.http, "GET", "/api/events?token=s3cret-token", "", "").await;
    assert_eq!(st, 401, "a token in the URL is not taken");
    let (st, b) = request_raw(r.http, "POST", "/api/tickets", bearer, "").await;
    assert_eq!(st, 200, "{b}");
    let ticket = serde_json::from_str::<serde_json::Value>(&b).unwrap()["ticket"].as_str().unwrap().to_string();
    let mut s = tokio::net::TcpStream::connect(r.http).await.unwrap();
    s.write_all(format!("GET /api/events?ticket={ticket} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut head = [0u8; 512];
    let n = tokio::time::timeout(Duration::from_secs(3), s.read(&mut head)).await.unwrap().unwrap();
    let head = String::from_utf8_lossy(&head[..n]);
    assert!(head.starts_with("HTTP/1.1 200") && head.contains("text/event-stream"), "{head}");
    drop(s);
    let (st, _) = request_raw(r.http, "GET", &format!("/api/events?ticket={ticket}"), "", "").await;
    assert_eq!(st, 401, "a ticket opens the stream once");
    let (st, b) = request_raw(r.http, "POST", "/api/tickets", "", "").await;
    assert_eq!(st, 403, "a ticket needs the token (no credential and no Origin: not even tried): {b}");
    assert!(b.contains("needs its Origin, or the bearer token"), "{b}");

    // Failed attempts from one address: after five, it waits, whichever server it tries
    // (the right token too), and is told for how long. (So far one: the used ticket; a
    // request with no credential at all is refused but not counted.)
    for _ in 0..4 {
        let (st, _) = request_raw(r.http, "GET", "/api/nodes", "Authorization: Bearer guess\r\n", "").await;
        assert_eq!(st, 401);
    }
    let (st, b) = request_raw(r.http, "GET", "/api/nodes", bearer, "").await;
    assert_eq!(st, 429, "{b}");
    assert!(b.contains("try again in 1 s"), "{b}");
    let a = session_raw(r.ascii, &["[5] auth s3cret-token"]).await;
    assert!(a[0].starts_with("[5] ERROR: 102 #Too many failed attempts"), "{}", a[0]);
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let a = session_raw(r.ascii, &["[6] auth s3cret-token"]).await;
    assert_eq!(a[0], "[6] OK", "after the wait");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replacement_hand_gets_the_approved_profile_restored_stored_and_verified() {
    replacement_hand_restored("toml").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_approved_configuration_can_be_a_dcf() {
    replacement_hand_restored("dcf").await;
}

/// The fitted hand (serial 1, node 16) gets a force of 45 N, exported as its approved
/// profile in `dir` (`format`: toml or dcf); then it goes for repair (dropped).
async fn approve_a_fitted_hand(r: &Rig, dir: &std::path::Path, format: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut ev = r.gw.subscribe();
    let first = SimHand::start(&r.hub, 1);
    hand_started(&mut ev).await;
    let gw = r.gw.clone();
    let path = dir.join(format!("node-16.{format}"));
    let p2 = path.clone();
    tokio::task::spawn_blocking(move || {
        use myohand_master::od_client::Sdo;
        let mut sdo = myohand_gateway::shell::BlockingSdo { gw, node: 16 };
        sdo.unlock(myohand_od::table::FACTORY_KEY).unwrap();
        sdo.write(&myohand_od::by_name("grip.max-force.opposed").unwrap(), 450).unwrap();
        let p = myohand_master::profile::read(&mut sdo, "patient A").unwrap();
        myohand_master::profile::save(&p2, &p, 16, "approved").unwrap();
    })
    .await
    .unwrap();
    assert_eq!(config::profile_path(dir, 16), path);
    drop(first);
    path
}

fn profiles_dir(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("myohand-gw-{name}-{}", std::process::id()))
}

async fn force_n(gw: &Gateway) -> f64 {
    let force = gw.upload(16, 0x2100, 1).await.unwrap();
    u16::from_le_bytes([force[0], force[1]]) as f64 / 10.0
}

/// A hand swap under an approved profile: the fitted hand's profile approved in a fresh
/// directory (`format`), the manager started with `key`, a sniffer on the bus, then the
/// replacement (serial 2; reset after its `glitch`-th SDO download) fitted.
struct Swap {
    r: Rig,
    dir: std::path::PathBuf,
    path: std::path::PathBuf,
    ev: tokio::sync::broadcast::Receiver<Arc<GwEvent>>,
    sniffer: Sniffer,
    _hand: SimHand,
}

async fn swap(name: &str, format: &str, key: u32, glitch: Option<u32>) -> Swap {
    let dir = profiles_dir(name);
    let r = rig(None).await;
    let path = approve_a_fitted_hand(&r, &dir, format).await;
    let ev = r.gw.subscribe();
    config::spawn(r.gw.clone(), dir.clone(), Some(key)).await.unwrap();
    let sniffer = Sniffer::start(&r.hub);
    let hand = SimHand::with_glitch(&r.hub, 2, 16, glitch);
    Swap { r, dir, path, ev, sniffer, _hand: hand }
}

impl Drop for Swap {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

async fn replacement_hand_restored(format: &str) {
    // A replacement (serial 2, factory settings) is fitted.
    let Swap { r, dir, path, ev, sniffer, .. } =
        &mut swap(&format!("profiles-{format}"), format, myohand_od::table::FACTORY_KEY, None).await;
    let e = wait_for(ev, 10_000, |e| matches!(e, GwEvent::Config { node: 16, .. })).await;
    let GwEvent::Config { outcome, .. } = e else { unreachable!() };
    assert!(outcome.starts_with("restored: replacement node (serial 2"), "{outcome}");
    hand_started(ev).await;
    started_only_after_the_restore(&sniffer.frames_once_operational());
    assert_eq!(node_state(&r.gw, 16).await, Some(("operational", true)));
    assert_eq!(force_n(&r.gw).await, 45.0, "the approved force is back");
    let p = myohand_master::profile::load(path).unwrap();
    assert_eq!(p.profile.serial, 2, "the file follows the new hand");
    assert_eq!(p.profile.comment, "patient A");
    assert!(std::fs::read_dir(dir).unwrap().all(|f| !f.unwrap().file_name().to_string_lossy().contains(".tmp")));
}

/// The replacement resets right after the restore's second SDO download (the key, then the
/// force: written, not stored): the check of that boot is void, the new boot is restored
/// again, and only then started.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reboot_in_the_middle_of_a_restore_is_restored_again_before_the_start() {
    let Swap { r, ev, sniffer, .. } = &mut swap("glitch", "toml", myohand_od::table::FACTORY_KEY, Some(2)).await;
    wait_for(ev, 15_000, |e| matches!(e, GwEvent::Config { node: 16, outcome } if outcome.starts_with("restored")))
        .await;
    hand_started(ev).await;
    let boots = started_only_after_the_restore(&sniffer.frames_once_operational());
    assert_eq!(boots, 2, "the glitch rebooted the hand once, during the restore");
    assert_eq!(force_n(&r.gw).await, 45.0);
}

/// The gateway holds a wrong access key: the replacement refuses the restore. It stays in
/// pre-operational, `_nodes` and /api/nodes say why, a start is refused, and an operator's
/// override starts it (logged, an event).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_that_refuses_the_restore_stays_held_and_says_why_until_an_override() {
    let Swap { r, ev, sniffer, .. } = &mut swap("refused", "toml", 0x1234_5678, None).await;
    let e = wait_for(ev, 10_000, |e| matches!(e, GwEvent::Config { node: 16, .. })).await;
    let GwEvent::Config { outcome, .. } = e else { unreachable!() };
    assert!(outcome.starts_with("failed"), "{outcome}");
    tokio::time::sleep(Duration::from_millis(1300)).await; // a heartbeat period and more
    let frames = sniffer.frames();
    let boot = frames.iter().rposition(|f| f.id() == 0x710 && f.data() == [0x00]).expect("booted");
    assert!(!frames[boot..].iter().any(|f| f.id() == 0 && f.data()[0] == 0x01), "never started");
    let states: Vec<u8> = frames[boot + 1..].iter().filter(|f| f.id() == 0x710).map(|f| f.data()[0] & 0x7F).collect();
    assert!(!states.is_empty() && states.iter().all(|&s| s == 0x7F), "pre-operational throughout: {states:?}");
    let a = session(r.ascii, &["[1] _nodes", "[2] 16 start", "[3] 0 start"]).await;
    assert!(a[0].contains("16:held(failed)"), "{}", a[0]);
    assert!(a[1].starts_with("[2] ERROR: 102 #node 16 is held") && a[1].contains("failed"), "{}", a[1]);
    assert!(a[2].starts_with("[3] ERROR: 102"), "a broadcast start is refused too: {}", a[2]);
    let (st, b) = request(r.http, "GET", "/api/nodes", "", "").await;
    assert!(st == 200 && b.contains("\"held\":\"its approved configuration failed"), "{b}");
    let (st, _) = request(r.http, "POST", "/api/nodes/16/nmt/start", "", "").await;
    assert_eq!(st, 409);
    for bad in ["/api/nodes/0/override", "/api/nodes/300/override", "/api/nodes/x/override"] {
        let (st, b) = request(r.http, "POST", bad, "", "").await;
        assert!(st == 400 && b.contains("is not 1-127"), "{bad}: {st} {b}");
    }
    let (st, b) = request(r.http, "POST", "/api/nodes/17/override", "", "").await;
    assert!(st == 409 && b.contains("not held"), "a node not held: {st} {b}");
    assert_eq!(force_n(&r.gw).await, 40.0, "nothing restored: the factory force");
    // The operator decides to run it as it is.
    let a = session(r.ascii, &["[4] 16 _override", "[5] 16 _override"]).await;
    assert_eq!(a[0], "[4] OK");
    assert!(a[1].starts_with("[5] ERROR: 102 #node 16 is not held"), "{}", a[1]);
    wait_for(ev, 2000, |e| matches!(e, GwEvent::Override { node: 16, .. })).await;
    hand_started(ev).await;
}

/// 6,000 EMCYs of another node (2,500 a second) flood the event stream while the
/// replacement boots, past the stream's 4,096, and a subscriber never
/// reads: the check does not ride on that stream, the hand is restored before it starts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_boot_under_an_event_flood_is_still_verified_before_the_start() {
    let dir = profiles_dir("flood");
    let r = rig(None).await;
    approve_a_fitted_hand(&r, &dir, "toml").await;
    let _lagging = r.gw.subscribe();
    config::spawn(r.gw.clone(), dir.clone(), Some(myohand_od::table::FACTORY_KEY)).await.unwrap();
    let sniffer = Sniffer::start(&r.hub);
    let mut flood_port = r.hub.port();
    let flood = std::thread::spawn(move || {
        let t0 = std::time::Instant::now();
        for i in 0..6_000u32 {
            let b = i.to_le_bytes();
            let f = CanFrame::new(0x80 + 20, &[0x00, 0x10, 0x01, b[0], b[1], 0, 0, 0]).unwrap();
            while flood_port.send(&f).is_err() {
                std::thread::yield_now();
            }
            let due = t0 + Duration::from_micros(400 * i as u64);
            std::thread::sleep(due.saturating_duration_since(std::time::Instant::now()));
        }
    });
    let _second = SimHand::start(&r.hub, 2);
    let end = tokio::time::Instant::now() + Duration::from_secs(15);
    loop {
        let row = r.gw.nodes().await.unwrap().into_iter().find(|n| n.node == 16);
        if row.as_ref().is_some_and(|n| n.state == "operational" && n.held.is_none() && n.boots >= 1) {
            break;
        }
        assert!(tokio::time::Instant::now() < end, "not started within 15 s: {row:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    flood.join().unwrap();
    started_only_after_the_restore(&sniffer.frames_once_operational());
    assert_eq!(force_n(&r.gw).await, 45.0);
    let stats = r.gw.stats().await.unwrap();
    assert!(stats.core.emcys >= 4096, "the flood went through the gateway: {stats:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn babbling_malformed_and_127_nodes_do_not_stop_the_gateway() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 1);
    hand_started(&mut ev).await;
    // 110 more nodes' heartbeats (so 111 + 16 others below), malformed frames on service ids.
    let hub = r.hub.clone();
    tokio::task::spawn_blocking(move || {
        let mut p = hub.port();
        for round in 0..3 {
            for n in 1..=127u16 {
                if n != 16 && n != 1 {
                    p.send(&CanFrame::new(0x700 + n, &[if round == 0 { 0 } else { 0x7F }]).unwrap()).unwrap();
                }
            }
            for id in [0x081u16, 0x590, 0x701, 0x7FF, 0x000] {
                p.send(&CanFrame::new(id, &[0xFF; 3]).unwrap()).unwrap();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // A babbling node: 1 s of back-to-back frames.
        let end = std::time::Instant::now() + Duration::from_secs(1);
        while std::time::Instant::now() < end {
            let _ = p.send(&CanFrame::new(0x0F0, &[0xAA; 8]).unwrap());
        }
    })
    .await
    .unwrap();
    let nodes = r.gw.nodes().await.unwrap();
    assert_eq!(nodes.len(), 126, "every node but the master itself");
    let st = r.gw.stats().await.unwrap();
    assert!(st.core.malformed >= 6, "{st:?}");
    // Still serving.
    let a = session(r.ascii, &["[1] 16 read 0x1018 4 u32"]).await;
    assert_eq!(a[0], "[1] 1");
}

/// What a raw connection gets for `bytes`, until the server closes it (or 3 s).
async fn raw(addr: std::net::SocketAddr, bytes: &[u8]) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(bytes).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(3), s.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).to_string()
}

/// The 309-3 doors, as curl or a script would try them: every TCP session authenticates
/// first, loopback included; before that a command is told so and anything else ends the
/// session; an HTTP request (a web page's cross-protocol POST) ends it at its first line, so
/// that the lines of its body, even with the right token, never run; and so does an HTTP
/// line on the Unix socket. The oracle: the hand's limit, read over another session.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_309_3_doors_take_only_authenticated_309_3_sessions() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 3);
    hand_started(&mut ev).await;
    let limit = || async { session(r.ascii, &["[1] 16 read 0x2100 1 u16"]).await.remove(0) };
    assert_eq!(limit().await, "[1] 400");
    let key = myohand_od::table::FACTORY_KEY;
    let attack = format!("auth {RIG_TOKEN}\n16 write 0x2F00 1 u32 {key}\n16 write 0x2100 1 u16 990\n16 stop\n");

    // Without `auth`: a command is told to authenticate and the session goes on; a line that
    // is no command ends it.
    let out = raw(r.ascii, b"[1] 16 read 0x2100 1 u16\n[2] nonsense here\n[3] 16 stop\n").await;
    assert_eq!(
        out,
        "[1] ERROR: 102 #Authentication required: send `auth TOKEN` first.\r\n\
         [2] ERROR: 102 #Not a 309-3 command, and not authenticated: the session is closed.\r\n"
    );
    // An HTTP request whose body carries the right token and the lines: closed at the first
    // line; nothing of the body answered or run.
    let post = format!(
        "POST / HTTP/1.1\r\nHost: 127.0.0.1:60000\r\nContent-Type: text/plain\r\nContent-Length: {}\r\n\r\n{attack}",
        attack.len()
    );
    let out = raw(r.ascii, post.as_bytes()).await;
    assert_eq!(out, "ERROR: 102 #This is a CiA 309-3 gateway, not HTTP: the session is closed.\r\n");
    // Authenticated, a header line still ends it (a request smuggled after a valid line).
    let out = raw(r.ascii, format!("auth {RIG_TOKEN}\nHost: 127.0.0.1\n{attack}").as_bytes()).await;
    assert_eq!(out, "OK\r\nERROR: 102 #This is a CiA 309-3 gateway, not HTTP: the session is closed.\r\n");
    // A line longer than the limit before `auth`: not a command, the end.
    let long = format!("[4] {}\n{attack}", "x".repeat(myohand_master::cia309::MAX_LINE + 10));
    assert!(raw(r.ascii, long.as_bytes()).await.ends_with("the session is closed.\r\n"));
    // The Unix socket's session starts authenticated (its mode and group guard it), and an
    // HTTP line ends it too.
    let path = std::env::temp_dir().join(format!("myohand-gw-doors-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let l = tokio::net::UnixListener::bind(&path).unwrap();
    tokio::spawn(cia309_server::serve_unix(r.gw.clone(), l, cia309_server::Limits::default()));
    let mut u = tokio::net::UnixStream::connect(&path).await.unwrap();
    u.write_all(format!("[5] 16 read 0x2100 1 u16\nGET / HTTP/1.1\n{attack}").as_bytes()).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(3), u.read_to_end(&mut out)).await;
    assert_eq!(
        String::from_utf8_lossy(&out),
        "[5] 400\r\nERROR: 102 #This is a CiA 309-3 gateway, not HTTP: the session is closed.\r\n"
    );
    let _ = std::fs::remove_file(&path);
    // Nothing was written, and the hand runs.
    assert_eq!(limit().await, "[1] 400", "the limit is as it was");
    assert_eq!(node_state(&r.gw, 16).await, Some(("operational", true)));
}

/// The HTTP doors, as curl would try them: a foreign `Host` gets 421 and nothing of the API;
/// a state change from another origin is refused even with the token; one without `Origin`
/// needs the bearer token; the browser's session (the one-time link's cookie, `HttpOnly`
/// and `SameSite=Strict`) needs the page's origin and its header or a JSON body; the link
/// works once; signing out ends the session.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_http_doors_take_only_the_gateways_own_origin() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 3);
    hand_started(&mut ev).await;
    let own = "Origin: http://127.0.0.1\r\n";
    let stop = "/api/nodes/16/nmt/preop";
    // DNS rebinding: the attacker's name, even with the token.
    let (st, b) = request(r.http, "GET", "/api/nodes", "Host: evil.example:8080\r\n", "").await;
    assert_eq!((st, b.contains("\"node\"")), (421, false), "{b}");
    let (st, b) = request_raw(r.http, "GET", "/", "Host: evil.example\r\n", "").await;
    assert_eq!((st, b.contains("myohand fitting")), (421, false), "not even the page: {b}");
    let (st, _) = request(r.http, "GET", "/api/nodes", "Host: 127.0.0.1\r\nHost: evil.example\r\n", "").await;
    assert_eq!(st, 421, "two Hosts");
    // Another origin: refused whatever the credential.
    for origin in ["Origin: http://127.0.0.1:9999\r\n", "Origin: null\r\n", "Referer: http://evil.example/x\r\n"] {
        let (st, b) = request(r.http, "POST", stop, origin, "").await;
        assert_eq!(st, 403, "{origin}: {b}");
    }
    assert_eq!(node_state(&r.gw, 16).await, Some(("operational", true)), "nothing was done");
    // Without Origin or Referer: a script with the bearer token (curl), not a browser.
    let (st, b) = request_raw(r.http, "POST", stop, "", "").await;
    assert_eq!(st, 403, "no credential, no origin: {b}");
    let (st, b) = request(r.http, "POST", "/api/nodes/16/nmt/start", "", "").await;
    assert_eq!(st, 200, "the bearer token without an Origin: {b}");

    // The browser's one-time link: a cookie for the whole page, once.
    let link = r.auth.issue_login_link(std::time::Instant::now()).unwrap();
    let answer = raw(
        r.http,
        format!("GET /login?once={link} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .await;
    assert!(answer.starts_with("HTTP/1.1 303"), "{answer}");
    let cookie_line = answer.lines().find(|l| l.to_ascii_lowercase().starts_with("set-cookie:")).expect("a cookie");
    for part in ["myohand_session=", "HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(cookie_line.contains(part), "{cookie_line}");
    }
    assert!(answer.lines().any(|l| l.eq_ignore_ascii_case("location: /")), "on to the page: {answer}");
    let (st, _) = request_raw(r.http, "GET", &format!("/login?once={link}"), "", "").await;
    assert_eq!(st, 401, "the link works once");
    let session = cookie_line.split_once("myohand_session=").unwrap().1.split(';').next().unwrap().to_string();
    let cookie = format!("Cookie: myohand_session={session}\r\n");
    let (st, b) = request_raw(r.http, "GET", "/api/nodes", &cookie, "").await;
    assert_eq!(st, 200, "the session reads: {b}");
    // A state change by cookie: the page's origin, and its header or a JSON body.
    let form = format!("{cookie}{own}Content-Type: text/plain\r\n");
    let mut s = tokio::net::TcpStream::connect(r.http).await.unwrap();
    s.write_all(
        format!("POST {stop} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n{form}Content-Length: 0\r\n\r\n")
            .as_bytes(),
    )
    .await
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    assert!(out.starts_with("HTTP/1.1 403"), "a form-like request by cookie: {out}");
    let (st, b) = request_raw(
        r.http,
        "POST",
        stop,
        &format!("{cookie}Origin: http://127.0.0.1:9999\r\nX-Myohand-Request: 1\r\n"),
        "",
    )
    .await;
    assert_eq!(st, 403, "the header from another origin: {b}");
    assert_eq!(node_state(&r.gw, 16).await, Some(("operational", true)), "nothing was done");
    let (st, b) = request_raw(r.http, "POST", stop, &format!("{cookie}{own}X-Myohand-Request: 1\r\n"), "").await;
    assert_eq!(st, 200, "the page itself: {b}");
    wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::StateChanged { node: 16, to: "pre-operational", .. })).await;
    // Signed out, the cookie opens nothing.
    let (st, _) = request_raw(r.http, "POST", "/logout", &format!("{cookie}{own}X-Myohand-Request: 1\r\n"), "").await;
    assert_eq!(st, 200);
    let (st, _) = request_raw(r.http, "GET", "/api/nodes", &cookie, "").await;
    assert_eq!(st, 401, "signed out");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_unix_socket_session_and_a_client_that_never_reads_do_not_hold_up_others() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::start(&r.hub, 3);
    hand_started(&mut ev).await;
    let path = std::env::temp_dir().join(format!("myohand-gw-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let l = tokio::net::UnixListener::bind(&path).unwrap();
    tokio::spawn(cia309_server::serve_unix(r.gw.clone(), l, cia309_server::Limits::default()));
    let mut s = tokio::net::UnixStream::connect(&path).await.unwrap();
    s.write_all(b"[1] 16 read 0x1018 4 u32\n").await.unwrap();
    let mut b = [0u8; 64];
    let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut b)).await.unwrap().unwrap();
    assert_eq!(&b[..n], b"[1] 3\r\n");

    // A client floods requests and never reads an answer: it is dropped after the write
    // timeout at worst, and meanwhile everyone else is served.
    let mut greedy = tokio::net::TcpStream::connect(r.ascii).await.unwrap();
    let flood = format!("auth {RIG_TOKEN}\n{}", "[1] 16 read 0x1017 0 u16\n".repeat(20_000));
    let _ = tokio::time::timeout(Duration::from_secs(2), greedy.write_all(flood.as_bytes())).await;
    let t = std::time::Instant::now();
    let a = session(r.ascii, &["[7] 16 read 0x1018 4 u32"]).await;
    assert_eq!(a[0], "[7] 3");
    assert!(t.elapsed() < Duration::from_secs(3), "served while the greedy client blocks: {:?}", t.elapsed());
    let _ = std::fs::remove_file(&path);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unconfigured_hand_is_found_by_lss_fastscan_and_given_a_node_id() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _hand = SimHand::with_id(&r.hub, 0xC0FFEE, 0xFF);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(r.gw.nodes().await.unwrap().is_empty(), "an unconfigured node is silent");
    let a = session(
        r.ascii,
        &[
            "[1] _lss_fastscan 20",
            "[2] lss_set_node 20",
            "[3] lss_store",
            "[4] lss_get_node",
            "[5] lss_switch_glob 0",
            "[6] lss_set_node 21",
        ],
    )
    .await;
    assert_eq!(a[0], "[1] 0x4D594F00 0x00000001 0x00010000 0x00C0FFEE", "the hand's identity");
    assert_eq!(a[1], "[2] OK");
    assert_eq!(a[2], "[3] OK");
    assert_eq!(a[3], "[4] 255", "the active id until the switch to waiting");
    assert_eq!(a[4], "[5] OK");
    assert_eq!(a[5], "[6] ERROR: 103 #Time-out.", "nobody is in configuration any more");
    wait_for(&mut ev, 3000, |e| matches!(e, GwEvent::StateChanged { node: 20, to: "operational", .. })).await;
    let a = session(r.ascii, &["[1] 20 read 0x1018 4 u32", "[2] _lss_fastscan 20"]).await;
    assert_eq!(a[0], "[1] 12648430");
    assert_eq!(a[1], "[2] ERROR: 103 #Time-out.", "no unconfigured node left");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flapping_node_gives_one_down_and_one_up_per_flap() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let hand = SimHand::start(&r.hub, 9);
    hand_started(&mut ev).await;
    r.gw.download(16, 0x1017, 0, 50u16.to_le_bytes().to_vec()).await.unwrap();
    for _ in 0..4 {
        hand.faults.set_bus_off(true);
        wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::NodeDown { node: 16 })).await;
        hand.faults.set_bus_off(false);
        wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::NodeUp { node: 16 })).await;
    }
    let row = r.gw.nodes().await.unwrap().into_iter().find(|n| n.node == 16).unwrap();
    assert!(row.alive);
    assert_eq!(session(r.ascii, &["[1] 16 read 0x1018 4 u32"]).await[0], "[1] 9");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn discovery_scans_127_ids_in_parallel_over_http() {
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    let _a = SimHand::start(&r.hub, 11);
    let _b = SimHand::with_id(&r.hub, 12, 20);
    wait_for(&mut ev, 3000, |e| matches!(e, GwEvent::StateChanged { node: 20, to: "operational", .. })).await;
    let t = std::time::Instant::now();
    let (st, body) = request(r.http, "POST", "/api/scan?timeout_ms=100", "", "").await;
    let took = t.elapsed();
    assert_eq!(st, 200, "{body}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap();
    let found: Vec<(u64, u64, bool)> = rows
        .iter()
        .map(|r| (r["node"].as_u64().unwrap(), r["serial"].as_u64().unwrap(), r["myohand"] == true))
        .collect();
    assert_eq!(found, vec![(16, 11, true), (20, 12, true)]);
    // 125 silent ids at 100 ms each would take 12.5 s one after the other.
    assert!(took < Duration::from_secs(3), "parallel: {took:?}");
    let (st, _) = request(r.http, "POST", "/api/scan?timeout_ms=0", "", "").await;
    assert_eq!(st, 400);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gateways_own_controller_going_bus_off_is_an_event_and_it_recovers() {
    let hub = Hub::new(1_000_000);
    let h = hub.clone();
    let ctl = FaultControl::new(Faults::default());
    let c2 = ctl.clone();
    // The gateway's endpoint exists before the hand boots, so its boot-up is seen (else the
    // start waits for the hand's first heartbeat, a second later).
    let first = std::sync::Mutex::new(Some(Faulty::with_control(h.async_port(), c2.clone())));
    let gw = Gateway::spawn(Options::default(), move || {
        Ok(first.lock().expect("port").take().unwrap_or_else(|| Faulty::with_control(h.async_port(), c2.clone())))
    });
    let mut ev = gw.subscribe();
    let _hand = SimHand::start(&hub, 4);
    hand_started(&mut ev).await;
    ctl.set_bus_off(true);
    wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::Bus { condition } if condition == "bus-off")).await;
    assert!(
        matches!(gw.upload(16, 0x1018, 4).await, Err(myohand_gateway::shell::GatewayError::Sdo(_))),
        "nothing gets through"
    );
    ctl.set_bus_off(false);
    wait_for(&mut ev, 2000, |e| matches!(e, GwEvent::Bus { condition } if condition == "controller restarted")).await;
    assert_eq!(gw.upload(16, 0x1018, 4).await.unwrap(), 4u32.to_le_bytes());
    assert!(gw.stats().await.unwrap().bus_errors >= 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_or_foreign_profile_is_refused_and_nothing_is_written() {
    let dir = std::env::temp_dir().join(format!("myohand-gw-bad-profiles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(config::profile_path(&dir, 16), "[profile]\nproduct = \"myohand\"\nserial = [oops\n").unwrap();
    let foreign = "[profile]\nproduct = \"otherhand\"\nproduct_code = 1\nfirmware = \"0.1.0\"\nserial = 1\n\n[values]\n\"grip.max-force.opposed\" = \"60.0 N\"\n";
    std::fs::write(config::profile_path(&dir, 20), foreign).unwrap();
    let r = rig(None).await;
    let mut ev = r.gw.subscribe();
    config::spawn(r.gw.clone(), dir.clone(), Some(myohand_od::table::FACTORY_KEY)).await.unwrap();
    let _a = SimHand::start(&r.hub, 1);
    let _b = SimHand::with_id(&r.hub, 2, 20);
    let mut outcomes = std::collections::BTreeMap::new();
    while outcomes.len() < 2 {
        if let GwEvent::Config { node, outcome } =
            wait_for(&mut ev, 10_000, |e| matches!(e, GwEvent::Config { .. })).await
        {
            outcomes.insert(node, outcome);
        }
    }
    assert!(outcomes[&16].starts_with("failed") && outcomes[&16].contains("not a valid profile"), "{}", outcomes[&16]);
    assert!(outcomes[&20].starts_with("failed") && outcomes[&20].contains("otherhand"), "{}", outcomes[&20]);
    for node in [16, 20] {
        let force = r.gw.upload(node, 0x2100, 1).await.unwrap();
        assert_eq!(u16::from_le_bytes([force[0], force[1]]), 400, "node {node} keeps its settings");
    }
    assert!(
        std::fs::read_to_string(config::profile_path(&dir, 16)).unwrap().contains("[oops"),
        "the file is left as it was"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every interface bounded: 309-3 sessions at their cap told so and closed (a place freed
/// lets the next in), an unauthenticated session closed at its deadline, an idle one at its
/// own; HTTP connections past their cap wait, a body over 64 KiB is 413.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_interface_is_bounded() {
    let r = rig(None).await;
    let limits = cia309_server::Limits {
        max_connections: 2,
        idle_timeout: Duration::from_millis(400),
        auth_timeout: Duration::from_millis(200),
    };
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let capped = l.local_addr().unwrap();
    tokio::spawn(cia309_server::serve_tcp(r.gw.clone(), l, rig_auth(), limits));
    let read_line = |mut s: tokio::net::TcpStream| async move {
        let mut out = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(3), s.read_to_end(&mut out)).await;
        String::from_utf8_lossy(&out).to_string()
    };
    let mut a = tokio::net::TcpStream::connect(capped).await.unwrap();
    a.write_all(format!("auth {RIG_TOKEN}\n").as_bytes()).await.unwrap();
    let b = tokio::net::TcpStream::connect(capped).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let c = tokio::net::TcpStream::connect(capped).await.unwrap();
    assert_eq!(read_line(c).await, "ERROR: 102 #Too many sessions at once: try again later.\r\n");
    // The idle ones are closed at their idle time, with the reason; their places free.
    let t = std::time::Instant::now();
    assert_eq!(read_line(a).await, "OK\r\nERROR: 102 #Idle for too long: the session is closed.\r\n");
    assert!(t.elapsed() < Duration::from_millis(1500), "{:?}", t.elapsed());
    drop(b);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(session(capped, &["[1] help"]).await[0].get(..4), Some("[1] "), "a place again");

    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let locked = l.local_addr().unwrap();
    let auth = Arc::new(Auth::with_token(Token::new("s3cret-token").unwrap()));
    tokio::spawn(cia309_server::serve_tcp(r.gw.clone(), l, auth, limits));
    let mut s = tokio::net::TcpStream::connect(locked).await.unwrap();
    s.write_all(b"[1] help\n").await.unwrap();
    let out = read_line(s).await;
    assert!(out.starts_with("[1] ERROR: 102 #Authentication required"), "{out}");
    assert!(out.ends_with("ERROR: 102 #Authentication timed out: the session is closed.\r\n"), "{out}");

    // HTTP: a body over the limit, and connections past the cap waiting.
    let big = format!("{{\"type\": \"vs\", \"value\": \"{}\"}}", "x".repeat(70_000));
    let (st, _) = request(r.http, "PUT", "/api/nodes/16/sdo/0x2F01/0", "", &big).await;
    assert_eq!(st, 413, "over 64 KiB");
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http_capped = l.local_addr().unwrap();
    tokio::spawn(http::serve_capped(l, http::router(r.gw.clone(), rig_auth(), vec![16]), 2));
    let hold1 = tokio::net::TcpStream::connect(http_capped).await.unwrap();
    let hold2 = tokio::net::TcpStream::connect(http_capped).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let waiting = tokio::time::timeout(Duration::from_millis(500), request(http_capped, "GET", "/api/stats", "", ""));
    assert!(waiting.await.is_err(), "a third connection waits while two are held");
    drop((hold1, hold2));
    let (st, _) = tokio::time::timeout(Duration::from_secs(3), request(http_capped, "GET", "/api/stats", "", ""))
        .await
        .expect("served once a place is free");
    assert_eq!(st, 200);
}

/// The heartbeat frames of the gateway (node 1) seen on the bus while the clients' thread is
/// blocked for 400 ms (a client's handler that hogs it: the extreme of a flood); the longest
/// gap between two of them, ms.
fn heartbeat_gap_while_the_clients_thread_is_blocked(isolated: bool) -> f64 {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap(); // as the daemon
    rt.block_on(async {
        let hub = Hub::new(1_000_000);
        let h = hub.clone();
        let opts = Options { heartbeat_ms: 20, ..Options::default() };
        let open = move || Ok(h.async_port());
        let gw = if isolated { Gateway::spawn(opts, open) } else { Gateway::spawn_shared(opts, open) };
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let mut port = hub.port();
        let watcher = std::thread::spawn(move || {
            let mut at = vec![];
            while !s.load(Ordering::Relaxed) {
                if let Ok(Some(r)) = port.recv(Duration::from_millis(5)) {
                    if r.frame().is_some_and(|f| f.id() == 0x701) {
                        at.push(r.at_us);
                    }
                }
            }
            at
        });
        tokio::time::sleep(Duration::from_millis(200)).await; // running, heartbeats flowing
        std::thread::sleep(Duration::from_millis(400)); // the clients' thread blocked
        tokio::time::sleep(Duration::from_millis(100)).await;
        stop.store(true, Ordering::Relaxed);
        let at = watcher.join().unwrap();
        drop(gw);
        assert!(at.len() >= 10, "heartbeats seen: {}", at.len());
        at.windows(2).map(|w| (w[1] - w[0]) as f64 / 1000.0).fold(0.0, f64::max)
    })
}

/// Issue 14 item 2: the bus core has a thread of its own, so a client's handler that blocks
/// the clients' thread does not hold up the master's heartbeat the hands watch. The control
/// (the core as a task on the clients' runtime, as before) shows the block is real: the
/// heartbeat stops for its length there.
#[test]
fn a_blocked_clients_thread_does_not_delay_the_master_heartbeat() {
    let shared = heartbeat_gap_while_the_clients_thread_is_blocked(false);
    let isolated = heartbeat_gap_while_the_clients_thread_is_blocked(true);
    println!("longest heartbeat gap (20 ms period) with the clients' thread blocked 400 ms: shared {shared:.1} ms, isolated {isolated:.1} ms");
    assert!(shared >= 350.0, "the control: the core on the blocked thread stops for the block ({shared} ms)");
    assert!(isolated <= 20.0 + 30.0, "the isolated core keeps its period ({isolated} ms)");
}

/// HTTP's header-read timeout (hyper's, with a timer: axum::serve had none): a client that
/// sends nothing, or trickles a request's headers, or keeps a connection open after its
/// answer without a new request, loses the connection at the timeout, and its place with it;
/// a prompt request is answered.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_connections_that_send_no_headers_in_time_are_closed() {
    let r = rig(None).await;
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    let app = http::router(r.gw.clone(), rig_auth(), vec![16]);
    tokio::spawn(http::serve_with(l, app, 2, Duration::from_millis(300)));
    // How long until the server closes the connection (what it sent before, if anything).
    let closed_after = |mut s: tokio::net::TcpStream| async move {
        let t = std::time::Instant::now();
        let mut out = Vec::new();
        let r = tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out)).await;
        (r.is_ok().then(|| t.elapsed()), String::from_utf8_lossy(&out).to_string())
    };
    let silent = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut trickle = tokio::net::TcpStream::connect(addr).await.unwrap();
    trickle.write_all(b"GET /api/stats HTTP/1.1\r\nHo").await.unwrap();
    let (a, b) = tokio::join!(closed_after(silent), closed_after(trickle));
    for (what, (after, _)) in [("silent", a), ("trickling", b)] {
        let after = after.unwrap_or_else(|| panic!("a {what} connection is kept past 5 s"));
        assert!(after < Duration::from_millis(1500), "a {what} connection closed after {after:?}");
    }
    // Both places are free again: a prompt request is answered.
    let (st, _) = tokio::time::timeout(Duration::from_secs(3), request(addr, "GET", "/api/stats", "", ""))
        .await
        .expect("answered");
    assert_eq!(st, 200);
    // Kept alive after an answer and then silent: closed at the timeout too.
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(
        format!("GET /api/stats HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {RIG_TOKEN}\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let (after, out) = closed_after(s).await;
    assert!(out.starts_with("HTTP/1.1 200"), "{out}");
    let after = after.expect("an idle kept-alive connection is kept past 5 s");
    assert!(after < Duration::from_millis(1500), "an idle kept-alive connection closed after {after:?}");
}

/// What a 309-3 answer must be.
#[derive(Debug)]
enum Answer {
    Exact(&'static str),
    Prefix(&'static str),
    Contains(&'static [&'static str]),
}

impl Answer {
    fn matches(&self, got: &str) -> bool {
        match self {
            Answer::Exact(want) => got == *want,
            Answer::Prefix(want) => got.starts_with(want),
            Answer::Contains(parts) => parts.iter().all(|p| got.contains(p)),
        }
    }
}
