//! The fitting app (issue 16, item 5): the page at `/`, its assets embedded in the binary,
//! and the API it needs beyond the generic one, all by the dictionary's names and units:
//!
//! - `GET  /api/dictionary`: every entry with unit, limits, default and description, the
//!   fault and state names;
//! - `GET  /api/nodes/{node}/params`: the prosthetist's settings (and the status) with their
//!   values; `PUT /api/nodes/{node}/params/{name}` with `{"value": "45 N"}` (or a number in
//!   the entry's unit; `"key"` for a locked entry when the gateway has none): checked here
//!   against the dictionary (400, with the limits) before the hand checks it again;
//! - `GET  /api/nodes/{node}/profile` (TOML, with the last fitting record),
//!   `POST /api/nodes/{node}/profile/diff` and `PUT /api/nodes/{node}/profile` (a TOML body:
//!   validated, all or nothing, stored, read back), `GET /api/nodes/{node}/profile/approved`;
//! - `POST /api/nodes/{node}/emg` with `{"on": true}`: TPDO4 (the EMG levels) on or off,
//!   through its COB-ID;
//! - `POST|GET|DELETE /api/nodes/{node}/calibration`, `POST .../calibration/write`: the
//!   guided calibration ([`myohand_master::fitting`]) fed by the hand's TPDO4;
//!   `POST|GET /api/nodes/{node}/training`: the training exercise; `GET .../fitting`: the
//!   record (figures, written, scores, test results) the report prints;
//! - `POST /api/nodes/{node}/tests/{closing-time|grip-force}`: the bench tests
//!   ([`myohand_master::bench`], the same as `myohand test`), the grip command written by SDO
//!   every 100 ms, the status from the event stream (TPDO1).
//!
//! The page and its assets carry no data and are served without the token; every `/api`
//! route is behind the same token, throttle and limits as the rest of the API.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use myohand_master::bench;
use myohand_master::dictionary::row;
use myohand_master::fitting::{self, Calibration, Levels, Protocol, Record, Site, Training};
use myohand_master::od_client::{cli, parse_key, Sdo, Value};
use myohand_master::profile;
use myohand_od::EntryRef;
use serde_json::{json, Value as Json_};

use crate::shell::{BlockingSdo, Gateway, GwEvent};

/// What the app needs beyond the bus.
#[derive(Clone, Debug, Default)]
pub struct Config {
    /// The hands' access key (locked settings, profile imports, the proposal), if the
    /// gateway has one; else a request gives it.
    pub key: Option<u32>,
    /// The approved profiles (`--profiles DIR`), if any.
    pub profiles: Option<PathBuf>,
}

/// An exercise running on a node, fed by its TPDO4.
#[derive(Debug)]
enum Exercise {
    Calibration(Box<Calibration>),
    Training(Training),
}

#[derive(Debug, Default)]
struct NodeFit {
    exercise: Option<Exercise>,
    /// Bumped at each start: a feeding task ends when its exercise is replaced.
    generation: u64,
    /// The task feeding the exercise: stopped when another starts or it is cancelled (one a
    /// node at most, whatever the clients ask).
    feeding: Option<tokio::task::AbortHandle>,
    /// The time of the last sample (the gateway's clock, ms).
    last_ms: f64,
    last: Levels,
    /// The last calibration's outcome: figures, or why there are none.
    figures: Option<fitting::Figures>,
    failure: Option<String>,
    record: Option<Record>,
    scores: Vec<fitting::Score>,
    /// The last bench tests' results, by test.
    tests: HashMap<&'static str, Json_>,
    testing: bool,
}

#[derive(Clone)]
struct AppState {
    gw: Gateway,
    hands: Vec<u8>,
    config: Arc<Config>,
    fits: Arc<Mutex<HashMap<u8, NodeFit>>>,
    workers: Arc<Workers>,
}

/// A job for a worker: blocking dictionary work.
type Job = Box<dyn FnOnce() + Send>;

/// The threads that run blocking dictionary work (the master library's SDO helpers, as the
/// configuration manager does), made once: a request takes its turn in a bounded queue rather
/// than a thread of its own, so a burst of requests cannot make threads without bound. Not
/// tokio's blocking pool: a blocking-pool task keeps a paused clock from advancing (the fuzz
/// target's).
struct Workers {
    tx: std::sync::mpsc::SyncSender<Job>,
}

