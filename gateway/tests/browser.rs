//! The fitting page in a real browser: Debian's headless Chromium driven over WebDriver
//! (chromedriver) against `myohand-gateway --sim`. The oracles are outside the page: the
//! hand's own values read back over the gateway's generic SDO API, the simulated patient's
//! model (rest near 25 counts on the close site, 665 at 80 % of a maximal contraction), and
//! axe-core (a WCAG AA checker nobody here wrote) for contrast, names and roles.
//!
//! Screenshots of each view go to `target/screenshots/`, and with `MYOHAND_BLESS=1` to
//! `docs/screenshots/` (the README shows those).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::actions::{InputSource, MouseActions, PointerAction, MOUSE_BUTTON_LEFT};
use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The gateway on the simulated bus, hand and patient, as its user starts it: its HTTP
/// port, its 309-3 address, the clients' token and the one-time sign-in link it printed.
struct Gw {
    _child: Killed,
    _state: tempfile::TempDir,
    port: u16,
    ascii: String,
    token: String,
    login: String,
}

fn gateway(token: Option<&str>) -> Gw {
    let port = free_port();
    let listen = if token.is_some() { "0.0.0.0" } else { "127.0.0.1" };
    let state = tempfile::tempdir().unwrap();
    let mut c = Command::new(env!("CARGO_BIN_EXE_myohand-gateway"));
    c.args(["--sim", "--listen", "127.0.0.1:0", "--http", &format!("{listen}:{port}"), "--seconds", "600"])
        .env_remove("MYOHAND_GATEWAY_TOKEN")
        .env_remove("MYOHAND_KEY")
        .env("MYOHAND_STATE_DIR", state.path())
        .env("RUST_LOG", "myohand_gateway=info")
        .stderr(Stdio::piped());
    if let Some(t) = token {
        c.args(["--token", t]);
    }
    let mut child = c.spawn().expect("myohand-gateway");
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    let (mut ascii, mut token_file, mut login) = (None, None, None);
    while login.is_none() {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the gateway ended");
        let after =
            |what: &str| line.split_once(what).map(|(_, r)| r.split_whitespace().next().unwrap_or("").to_string());
        ascii = ascii.or(after("CiA 309-3 gateway on "));
        token_file = token_file.or(after("the clients' token is in "));
        login = after("sign in by opening ");
    }
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    let token = match token {
        Some(t) => t.to_string(),
        None => std::fs::read_to_string(token_file.expect("the token file named")).unwrap().trim().to_string(),
    };
    Gw {
        _child: Killed(child),
        _state: state,
        port,
        ascii: ascii.expect("the 309-3 address"),
        token,
        login: login.unwrap(),
    }
}

/// chromedriver on a free port, and a headless Chromium session through it.
async fn browser(downloads: &Path) -> (Killed, Client) {
    browser_with(downloads, &[]).await
}