/// Threads of the worker pool; at most one request per HTTP connection runs (64), most of
/// them a prosthetist's click.
const WORKERS: usize = 4;
/// Requests that may wait for a worker; one more is answered 503.
const WORK_QUEUE: usize = 32;

impl Workers {
    fn new(threads: usize, queue: usize) -> Workers {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(queue);
        let rx = Arc::new(Mutex::new(rx));
        for i in 0..threads {
            let rx = rx.clone();
            let spawned = std::thread::Builder::new().name(format!("myohand-app-sdo-{i}")).spawn(move || loop {
                let job = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                match job {
                    Ok(job) => job(),
                    Err(_) => return, // the pool is gone
                }
            });
            if let Err(e) = spawned {
                tracing::error!("the fitting API has a worker thread fewer: {e}");
            }
        }
        Workers { tx }
    }

    /// Queues a job; false when the queue is full (or no worker is left).
    fn run(&self, job: Job) -> bool {
        self.tx.try_send(job).is_ok()
    }
}

impl AppState {
    fn fit<T>(&self, node: u8, f: impl FnOnce(&mut NodeFit) -> T) -> T {
        let mut all = self.fits.lock().unwrap_or_else(|e| e.into_inner());
        f(all.entry(node).or_default())
    }
}

/// An answer: a status and `{"error": ...}`.
struct Refused(StatusCode, String);

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        (self.0, Json(json!({ "error": self.1 }))).into_response()
    }
}

type Answer = Result<Json<Json_>, Refused>;

fn bad(why: impl std::fmt::Display) -> Refused {
    Refused(StatusCode::BAD_REQUEST, why.to_string())
}

/// An error of the hand or the bus (an abort, a timeout): 502 with its words.
fn hand(why: impl std::fmt::Display) -> Refused {
    Refused(StatusCode::BAD_GATEWAY, why.to_string())
}

fn node_of(s: &AppState, node: &str) -> Result<u8, Refused> {
    let n = myohand_master::cia309::number(node)
        .filter(|n| (1..=127).contains(n))
        .ok_or_else(|| bad(format!("node `{node}` is not 1-127")))? as u8;
    if !s.hands.contains(&n) {
        return Err(Refused(StatusCode::NOT_FOUND, format!("node {n} is not a myohand (--hands)")));
    }
    Ok(n)
}

/// Runs blocking dictionary work on a node, on the pool's threads ([`Workers`]).
async fn with_sdo<T: Send + 'static>(
    s: &AppState,
    node: u8,
    f: impl FnOnce(&mut BlockingSdo) -> Result<T, Refused> + Send + 'static,
) -> Result<T, Refused> {
    let gw = s.gw.clone();
    let (tx, rx) = tokio::sync::oneshot::channel();
    let queued = s.workers.run(Box::new(move || {
        let _ = tx.send(f(&mut BlockingSdo { gw, node }));
    }));
    if !queued {
        return Err(Refused(
            StatusCode::SERVICE_UNAVAILABLE,
            "the gateway is busy with other requests: try again".into(),
        ));
    }
    rx.await.map_err(|_| Refused(StatusCode::INTERNAL_SERVER_ERROR, "the request's task failed".into()))?
}

/// The key for a locked write (`action`) on `node`: the request's, else the gateway's; with
/// neither, refused with an event (never the factory key).
fn key_of(s: &AppState, node: u8, body: &Json_, action: &str) -> Result<u32, Refused> {
    match body.get("key").and_then(|k| k.as_str()) {
        Some(k) => parse_key(k).map_err(bad),
        None => s.config.key.ok_or_else(|| {
            s.gw.publish(crate::shell::GwEvent::NoKey { node, action: action.to_string() });
            Refused(
                StatusCode::FORBIDDEN,
                "this needs the hand's access key: give it in the request (\"key\") or start the gateway with --key-file (it never uses the factory key)"
                    .into(),
            )
        }),
    }
}

fn body_json(body: &Bytes) -> Result<Json_, Refused> {
    if body.is_empty() {
        return Ok(json!({}));
    }
    serde_json::from_slice(body).map_err(|e| bad(format!("the body is not JSON: {e}")))
}

async fn dictionary() -> Json<Json_> {
    let rows: Vec<Json_> =
        myohand_od::entries().map(|e| json!(row(&e, myohand_master::dictionary::default_raw(&e, 16), 16))).collect();
    Json(json!({
        "entries": rows,
        "faults": myohand_od::table::fault::NAMES,
        "states": (0..=myohand_od::table::state::FAULT).map(myohand_od::table::state::name).collect::<Vec<_>>(),
        "grip_modes": (0..=2u8).map(myohand_od::table::grip_mode::name).collect::<Vec<_>>(),
    }))
}

/// The entries the page shows: the prosthetist's settings, the identity and firmware (the
/// report's), and the status.
fn shown() -> Vec<EntryRef> {
    let mut v = profile::profile_entries();
    v.extend(myohand_od::entries().filter(|e| match e.object.index {
        0x100A => true,
        0x1018 | 0x2001 => e.sub.sub > 0,
        _ => false,
    }));
    v
}

async fn params(State(s): State<AppState>, Path(node): Path<String>) -> Answer {
    let node = node_of(&s, &node)?;
    let rows = with_sdo(&s, node, move |sdo| {
        shown()
            .iter()
            .map(|e| {
                let v = sdo.read(e).map_err(hand)?;
                Ok(json!(row(e, v.json(), node)))
            })
            .collect::<Result<Vec<_>, Refused>>()
    })
    .await?;
    Ok(Json(json!(rows)))
}

async fn set_param(State(s): State<AppState>, Path((node, name)): Path<(String, String)>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let body = body_json(&body)?;
    let e = myohand_od::by_name(&name).ok_or_else(|| {
        let hint = myohand_od::suggest(&name).map(|e| format!(" (did you mean `{}`?)", cli(&e))).unwrap_or_default();
        Refused(StatusCode::NOT_FOUND, format!("no entry named `{name}`{hint}"))
    })?;
    if !e.sub.access.writable() {
        return Err(bad(format!("{name} is read-only")));
    }
    let text = match body.get("value") {
        Some(Json_::String(t)) => t.clone(),
        Some(Json_::Number(n)) => format!("{n} {}", e.sub.unit.symbol()).trim().to_string(),
        _ => return Err(bad("give `value`: a number in the entry's unit, or text with its unit (\"45 N\")")),
    };
    let raw = e.parse_value(&text).map_err(|err| bad(format!("{name} = {text}: {err}")))?;
    if e.sub.lock == myohand_od::Lock::Manufacturer {
        return Err(bad(format!(
            "{name} is the unit's calibration: it needs the manufacturer's key, which the gateway does not hold (myohand set with that key)"
        )));
    }
    let key = if e.sub.needs_unlock() { Some(key_of(&s, node, &body, &format!("set {name}"))?) } else { None };
    let back = with_sdo(&s, node, move |sdo| {
        if let Some(k) = key {
            sdo.unlock(k).map_err(hand)?;
        }
        sdo.write(&e, raw).map_err(hand)?;
        sdo.read(&e).map_err(hand)
    })
    .await?;
    Ok(Json(json!(row(&e, back.json(), node))))
}

/// The profile's TOML, with the last fitting record.
async fn get_profile(State(s): State<AppState>, Path(node): Path<String>) -> Result<Response, Refused> {
    let node = node_of(&s, &node)?;
    let record = s.fit(node, |f| {
        f.record.clone().map(|mut r| {
            r.training.extend(f.scores.iter().copied());
            r
        })
    });
    let text = with_sdo(&s, node, move |sdo| {
        let mut p = profile::read(sdo, "").map_err(hand)?;
        p.fitting = record;
        profile::to_toml(&p, "myohand patient profile, from the fitting page: upload it to restore it").map_err(hand)
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/toml; charset=utf-8".to_string()),
            (header::CONTENT_DISPOSITION, format!("attachment; filename=\"myohand-node-{node}.toml\"")),
        ],
        text,
    )
        .into_response())
}

fn uploaded(body: &Bytes) -> Result<profile::Profile, Refused> {
    let text = std::str::from_utf8(body).map_err(|_| bad("the profile is not UTF-8 text"))?;
    let dcf = text.trim_start().starts_with('[') && text.contains("[DeviceInfo]");
    profile::parse(text, dcf).map_err(bad)
}