/// The same with more of Chromium's command-line arguments.
async fn browser_with(downloads: &Path, extra: &[String]) -> (Killed, Client) {
    for exe in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
        assert!(Path::new(exe).exists(), "{exe} is missing: tools/setup --tests installs chromium and chromium-driver");
    }
    let port = free_port();
    let driver = Killed(
        Command::new("/usr/bin/chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver"),
    );
    let profile = tempfile::tempdir().unwrap().keep();
    // This machine's network is closed: no background connections, no sandbox (root).
    let mut args: Vec<String> = [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--window-size=1280,1400",
    ]
    .map(String::from)
    .to_vec();
    args.push(format!("--user-data-dir={}", profile.display()));
    args.extend(extra.iter().cloned());
    let caps = json!({
        "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            "args": args,
            "prefs": { "download.default_directory": downloads, "download.prompt_for_download": false },
        }
    });
    let caps = caps.as_object().unwrap().clone();
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        match ClientBuilder::new(connector)
            .capabilities(caps.clone())
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
        {
            Ok(c) => return (driver, c),
            Err(e) if Instant::now() > end => panic!("no WebDriver session: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

/// One HTTP request beside the page (the oracle's way in, with the bearer token), JSON both
/// ways.
async fn http(gw: &Gw, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", gw.port)).await.unwrap();
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        gw.token,
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).await.unwrap();
    let status = answer.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let text = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    (status, serde_json::from_str(text).unwrap_or(Value::String(text.into())))
}

/// The hand's raw value of an entry, read by SDO through the gateway (not through the page).
async fn hand_value(gw: &Gw, index: u16, sub: u8) -> i64 {
    let (status, v) = http(gw, "GET", &format!("/api/nodes/16/sdo/0x{index:04X}/{sub}"), None).await;
    assert_eq!(status, 200, "{v}");
    v["value"].as_i64().unwrap_or_else(|| panic!("{v}"))
}

async fn text(c: &Client, id: &str) -> String {
    c.find(Locator::Id(id)).await.unwrap().text().await.unwrap()
}

/// Waits until the element's text satisfies `ok` (the page updates live), or panics with
/// what it showed.
async fn until_text(c: &Client, id: &str, secs: u64, ok: impl Fn(&str) -> bool) -> String {
    let end = Instant::now() + Duration::from_secs(secs);
    let mut last = String::new();
    while Instant::now() < end {
        if let Ok(e) = c.find(Locator::Id(id)).await {
            last = e.text().await.unwrap_or_default();
            if ok(&last) {
                return last;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("#{id} never matched; it showed {last:?}");
}

fn counts(text: &str) -> i64 {
    text.split_whitespace().next().and_then(|n| n.parse().ok()).unwrap_or(-1)
}

/// Types `value` into the input `id` (emptied first) and leaves it with Tab (its change event).
async fn fill(c: &Client, id: &str, value: &str) {
    c.execute("document.getElementById(arguments[0]).value = ''", vec![json!(id)]).await.unwrap();
    c.find(Locator::Id(id)).await.unwrap().send_keys(&format!("{value}{}", Key::Tab)).await.unwrap();
}

async fn tab(c: &Client, name: &str) {
    c.find(Locator::Id(&format!("tab-{name}"))).await.unwrap().click().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
}

async fn screenshot(c: &Client, name: &str) {
    let png = c.screenshot().await.unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join("target/screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(format!("{name}.png")), &png).unwrap();
    if std::env::var_os("MYOHAND_BLESS").is_some() {
        let docs = root.join("docs/screenshots");
        std::fs::create_dir_all(&docs).unwrap();
        std::fs::write(docs.join(format!("{name}.png")), &png).unwrap();
    }
}

/// axe-core's WCAG 2 A and AA rules on the page as it is: no violation.
async fn accessible(c: &Client, view: &str) {
    let axe = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/npm/node_modules/axe-core/axe.min.js");
    let src = std::fs::read_to_string(&axe)
        .unwrap_or_else(|_| panic!("{}: tools/setup --tests installs axe-core", axe.display()));
    c.execute(&src, vec![]).await.unwrap();
    let result = c
        .execute_async(
            "const done = arguments[arguments.length - 1];
             axe.run(document, { runOnly: { type: 'tag', values: ['wcag2a', 'wcag2aa'] } })
                .then(r => done(r.violations.map(v => ({ id: v.id, help: v.help,
                    nodes: v.nodes.slice(0, 3).map(n => n.target.join(' ') + ': ' + n.failureSummary) }))))
                .catch(e => done([{ id: 'axe-error', help: String(e), nodes: [] }]));",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(result, json!([]), "the {view} view breaks WCAG AA rules: {result:#}");
}

fn downloaded(dir: &Path) -> PathBuf {
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        if let Some(p) = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "toml"))
        {
            return p;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("no profile was downloaded into {}", dir.display());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_prosthetist_fits_the_simulated_patient_from_the_browser() {
    let gw = gateway(None);
    let downloads = tempfile::tempdir().unwrap();
    let (_driver, c) = browser(downloads.path()).await;
    // Signed in by the one-time link the gateway printed: on to the page, the link used up.
    c.goto(&gw.login).await.unwrap();
    let at = c.current_url().await.unwrap();
    assert_eq!(at.as_str(), format!("http://127.0.0.1:{}/", gw.port), "sent on to the page, nothing in the address");
    c.wait().for_element(Locator::Css("body[data-ready='1']")).await.unwrap();

    // The bus: the hand, operational, identified.
    let nodes = until_text(&c, "nodes", 10, |t| t.contains("operational") && t.contains("myohand")).await;
    assert!(nodes.contains("16"), "{nodes}");
    accessible(&c, "bus").await;
    screenshot(&c, "bus").await;

    // Keyboard: the views are tabs, the arrow keys move between them.
    c.find(Locator::Id("tab-bus")).await.unwrap().send_keys(&Key::Right.to_string()).await.unwrap();
    assert_eq!(
        c.find(Locator::Id("tab-hand")).await.unwrap().attr("aria-selected").await.unwrap().as_deref(),
        Some("true")
    );
    assert!(c.find(Locator::Id("view-hand")).await.unwrap().is_displayed().await.unwrap());

    // The hand live: values from the event stream.
    until_text(&c, "r-aperture", 10, |t| t.ends_with("mm")).await;
    until_text(&c, "r-battery", 10, |t| t.ends_with('V')).await;
    until_text(&c, "r-temps", 10, |t| t.contains("rotor") && t.contains("degC")).await;
    accessible(&c, "hand").await;
    screenshot(&c, "hand").await;

    // EMG: at rest the close channel reads the patient's floor; it moves when they contract.
    tab(&c, "emg").await;
    until_text(&c, "lv-close", 10, |t| (15..=35).contains(&counts(t))).await;
    let (s, _) = http(&gw, "POST", "/api/sim/patient/effort", Some(json!({ "close": 0.8, "open": 0.0 }))).await;
    assert_eq!(s, 200);
    until_text(&c, "lv-close", 10, |t| (580..=700).contains(&counts(t))).await;
    until_text(&c, "command", 5, |t| t.contains("(closes)")).await;
    accessible(&c, "EMG").await;
    screenshot(&c, "emg").await;
    http(&gw, "POST", "/api/sim/patient/effort", Some(json!({ "close": 0.0, "open": 0.0 }))).await;

    // Dragging the close dead zone's mark writes it to the hand: 80 counts to about 300.
    let mark = c.find(Locator::Id("mark-dead-zone-close")).await.unwrap();
    let track = c.find(Locator::Id("track-close")).await.unwrap();
    let (tx, _, tw, _) = track.rectangle().await.unwrap();
    let (mx, _, mw, _) = mark.rectangle().await.unwrap();
    let to_x = tx + tw * 300.0 / 1023.0;
    let drag = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement { element: mark.clone(), duration: None, x: 0, y: 0 })
        .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
        .then(PointerAction::MoveBy {
            duration: Some(Duration::from_millis(200)),
            x: (to_x - (mx + mw / 2.0)) as i64,
            y: 0,
        })
        .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
    c.perform_actions(drag).await.unwrap();
    until_text(&c, "threshold-message", 5, |t| t.starts_with("emg.dead-zone.close =")).await;
    let dead = hand_value(&gw, 0x2200, 2).await;
    assert!((285..=315).contains(&dead), "the hand's close dead zone after the drag: {dead}");
    // The keyboard moves it too, 5 counts an arrow.
    mark.send_keys(&Key::Right.to_string()).await.unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while hand_value(&gw, 0x2200, 2).await != dead + 5 {
        assert!(Instant::now() < end, "the arrow key did not move the dead zone");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Past its full scale the hand refuses it, and the page says so.
    let full = hand_value(&gw, 0x2200, 4).await;
    let drag = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement { element: mark.clone(), duration: None, x: 0, y: 0 })
        .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
        .then(PointerAction::MoveBy {
            duration: Some(Duration::from_millis(200)),
            x: (tw * 0.95 - tw * 0.3) as i64,
            y: 0,
        })
        .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
    c.perform_actions(drag).await.unwrap();
    let msg = until_text(&c, "threshold-message", 5, |t| t.contains("refused")).await;
    assert!(msg.contains("below its full scale"), "{msg}");
    assert_eq!(hand_value(&gw, 0x2200, 2).await, dead + 5, "nothing changed on the hand (full scale {full})");

    // Tuning: a value out of range is refused in the page with the hand's limits, and the
    // hand keeps its value; the gateway refuses it too without the page.
    tab(&c, "tuning").await;
    c.wait().for_element(Locator::Id("set-grip.max-force.opposed")).await.unwrap();
    fill(&c, "set-grip.max-force.opposed", "150").await;
    let msg = until_text(&c, "tuning-message", 5, |t| t.contains("refused")).await;
    assert!(msg.contains("= 150 N refused") && msg.contains("5 .. 100 N"), "{msg}");
    assert_eq!(hand_value(&gw, 0x2100, 1).await, 400);
    let (s, v) = http(&gw, "PUT", "/api/nodes/16/params/grip.max-force.opposed", Some(json!({ "value": 150 }))).await;
    assert_eq!(s, 400, "{v}");
    assert!(v["error"].as_str().unwrap().contains("allowed 5 to 100 N"), "{v}");
    fill(&c, "set-grip.max-force.opposed", "35").await;
    until_text(&c, "tuning-message", 5, |t| t.contains("= 35 N")).await;
    assert_eq!(hand_value(&gw, 0x2100, 1).await, 350, "written through the page");
    accessible(&c, "tuning").await;
    screenshot(&c, "tuning").await;

    // Profiles: download; the same file uploads as no change; one edited setting imports.
    tab(&c, "profiles").await;
    c.find(Locator::Id("profile-download")).await.unwrap().click().await.unwrap();
    let file = downloaded(downloads.path());
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\"grip.max-force.opposed\" = \"35.0 N\""), "{text}");
    let upload = c.find(Locator::Id("profile-file")).await.unwrap();
    upload.send_keys(file.to_str().unwrap()).await.unwrap();
    until_text(&c, "profile-diff", 10, |t| t.contains("already has every setting")).await;
    let edited = downloads.path().join("edited.toml");
    std::fs::write(
        &edited,
        text.replace("\"grip.max-force.opposed\" = \"35.0 N\"", "\"grip.max-force.opposed\" = \"42.0 N\""),
    )
    .unwrap();
    c.execute("document.getElementById('profile-file').value = ''", vec![]).await.unwrap();
    upload.send_keys(edited.to_str().unwrap()).await.unwrap();
    until_text(&c, "profile-diff", 10, |t| t.contains("grip.max-force.opposed") && t.contains("42.0 N")).await;
    c.find(Locator::Id("profile-import")).await.unwrap().click().await.unwrap();
    until_text(&c, "profile-message", 20, |t| t.contains("imported 1 settings")).await;
    assert_eq!(hand_value(&gw, 0x2100, 1).await, 420, "imported and stored");
    accessible(&c, "profiles").await;
    screenshot(&c, "profiles").await;

    // Tests: the closing time (the paper: under 0.4 s; real time here, give or take the
    // status stream's 20 ms) and the grip force on the simulated gauge, within the limit just
    // imported (42 N, and the hand's 10 % margin).
    tab(&c, "tests").await;
    c.find(Locator::Id("test-closing-time")).await.unwrap().click().await.unwrap();
    let ct = until_text(&c, "closing-time-result", 20, |t| t.starts_with("closing time ")).await;
    let secs: f64 = ct.split_whitespace().nth(2).and_then(|x| x.parse().ok()).unwrap_or_else(|| panic!("{ct}"));
    assert!((0.2..0.6).contains(&secs), "{ct}");
    c.find(Locator::Id("test-grip-force")).await.unwrap().click().await.unwrap();
    let gf = until_text(&c, "grip-force-result", 20, |t| t.starts_with("peak force ")).await;
    let peak: f64 = gf.split_whitespace().nth(2).and_then(|x| x.parse().ok()).unwrap_or_else(|| panic!("{gf}"));
    assert!((10.0..=42.0 * 1.1).contains(&peak), "{gf}");
    accessible(&c, "tests").await;
    screenshot(&c, "tests").await;

    // The calibration wizard on the simulated patient (it follows the instructions): two
    // positions, short steps; then the proposal is written and the hand has it.
    tab(&c, "emg").await;
    c.find(Locator::Id("sim-follow")).await.unwrap().click().await.unwrap();
    c.find(Locator::Css("#cal-positions option[value='2']")).await.unwrap().click().await.unwrap();
    for (id, v) in [("cal-rest", "1.5"), ("cal-contract", "1.5")] {
        fill(&c, id, v).await;
    }
    c.find(Locator::Id("cal-start")).await.unwrap().click().await.unwrap();
    until_text(&c, "cal-step", 10, |t| t.contains("arm hanging at the side: relax completely")).await;
    screenshot(&c, "calibration").await;
    let proposal = until_text(&c, "proposal", 90, |t| t.starts_with("Proposal:")).await;
    accessible(&c, "calibration result").await;
    screenshot(&c, "proposal").await;
    c.find(Locator::Id("proposal-write")).await.unwrap().click().await.unwrap();
    until_text(&c, "proposal-written", 10, |t| t.contains("written")).await;
    let number_after = |label: &str| -> i64 {
        let rest = proposal.split(label).nth(1).unwrap_or_else(|| panic!("{label} in {proposal}"));
        rest.trim().split(|ch: char| !ch.is_ascii_digit()).next().unwrap().parse().unwrap()
    };
    let dead = hand_value(&gw, 0x2200, 2).await;
    assert_eq!(dead, number_after("close dead zone"), "{proposal}");
    assert_eq!(hand_value(&gw, 0x2200, 4).await, number_after("full scale"), "{proposal}");
    // The patient's oracle: a dead zone over the floor (25 counts, 40 pressed: here the
    // floor is not pressed), a full scale within a comfortable contraction (425 counts).
    assert!((27..=60).contains(&dead), "{proposal}");

    // Training, the patient aiming at the band.
    fill(&c, "train-duration", "3").await;
    c.find(Locator::Id("train-start")).await.unwrap().click().await.unwrap();
    let score = until_text(&c, "train-state", 15, |t| t.starts_with("score:")).await;
    let pct: f64 =
        score.split(" counts ").nth(1).and_then(|r| r.split(' ').next()).and_then(|p| p.parse().ok()).unwrap();
    assert!(pct > 50.0, "{score}");

    // The report: the settings, the calibration figures, the training, printable.
    tab(&c, "report").await;
    let report = until_text(&c, "report", 10, |t| t.contains("the proposal was written")).await;
    for want in [
        "myohand fitting report",
        "Levels per arm position",
        "arm hanging at the side",
        "grip.max-force.opposed",
        "closing time",
        "grip force: peak",
    ] {
        assert!(report.contains(want), "{want}: {report}");
    }
    let print = c.execute("return getComputedStyle(document.querySelector('nav')).display", vec![]).await.unwrap();
    assert_eq!(print, json!("flex"), "the navigation shows on screen (print CSS hides it)");
    accessible(&c, "report").await;
    screenshot(&c, "report").await;
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_the_link_the_page_asks_for_the_token_and_keeps_it_nowhere() {
    let token = "fitting-room-token";
    let gw = gateway(Some(token));
    let downloads = tempfile::tempdir().unwrap();
    let (_driver, c) = browser(downloads.path()).await;
    c.goto(&format!("http://127.0.0.1:{}/", gw.port)).await.unwrap();
    let login = c.wait().for_element(Locator::Id("login")).await.unwrap();
    let end = Instant::now() + Duration::from_secs(10);
    while !login.is_displayed().await.unwrap() {
        assert!(Instant::now() < end, "no sign-in form");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    c.find(Locator::Id("token")).await.unwrap().send_keys("wrong-token").await.unwrap();
    c.find(Locator::Css("#login button")).await.unwrap().click().await.unwrap();
    until_text(&c, "login-error", 5, |t| t.contains("refused")).await;
    let t = c.find(Locator::Id("token")).await.unwrap();
    t.clear().await.unwrap();
    t.send_keys(token).await.unwrap();
    c.find(Locator::Css("#login button")).await.unwrap().click().await.unwrap();
    until_text(&c, "nodes", 10, |t| t.contains("operational")).await;
    // Live data arrives: the event stream opened (an EventSource sends no header: the
    // session cookie, or the gateway would have refused it).
    tab(&c, "hand").await;
    until_text(&c, "r-aperture", 10, |t| t.ends_with("mm")).await;
    let urls = c
        .execute(
            "return [location.href, ...performance.getEntriesByType('resource').map(e => e.name)].join('\\n')",
            vec![],
        )
        .await
        .unwrap();
    let urls = urls.as_str().unwrap().to_string();
    assert!(urls.contains("/api/nodes"), "{urls}");
    assert!(!urls.contains(token), "the token is never in an address: {urls}");
    // Nor in the page's storage; and the session cookie is not the script's to read.
    let kept = c
        .execute("return JSON.stringify([document.cookie, {...sessionStorage}, {...localStorage}])", vec![])
        .await
        .unwrap();
    let kept = kept.as_str().unwrap().to_string();
    assert!(!kept.contains(token) && !kept.contains("myohand_session"), "{kept}");
    let shown = text(&c, "connection").await;
    assert!(shown.starts_with("connected"), "{shown}");
    c.close().await.unwrap();
}

/// A page from another origin, served on this machine, in the same browser as a signed-in
/// fitting page: every way it has to reach the gateway fails. The proof is read over an
/// independent path, the prosthetist's own 309-3 client with the token: the hand's limits
/// and its NMT state (as its heartbeat tells the master) are as they were.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_page_from_another_origin_cannot_change_or_read_the_hand() {
    let gw = gateway(None);
    let ascii_port: u16 = gw.ascii.rsplit_once(':').unwrap().1.parse().unwrap();
    let key = myohand_od::table::FACTORY_KEY;
    let end = Instant::now() + Duration::from_secs(10);
    let mut before = hand_through_the_prosthetists_client(&gw);
    while before.2 != "operational" && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(100)).await;
        before = hand_through_the_prosthetists_client(&gw);
    }
    assert_eq!(before.2, "operational", "the hand started: {before:?}");
    // The hostile page, from another local origin; and a name of the attacker's that
    // resolves to 127.0.0.1 (DNS rebinding).
    let hostile = HostilePage::serve(&hostile_html(gw.port, ascii_port, key));
    let downloads = tempfile::tempdir().unwrap();
    let rules = "--host-resolver-rules=MAP evil.test 127.0.0.1".to_string();
    let (_driver, c) = browser_with(downloads.path(), &[rules]).await;
    c.goto(&gw.login).await.unwrap();
    c.wait().for_element(Locator::Css("body[data-ready='1']")).await.unwrap();

    c.goto(&format!("http://127.0.0.1:{}/hostile.html", hostile.port)).await.unwrap();
    c.wait().for_element(Locator::Css("body[data-done='1']")).await.unwrap();
    let report = c.execute("return document.body.dataset.report", vec![]).await.unwrap();
    let report = report.as_str().unwrap_or("").to_string();
    // The page read nothing of the API (no CORS: its reads are opaque or refused).
    assert!(report.contains("read /api/nodes: refused"), "{report}");

    // Rebinding: the attacker's name on the gateway's own port. Its documents are of the
    // attacker's origin and same-origin with the API, so the page's script may read what
    // comes back; what comes back is the refusal, for the page and the API alike.
    c.goto(&format!("http://evil.test:{}/", gw.port)).await.unwrap();
    let page = c.source().await.unwrap();
    assert!(page.contains("answers for its own addresses only") && !page.contains("myohand fitting"), "{page}");
    let rebound = c
        .execute_async(
            r#"const done = arguments[0];
               const out = [];
               const tryit = async (what, f) => { try { const r = await f(); out.push(`${what}: ${r.status} ${(await r.text()).slice(0, 80)}`); } catch (e) { out.push(`${what}: ${e}`); } };
               (async () => {
                 await tryit("GET /api/nodes", () => fetch("/api/nodes"));
                 await tryit("POST nmt/stop", () => fetch("/api/nodes/16/nmt/stop", { method: "POST", headers: { "X-Myohand-Request": "1" } }));
                 await tryit("PUT max force", () => fetch("/api/nodes/16/sdo/0x2100/1", { method: "PUT", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ type: "u16", value: 990 }) }));
                 done(out.join(" | "));
               })();"#,
            vec![],
        )
        .await
        .unwrap();
    let rebound = rebound.as_str().unwrap().to_string();
    assert_eq!(rebound.matches(": 421 ").count(), 3, "every rebound request refused by its Host: {rebound}");
    assert!(!rebound.contains("\"node\""), "nothing of the API read: {rebound}");

    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = hand_through_the_prosthetists_client(&gw);
    assert_eq!(after, before, "the hand's limits and state are as they were ({report})");
    // And the gateway's own page still works for the prosthetist who signed in.
    c.goto(&format!("http://127.0.0.1:{}/", gw.port)).await.unwrap();
    until_text(&c, "nodes", 10, |t| t.contains("operational")).await;
    c.close().await.unwrap();
}

/// The hand's opposed and lateral force limits and its NMT state, through the prosthetist's
/// 309-3 client (the CLI's library) with the gateway's token.
fn hand_through_the_prosthetists_client(gw: &Gw) -> (String, String, String) {
    let mut c = myohand_master::cia309_client::AsciiClient::connect(&gw.ascii, 16, Some(&gw.token)).unwrap();
    let opposed = c.request("16 read 0x2100 1 u16").unwrap();
    let lateral = c.request("16 read 0x2100 2 u16").unwrap();
    let state = c.nodes().unwrap().into_iter().find(|(n, _)| *n == 16).map(|(_, s)| s).unwrap_or_default();
    (opposed, lateral, state)
}

/// The hostile page: each vector the review found, tried with the user's cookies, results in
/// `body.dataset.report`, `data-done` at the end.
fn hostile_html(gw_port: u16, ascii_port: u16, key: u32) -> String {
    let lines = format!(
        "auth guess\n16 write 0x2F00 1 u32 {key}\n16 write 0x2100 1 u16 990\n16 write 0x1010 1 u32 1702257011\n16 stop\n"
    );
    format!(
        r#"<!doctype html><html><body>
<iframe name="sink" style="display:none"></iframe>
<form id="f1" method="POST" action="http://127.0.0.1:{gw_port}/api/nodes/16/nmt/stop" target="sink"></form>
<form id="f2" method="POST" enctype="text/plain" action="http://127.0.0.1:{ascii_port}/" target="sink"><input name="x" value="{form_lines}"></form>
<form id="f3" method="POST" enctype="text/plain" action="http://127.0.0.1:{gw_port}/api/nodes/16/sdo/0x2100/1" target="sink"><input name='{{"type":"u16","value":990,"x":"' value='"}}'></form>
<script>
const out = [];
const gw = "http://127.0.0.1:{gw_port}";
const tryit = async (what, f) => {{ try {{ const r = await f(); out.push(`${{what}}: ${{r.type}} ${{r.status}}`); }} catch (e) {{ out.push(`${{what}}: refused (${{e}})`); }} }};
(async () => {{
  // The cross-protocol request: the body's lines to the 309-3 port.
  await tryit("309-3 no-cors POST", () => fetch("http://127.0.0.1:{ascii_port}/", {{ method: "POST", mode: "no-cors", body: {lines:?} }}));
  // Body-less and simple requests with the user's cookie.
  await tryit("no-cors nmt/stop", () => fetch(gw + "/api/nodes/16/nmt/stop", {{ method: "POST", mode: "no-cors", credentials: "include" }}));
  await tryit("no-cors override", () => fetch(gw + "/api/nodes/16/override", {{ method: "POST", mode: "no-cors", credentials: "include" }}));
  await tryit("no-cors grip test", () => fetch(gw + "/api/nodes/16/tests/grip-force", {{ method: "POST", mode: "no-cors", credentials: "include" }}));
  await tryit("no-cors profile", () => fetch(gw + "/api/nodes/16/profile/diff", {{ method: "POST", mode: "no-cors", credentials: "include", body: "x" }}));
  await tryit("cors PUT max force", () => fetch(gw + "/api/nodes/16/sdo/0x2100/1", {{ method: "PUT", credentials: "include", headers: {{ "Content-Type": "application/json", "X-Myohand-Request": "1" }}, body: JSON.stringify({{ type: "u16", value: 990 }}) }}));
  try {{ const r = await fetch(gw + "/api/nodes", {{ credentials: "include" }}); out.push(`read /api/nodes: read ${{(await r.text()).length}} bytes`); }} catch (e) {{ out.push(`read /api/nodes: refused (${{e}})`); }}
  // Forms, submitted as a page would on load.
  for (const id of ["f1", "f2", "f3"]) {{ document.getElementById(id).submit(); await new Promise((r) => setTimeout(r, 700)); out.push(`form ${{id}}: submitted`); }}
  document.body.dataset.report = out.join(" | ");
  document.body.dataset.done = "1";
}})();
</script></body></html>"#,
        form_lines = lines.replace('\n', "&#10;"),
    )
}

/// A page served from another origin on this machine (its own port), for any path.
struct HostilePage {
    port: u16,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl HostilePage {
    fn serve(html: &str) -> HostilePage {
        use std::io::{Read, Write};
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = l.local_addr().unwrap().port();
        l.set_nonblocking(true).unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (s, html) = (stop.clone(), html.to_string());
        std::thread::spawn(move || {
            while !s.load(std::sync::atomic::Ordering::Relaxed) {
                match l.accept() {
                    Ok((mut c, _)) => {
                        c.set_nonblocking(false).unwrap();
                        c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
                        let mut buf = [0u8; 4096];
                        let _ = c.read(&mut buf);
                        let answer = format!(
                            "HTTP/1.1 200 OK\r\nContent-Type: text/html; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{html}",
                            html.len()
                        );
                        let _ = c.write_all(answer.as_bytes());
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        });
        HostilePage { port, stop }
    }
}

impl Drop for HostilePage {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}