fn changes_json(changes: &[profile::Change]) -> Json_ {
    let text = |e: &EntryRef, v: &Value| match v {
        Value::Int(raw) => e.display(*raw).to_string(),
        Value::Text(t) => t.clone(),
    };
    json!(changes
        .iter()
        .map(|c| json!({ "name": cli(&c.entry), "from": text(&c.entry, &c.old), "to": text(&c.entry, &c.new) }))
        .collect::<Vec<_>>())
}

async fn diff_profile(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let p = uploaded(&body)?;
    let changes = with_sdo(&s, node, move |sdo| profile::plan(sdo, &p).map_err(bad)).await?;
    Ok(Json(json!({ "changes": changes_json(&changes) })))
}

async fn put_profile(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let p = uploaded(&body)?;
    let key = key_of(&s, node, &json!({}), "profile import")?;
    let changes = with_sdo(&s, node, move |sdo| {
        let changes = profile::plan(sdo, &p).map_err(bad)?;
        if !changes.is_empty() {
            profile::apply(sdo, &changes, key).map_err(hand)?;
        }
        Ok(changes)
    })
    .await?;
    Ok(Json(json!({ "ok": true, "changes": changes_json(&changes) })))
}

async fn approved_profile(State(s): State<AppState>, Path(node): Path<String>) -> Result<Response, Refused> {
    let node = node_of(&s, &node)?;
    let missing = || Refused(StatusCode::NOT_FOUND, format!("no approved profile for node {node}"));
    let dir = s.config.profiles.clone().ok_or_else(|| {
        Refused(StatusCode::NOT_FOUND, "the gateway has no approved profiles (--profiles DIR)".into())
    })?;
    for name in [format!("node-{node}.toml"), format!("node-{node}.dcf")] {
        if let Ok(text) = tokio::fs::read_to_string(dir.join(&name)).await {
            return Ok(([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], text).into_response());
        }
    }
    Err(missing())
}

/// TPDO4 (the EMG levels) on or off: its COB-ID's bit 31 (CiA 301 PDO configuration).
async fn set_emg_stream(s: &AppState, node: u8, on: bool) -> Result<(), Refused> {
    let cob = myohand_od::pdo::tpdo_cob_id(4, node) as u32 | if on { 0 } else { 0x8000_0000 };
    s.gw.download(node, 0x1803, 1, cob.to_le_bytes().to_vec()).await.map_err(hand)
}

async fn emg(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let on = body_json(&body)?.get("on").and_then(|v| v.as_bool()).ok_or_else(|| bad("give {\"on\": true|false}"))?;
    set_emg_stream(&s, node, on).await?;
    Ok(Json(json!({ "ok": true, "on": on })))
}

/// Feeds the node's exercise with its TPDO4 samples until it ends or is replaced.
async fn feed(s: AppState, node: u8, generation: u64) {
    let mut rx = s.gw.subscribe();
    loop {
        let e = match rx.recv().await {
            Ok(e) => e,
            Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
            Err(_) => return,
        };
        let GwEvent::Pdo { at_ms, node: n, pdo: 4, signals } = &*e else { continue };
        if *n != node {
            continue;
        }
        let level = |name: &str| signals.iter().find(|x| &*x.name == name).map_or(0, |x| x.raw as u16);
        let levels = Levels { close: level("emg-levels.close"), open: level("emg-levels.open") };
        let going = s.fit(node, |f| {
            if f.generation != generation {
                return false;
            }
            f.last_ms = *at_ms;
            f.last = levels;
            let t = *at_ms as u64;
            match f.exercise.as_mut() {
                Some(Exercise::Calibration(c)) => {
                    c.sample(t, levels);
                    if c.is_done() {
                        match c.figures() {
                            Ok(fig) => f.figures = Some(fig),
                            Err(e) => f.failure = Some(e.to_string()),
                        }
                        f.exercise = None;
                        return false;
                    }
                    true
                }
                Some(Exercise::Training(tr)) => {
                    if tr.sample(t, levels) {
                        return true;
                    }
                    f.scores.push(tr.score());
                    f.exercise = None;
                    false
                }
                None => false,
            }
        });
        if !going {
            return;
        }
    }
}

fn ms(body: &Json_, name: &str, default: u64, range: std::ops::RangeInclusive<u64>) -> Result<u64, Refused> {
    match body.get(name) {
        None => Ok(default),
        Some(v) => v
            .as_u64()
            .filter(|x| range.contains(x))
            .ok_or_else(|| bad(format!("{name} is {}..{} ms", range.start(), range.end()))),
    }
}

async fn start(s: &AppState, node: u8, exercise: Exercise) -> Result<(), Refused> {
    set_emg_stream(s, node, true).await?;
    let task_state = s.clone();
    s.fit(node, |f| {
        f.generation += 1;
        if matches!(exercise, Exercise::Calibration(_)) {
            f.figures = None;
            f.failure = None;
        }
        f.exercise = Some(exercise);
        if let Some(old) = f.feeding.take() {
            old.abort();
        }
        f.feeding = Some(tokio::spawn(feed(task_state, node, f.generation)).abort_handle());
    });
    Ok(())
}

async fn start_calibration(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let body = body_json(&body)?;
    let positions = body.get("positions").and_then(|p| p.as_u64()).unwrap_or(3) as usize;
    let protocol = Protocol {
        rest_ms: ms(&body, "rest_ms", 5000, 1000..=30_000)?,
        contract_ms: ms(&body, "contract_ms", 2000, 500..=10_000)?,
        relax_ms: ms(&body, "contract_ms", 2000, 500..=10_000)?,
        ..Protocol::clinical(positions).map_err(bad)?
    };
    start(&s, node, Exercise::Calibration(Box::new(Calibration::new(protocol)))).await?;
    calibration(State(s), Path(node.to_string())).await
}

async fn calibration(State(s): State<AppState>, Path(node): Path<String>) -> Answer {
    let node = node_of(&s, &node)?;
    Ok(Json(s.fit(node, |f| {
        let running = match &f.exercise {
            Some(Exercise::Calibration(c)) => {
                let (done, all) = c.progress();
                c.step().map(|st| {
                    json!({
                        "step": st,
                        "instruction": st.instruction(&c.protocol),
                        "remaining_ms": c.remaining_ms(f.last_ms as u64),
                        "done": done,
                        "steps": all,
                    })
                })
            }
            _ => None,
        };
        json!({
            "running": running,
            "figures": f.figures,
            "failure": f.failure,
            "written": f.record.as_ref().is_some_and(|r| r.written && Some(&r.figures) == f.figures.as_ref()),
            "levels": f.last,
        })
    })))
}

async fn cancel(State(s): State<AppState>, Path(node): Path<String>) -> Answer {
    let node = node_of(&s, &node)?;
    s.fit(node, |f| {
        f.generation += 1;
        f.exercise = None;
        if let Some(old) = f.feeding.take() {
            old.abort();
        }
    });
    Ok(Json(json!({ "ok": true })))
}

async fn write_calibration(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let body = body_json(&body)?;
    let figures = s
        .fit(node, |f| f.figures.clone())
        .ok_or_else(|| Refused(StatusCode::CONFLICT, "no calibration with a proposal to write".into()))?;
    let key = key_of(&s, node, &body, "calibration write")?;
    let proposal = figures.proposal;
    let now = with_sdo(&s, node, move |sdo| fitting::write_proposal(sdo, key, &proposal).map_err(hand)).await?;
    let date = time::OffsetDateTime::now_utc().date().to_string();
    s.fit(node, |f| f.record = Some(Record { date, figures, written: true, training: vec![] }));
    Ok(Json(json!({ "ok": true, "thresholds": now })))
}

async fn start_training(State(s): State<AppState>, Path(node): Path<String>, body: Bytes) -> Answer {
    let node = node_of(&s, &node)?;
    let body = body_json(&body)?;
    let site = match body.get("site").and_then(|v| v.as_str()) {
        Some("close") | None => Site::Close,
        Some("open") => Site::Open,
        Some(other) => return Err(bad(format!("the site is close or open, not `{other}`"))),
    };
    let target = body.get("target").and_then(|v| v.as_f64()).unwrap_or(0.5);
    if !(0.0..=1.0).contains(&target) {
        return Err(bad("the target is a share of the span, 0 to 1"));
    }
    let duration = ms(&body, "duration_ms", 20_000, 2000..=120_000)?;
    let (dead, full) = with_sdo(&s, node, move |sdo| fitting::Thresholds::read(sdo).map_err(hand)).await?.of(site);
    start(&s, node, Exercise::Training(Training::new(site, dead, full, target, 0.1, duration))).await?;
    training(State(s), Path(node.to_string())).await
}

async fn training(State(s): State<AppState>, Path(node): Path<String>) -> Answer {
    let node = node_of(&s, &node)?;
    Ok(Json(s.fit(node, |f| {
        let running = match &f.exercise {
            Some(Exercise::Training(t)) => Some(json!({
                "site": t.site,
                "low": t.low,
                "high": t.high,
                "remaining_ms": t.remaining_ms(f.last_ms as u64),
                "percent": t.score().percent,
            })),
            _ => None,
        };
        json!({ "running": running, "scores": f.scores, "levels": f.last })
    })))
}

async fn record(State(s): State<AppState>, Path(node): Path<String>) -> Answer {
    let node = node_of(&s, &node)?;
    Ok(Json(s.fit(node, |f| json!({ "record": f.record, "figures": f.figures, "scores": f.scores, "tests": f.tests }))))
}

/// The grip command (0x2000) by SDO: its parameters, then the code (the write the hand's
/// command watchdog counts).
async fn command(s: &AppState, node: u8, phase: &bench::Phase) -> Result<(), Refused> {
    for (sub, v) in [(2u8, 1000u16), (3, 0), (4, phase.force_dn)] {
        s.gw.download(node, 0x2000, sub, v.to_le_bytes().to_vec()).await.map_err(hand)?;
    }
    s.gw.download(node, 0x2000, 1, vec![phase.code]).await.map_err(hand)
}

async fn run_test(State(s): State<AppState>, Path((node, which)): Path<(String, String)>) -> Answer {
    let node = node_of(&s, &node)?;
    let (name, test) = match which.as_str() {
        "closing-time" => ("closing-time", bench::Test::ClosingTime),
        "grip-force" => ("grip-force", bench::Test::GripForce),
        other => return Err(Refused(StatusCode::NOT_FOUND, format!("no test `{other}`: closing-time or grip-force"))),
    };
    if s.fit(node, |f| std::mem::replace(&mut f.testing, true)) {
        return Err(Refused(StatusCode::CONFLICT, format!("a test is running on node {node}")));
    }
    let result = bench_run(&s, node, bench::Procedure::of(test)).await;
    s.fit(node, |f| f.testing = false);
    let p = result?;
    let out = match test {
        bench::Test::ClosingTime => json!(p.closing_time_result().map_err(bad)?),
        bench::Test::GripForce => json!(p.grip_force_result().map_err(bad)?),
    };
    s.fit(node, |f| f.tests.insert(name, out.clone()));
    Ok(Json(out))
}

/// Runs a procedure: its command written every 100 ms (at once at a new phase), the TPDO1
/// samples from the event stream fed to it, on this handler's clock.
async fn bench_run(s: &AppState, node: u8, mut p: bench::Procedure) -> Result<bench::Procedure, Refused> {
    s.gw.nmt(myohand_wire::nmt::NmtCommand::StartRemoteNode as u8, node).await.map_err(hand)?;
    let mut rx = s.gw.subscribe();
    let t0 = std::time::Instant::now();
    let now_us = || t0.elapsed().as_micros() as u64;
    let mut next_send = 0u64;
    loop {
        let now = now_us();
        let before = p.phase();
        let Some(phase) = p.due(now) else { break };
        if now >= next_send || p.phase() != before {
            command(s, node, &phase).await?;
            next_send = now + 100_000;
        }
        let until = tokio::time::Instant::now() + std::time::Duration::from_millis(10);
        while let Ok(got) = tokio::time::timeout_at(until, rx.recv()).await {
            let e = match got {
                Ok(e) => e,
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(_) => return Err(hand("the gateway is stopping")),
            };
            let GwEvent::Pdo { node: n, pdo: 1, signals, .. } = &*e else { continue };
            if *n != node {
                continue;
            }
            let v = |name: &str| signals.iter().find(|x| &*x.name == name).map_or(0.0, |x| x.value);
            p.sample(bench::Sample {
                t_us: now_us(),
                state: v("status.state") as u8,
                aperture_mm: v("status.aperture"),
                force_n: v("status.force"),
                current_a: v("status.current") / 1000.0,
            });
        }
    }
    Ok(p)
}

/// The page's files, embedded: a few small files need no crate (rust-embed and the like
/// serve folders; here the list is fixed and checked at build time).
const ASSETS: [(&str, &str, &[u8]); 6] = [
    ("/", "text/html; charset=utf-8", include_bytes!("../web/index.html")),
    ("/app.js", "text/javascript; charset=utf-8", include_bytes!("../web/app.js")),
    ("/app.css", "text/css; charset=utf-8", include_bytes!("../web/app.css")),
    ("/vendor/uPlot.iife.min.js", "text/javascript; charset=utf-8", include_bytes!("../web/vendor/uPlot.iife.min.js")),
    ("/vendor/uPlot.min.css", "text/css; charset=utf-8", include_bytes!("../web/vendor/uPlot.min.css")),
    ("/vendor/uPlot.LICENSE", "text/plain; charset=utf-8", include_bytes!("../web/vendor/uPlot.LICENSE")),
];

/// The page's routes (no token: the files carry no data). Nothing is fetched from
/// elsewhere, and the policy says so to the browser.
pub fn page() -> Router {
    let mut r = Router::new();
    for (path, kind, bytes) in ASSETS {
        r = r.route(
            path,
            get(move || async move {
                (
                    [
                        (header::CONTENT_TYPE, kind),
                        (
                            header::CONTENT_SECURITY_POLICY,
                            "default-src 'self'; img-src 'self' data: blob:; object-src 'none'; frame-ancestors 'none'",
                        ),
                        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
                        (header::CACHE_CONTROL, "no-cache"),
                    ],
                    bytes,
                )
            }),
        );
    }
    r
}

/// The app's API routes, to merge behind the API's auth ([`crate::http::router_with`]).
pub fn api(gw: Gateway, hands: Vec<u8>, config: Config) -> Router {
    let workers = Arc::new(Workers::new(WORKERS, WORK_QUEUE));
    let state = AppState { gw, hands, config: Arc::new(config), fits: Default::default(), workers };
    Router::new()
        .route("/api/dictionary", get(dictionary))
        .route("/api/nodes/{node}/params", get(params))
        .route("/api/nodes/{node}/params/{name}", put(set_param))
        .route("/api/nodes/{node}/profile", get(get_profile).put(put_profile))
        .route("/api/nodes/{node}/profile/diff", post(diff_profile))
        .route("/api/nodes/{node}/profile/approved", get(approved_profile))
        .route("/api/nodes/{node}/emg", post(emg))
        .route("/api/nodes/{node}/calibration", get(calibration).post(start_calibration).delete(cancel))
        .route("/api/nodes/{node}/calibration/write", post(write_calibration))
        .route("/api/nodes/{node}/training", get(training).post(start_training))
        .route("/api/nodes/{node}/fitting", get(record))
        .route("/api/nodes/{node}/tests/{test}", post(run_test))
        .with_state(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any number of requests run on the pool's few threads; past the queue, one is told
    /// the gateway is busy instead of waiting without bound.
    #[test]
    fn blocking_work_runs_on_a_few_threads_and_the_queue_is_bounded() {
        let pool = Workers::new(2, 4);
        let (done_tx, done) = std::sync::mpsc::channel();
        let gate = Arc::new(std::sync::Barrier::new(3));
        // Both workers held at the gate, four jobs waiting: the fifth is refused.
        for _ in 0..2 {
            let (g, d) = (gate.clone(), done_tx.clone());
            assert!(pool.run(Box::new(move || {
                g.wait();
                let _ = d.send(std::thread::current().id());
            })));
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
        for _ in 0..4 {
            let d = done_tx.clone();
            assert!(pool.run(Box::new(move || {
                let _ = d.send(std::thread::current().id());
            })));
        }
        assert!(!pool.run(Box::new(|| {})), "the queue is bounded");
        gate.wait();
        let threads: std::collections::HashSet<_> = (0..6).map(|_| done.recv().unwrap()).collect();
        assert!(threads.len() <= 2, "six jobs on {} threads", threads.len());
        // And many more, one after the other, on the same two.
        for _ in 0..100 {
            let d = done_tx.clone();
            while !pool.run(Box::new({
                let d = d.clone();
                move || {
                    let _ = d.send(std::thread::current().id());
                }
            })) {
                std::thread::yield_now();
            }
        }
        let more: std::collections::HashSet<_> = (0..100).map(|_| done.recv().unwrap()).collect();
        assert!(more.len() <= 2, "a hundred jobs on {} threads", more.len());
    }
}
