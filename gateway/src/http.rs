//! The JSON API over HTTP and the live stream (Server-Sent Events), for apps and dashboards.
//!
//! - `GET  /api/nodes`: the node table;
//! - `GET  /api/nodes/{node}/sdo/{index}/{sub}[?type=u16][&block=1]`: a read (`index` hex
//!   `0x1017` or decimal); the hand's entries decode by the dictionary, others by `type` or
//!   as hex; `block=1` reads by SDO block transfer;
//! - `PUT  /api/nodes/{node}/sdo/{index}/{sub}` with `{"type": "u16", "value": 500}` or
//!   `{"raw": "f401"}` (and `"block": true` for a block transfer): a write;
//! - `POST /api/nodes/{node}/nmt/{start|stop|preop|reset|reset-comm}`;
//! - `POST /api/scan[?timeout_ms=50]`: discovery of node ids 1-127 (0x1000, 0x1018), all in
//!   parallel;
//! - `GET  /api/emcy`, `GET /api/stats`;
//! - `GET  /api/events`: SSE, one JSON event per message (`node-up`, `emcy`, `pdo`, ...).
//!
//! - `POST /api/tickets`: a single-use ticket for `GET /api/events?ticket=T` within 30 s
//!   (a browser's EventSource cannot send a header, and a token in a URL ends up in logs).
//!
//! - `GET  /login?once=SECRET`: the one-time sign-in link the gateway prints at start; sets
//!   the browser's session cookie (`HttpOnly`, `SameSite=Strict`) and sends it on to `/`;
//!   `POST /login` with `{"token": ...}` signs in with the token (the page's form);
//!   `POST /logout` ends the session.
//!
//! Every request's `Host` must be one of the listener's own names (`guard`: against DNS
//! rebinding), else 421. Every API request needs a credential: `Authorization: Bearer
//! TOKEN`, the session cookie, or, for the event stream, a ticket. A request that changes
//! something needs an `Origin` (or `Referer`) of the gateway's own origin, or none of either
//! with the bearer token (a non-browser client); signed in by cookie, also a JSON body or the
//! `X-Myohand-Request` header (against cross-site request forgery). CORS stays off. A peer
//! that fails too often is answered 429 with `Retry-After` (`auth`).

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::Instant;

use axum::extract::{ConnectInfo, Path, Query, Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::StreamExt;
use serde_json::{json, Value as Json_};

use crate::auth::{Auth, Verdict};
use crate::shell::{Gateway, GatewayError};
use myohand_master::cia309::number;
use myohand_master::sdo_client::SdoError;

#[derive(Clone)]
struct AppState {
    gw: Gateway,
    auth: Arc<Auth>,
    hands: Vec<u8>,
    policy: Arc<Policy>,
}

/// What the HTTP listener answers for, and the name of its session cookie.
#[derive(Clone, Debug)]
pub struct Policy {
    /// Host names answered beside the IP literals and `localhost` (`--allow-host`).
    pub allow_hosts: Vec<String>,
    /// The session cookie's name: one per listener port (cookies are kept per host, not per
    /// port, so two gateways on one machine must not share one).
    pub cookie: String,
}

impl Default for Policy {
    fn default() -> Policy {
        Policy { allow_hosts: Vec::new(), cookie: "myohand_session".into() }
    }
}

impl Policy {
    /// The policy of a listener on `port`.
    pub fn for_port(port: u16, allow_hosts: Vec<String>) -> Policy {
        Policy { allow_hosts, cookie: format!("myohand_session_{port}") }
    }
}

/// An error answer: status and `{"error": ..., ...}`.
struct ApiError(StatusCode, Json_);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(self.1)).into_response()
    }
}

fn bad(why: impl Into<String>) -> ApiError {
    ApiError(StatusCode::BAD_REQUEST, json!({ "error": why.into() }))
}

impl From<GatewayError> for ApiError {
    fn from(e: GatewayError) -> ApiError {
        match e {
            GatewayError::Sdo(SdoError::Aborted(code)) => ApiError(
                StatusCode::BAD_GATEWAY,
                json!({ "error": "the node aborted the transfer", "abort_code": format!("0x{:08X}", code.0), "meaning": code.meaning() }),
            ),
            GatewayError::Sdo(SdoError::Timeout(ms)) => ApiError(
                StatusCode::GATEWAY_TIMEOUT,
                json!({ "error": format!("no answer from the node within {ms} ms") }),
            ),
            e @ GatewayError::Sdo(SdoError::Protocol(_) | SdoError::Gateway(_)) => {
                ApiError(StatusCode::BAD_GATEWAY, json!({ "error": e.to_string() }))
            }
            e @ GatewayError::Submit(_) => ApiError(StatusCode::SERVICE_UNAVAILABLE, json!({ "error": e.to_string() })),
            e @ (GatewayError::Held(_) | GatewayError::NotHeld(_)) => {
                ApiError(StatusCode::CONFLICT, json!({ "error": e.to_string() }))
            }
            GatewayError::Stopped => {
                ApiError(StatusCode::SERVICE_UNAVAILABLE, json!({ "error": "the gateway is stopping" }))
            }
        }
    }
}

fn address(node: &str, index: &str, sub: &str) -> Result<(u8, u16, u8), ApiError> {
    let node =
        number(node).filter(|n| (1..=127).contains(n)).ok_or_else(|| bad(format!("node `{node}` is not 1-127")))?;
    let index =
        number(index).filter(|i| *i <= 0xFFFF).ok_or_else(|| bad(format!("index `{index}` is not 0x0000-0xFFFF")))?;
    let sub = number(sub).filter(|s| *s <= 0xFF).ok_or_else(|| bad(format!("sub-index `{sub}` is not 0-255")))?;
    Ok((node as u8, index as u16, sub as u8))
}

async fn nodes(State(s): State<AppState>) -> Result<Json<Json_>, ApiError> {
    Ok(Json(json!(s.gw.nodes().await?)))
}

async fn emcy(State(s): State<AppState>) -> Result<Json<Json_>, ApiError> {
    Ok(Json(json!(s.gw.emcy_log().await?)))
}

async fn stats(State(s): State<AppState>) -> Result<Json<Json_>, ApiError> {
    Ok(Json(json!(s.gw.stats().await?)))
}

async fn scan(State(s): State<AppState>, Query(q): Query<HashMap<String, String>>) -> Result<Json<Json_>, ApiError> {
    let timeout = match q.get("timeout_ms") {
        Some(t) => t.parse().ok().filter(|t| (1..=5000).contains(t)).ok_or_else(|| bad("timeout_ms is 1-5000"))?,
        None => 50,
    };
    let rows = s.gw.scan(timeout).await?;
    let rows: Vec<Json_> = rows
        .into_iter()
        .map(|r| {
            let mut v = json!(r);
            v["myohand"] = (r.vendor_id == Some(myohand_od::table::VENDOR_ID)
                && r.product_code == Some(myohand_od::table::PRODUCT_CODE))
            .into();
            v
        })
        .collect();
    Ok(Json(json!(rows)))
}

async fn sdo_read(
    State(s): State<AppState>,
    Path((node, index, sub)): Path<(String, String, String)>,
    Query(q): Query<HashMap<String, String>>,
) -> Result<Json<Json_>, ApiError> {
    let (node, index, sub) = address(&node, &index, &sub)?;
    let ty = match q.get("type") {
        Some(t) => Some(myohand_od::DataType::from_short_name(t).ok_or_else(|| bad(format!("unknown type `{t}`")))?),
        None => None,
    };
    let block = q.get("block").is_some_and(|b| b == "1" || b == "true");
    let req = if block {
        myohand_master::master::SdoRequest::BlockUpload { index, sub }
    } else {
        myohand_master::master::SdoRequest::Upload { index, sub }
    };
    let bytes = s.gw.sdo(node, req, None).await?;
    let mut out =
        json!({ "node": node, "index": format!("0x{index:04X}"), "subindex": sub, "raw": hex::encode(&bytes) });
    let entry = if s.hands.contains(&node) { myohand_od::entry(index, sub).ok() } else { None };
    if let Some(e) = entry {
        let v = myohand_master::od_client::decode(e.sub.data_type, &bytes);
        out["name"] = myohand_master::od_client::cli(&e).into();
        out["value"] = v.json();
        out["unit"] = e.sub.unit.symbol().into();
        if let myohand_master::od_client::Value::Int(raw) = v {
            out["text"] = e.display(raw).to_string().into();
        }
    } else if let Some(t) = ty {
        out["value"] = myohand_master::od_client::decode(t, &bytes).json();
    }
    Ok(Json(out))
}

async fn sdo_write(
    State(s): State<AppState>,
    Path((node, index, sub)): Path<(String, String, String)>,
    Json(body): Json<Json_>,
) -> Result<Json<Json_>, ApiError> {
    let (node, index, sub) = address(&node, &index, &sub)?;
    let data = if let Some(raw) = body.get("raw").and_then(|r| r.as_str()) {
        match hex::decode(raw) {
            Ok(d) if !d.is_empty() => d,
            Ok(_) | Err(hex::FromHexError::OddLength) => return Err(bad("`raw` is an even number of hex digits")),
            Err(_) => return Err(bad("`raw` is not hexadecimal")),
        }
    } else {
        let t = body.get("type").and_then(|t| t.as_str()).ok_or_else(|| bad("give `type` and `value`, or `raw`"))?;
        let ty = myohand_od::DataType::from_short_name(t).ok_or_else(|| bad(format!("unknown type `{t}`")))?;
        match (ty.size_bytes(), body.get("value")) {
            (None, Some(Json_::String(text))) => text.as_bytes().to_vec(),
            (Some(n), Some(v)) => {
                let v = v.as_i64().ok_or_else(|| bad("`value` is not an integer"))?;
                let (lo, hi) = ty.type_bounds();
                if v < lo || v > hi {
                    return Err(bad(format!("{v} is out of range for {t} ({lo}..{hi})")));
                }
                (v as u32).to_le_bytes()[..n].to_vec()
            }
            _ => return Err(bad("`value` is missing or of the wrong kind")),
        }
    };
    let req = if body.get("block").and_then(|b| b.as_bool()) == Some(true) {
        myohand_master::master::SdoRequest::BlockDownload { index, sub, data }
    } else {
        myohand_master::master::SdoRequest::Download { index, sub, data }
    };
    s.gw.sdo(node, req, None).await?;
    Ok(Json(json!({ "ok": true })))
}

async fn nmt(State(s): State<AppState>, Path((node, cmd)): Path<(String, String)>) -> Result<Json<Json_>, ApiError> {
    let node = number(&node).filter(|n| *n <= 127).ok_or_else(|| bad(format!("node `{node}` is not 0-127")))? as u8;
    let cs = match cmd.as_str() {
        "start" => 0x01,
        "stop" => 0x02,
        "preop" => 0x80,
        "reset" => 0x81,
        "reset-comm" => 0x82,
        other => return Err(bad(format!("unknown NMT command `{other}` (start, stop, preop, reset, reset-comm)"))),
    };
    s.gw.nmt(cs, node).await?;
    Ok(Json(json!({ "ok": true })))
}

/// An operator starts a node held in pre-operational (its approved configuration not
/// verified): logged, and an event.
async fn override_hold(State(s): State<AppState>, Path(node): Path<String>) -> Result<Json<Json_>, ApiError> {
    let node = number(&node)
        .filter(|n| (1..=127).contains(n))
        .ok_or_else(|| bad(format!("node `{node}` is not 1-127")))? as u8;
    s.gw.override_hold(node).await?;
    Ok(Json(json!({ "ok": true })))
}

async fn events(State(s): State<AppState>) -> Sse<impl futures_util::Stream<Item = Result<SseEvent, Infallible>>> {
    let rx = tokio_stream::wrappers::BroadcastStream::new(s.gw.subscribe());
    let stream = rx.map(|r| {
        Ok(match r {
            Ok(e) => SseEvent::default().json_data(&*e).unwrap_or_else(|_| SseEvent::default().data("{}")),
            // A client too slow for the stream is told how much it missed, and goes on.
            Err(tokio_stream::wrappers::errors::BroadcastStreamRecvError::Lagged(n)) => {
                SseEvent::default().event("lagged").data(n.to_string())
            }
        })
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

fn header<'a>(req: &'a Request, name: &str) -> Option<&'a str> {
    req.headers().get(name).and_then(|h| h.to_str().ok())
}

/// A cookie's value in the request's `Cookie` headers.
fn cookie<'a>(req: &'a Request, name: &str) -> Option<&'a str> {
    req.headers()
        .get_all(axum::http::header::COOKIE)
        .iter()
        .filter_map(|h| h.to_str().ok())
        .flat_map(|h| h.split(';'))
        .find_map(|kv| kv.trim().strip_prefix(name).and_then(|v| v.strip_prefix('=')))
}

fn peer_of(req: &Request) -> IpAddr {
    req.extensions().get::<ConnectInfo<PeerAddr>>().map(|c| c.0 .0.ip()).unwrap_or(IpAddr::from([0, 0, 0, 0]))
}

fn refused(status: StatusCode, why: &str) -> Response {
    ApiError(status, json!({ "error": why })).into_response()
}

fn throttled(d: std::time::Duration) -> Response {
    let secs = d.as_secs_f32().ceil() as u64;
    let mut r = refused(
        StatusCode::TOO_MANY_REQUESTS,
        &format!("too many failed attempts from this address: try again in {secs} s"),
    );
    r.headers_mut().insert("retry-after", axum::http::HeaderValue::from(secs));
    r
}

/// Every request, the page's files included: its `Host` must be one of the listener's own
/// names. A rebinding page's request gets 421 and nothing of the API.
async fn require_own_host(State(policy): State<Arc<Policy>>, req: Request, next: Next) -> Response {
    // One Host at most (RFC 9112): with two, which one a check and a proxy read may differ.
    let one = req.headers().get_all(axum::http::header::HOST).iter().nth(1).is_none();
    if one && crate::guard::host_allowed(header(&req, "host"), &policy.allow_hosts) {
        return next.run(req).await;
    }
    tracing::warn!("HTTP: a request for host {:?} refused (DNS rebinding?)", header(&req, "host"));
    (
        StatusCode::MISDIRECTED_REQUEST,
        [(axum::http::header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        "This gateway answers for its own addresses only (--allow-host adds a name).\n",
    )
        .into_response()
}

/// A state-changing request's origin, by the rules of `guard`: `None` when it may go on.
fn forged(req: &Request, by_bearer: bool, by_cookie: bool) -> Option<&'static str> {
    use crate::guard::{changes_state, cookie_request_is_scripted, origin_of_request, Origin, CSRF_HEADER};
    if !changes_state(req.method().as_str()) {
        return None;
    }
    match origin_of_request(header(req, "origin"), header(req, "referer"), header(req, "host")) {
        Origin::Foreign => return Some("a request from another origin cannot change anything here"),
        Origin::Absent if !by_bearer => {
            return Some("a request that changes something needs its Origin, or the bearer token")
        }
        Origin::Same | Origin::Absent => {}
    }
    if by_cookie
        && !by_bearer
        && !cookie_request_is_scripted(header(req, "content-type"), header(req, CSRF_HEADER).is_some())
    {
        return Some("a browser's request that changes something needs a JSON body or the X-Myohand-Request header");
    }
    None
}

async fn require_auth(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let peer = peer_of(&req);
    let now = Instant::now();
    let bearer = header(&req, "authorization").and_then(|h| h.strip_prefix("Bearer "));
    let session = cookie(&req, &s.policy.cookie);
    let ticket = (req.uri().path() == "/api/events" && bearer.is_none() && session.is_none())
        .then(|| req.uri().query().unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("ticket=")))
        .flatten();
    if let Some(why) = forged(&req, bearer.is_some(), session.is_some()) {
        tracing::warn!("HTTP: {} {} from {peer} refused: {why}", req.method(), req.uri().path());
        return refused(StatusCode::FORBIDDEN, why);
    }
    let verdict = match (bearer, session, ticket) {
        (Some(b), _, _) => s.auth.check(peer, Some(b), now),
        (None, Some(c), _) => s.auth.check_session(peer, c, now),
        (None, None, Some(t)) => s.auth.check_ticket(peer, t, now),
        // No credential at all is not a guess: refused, not counted (a signed-out page's
        // polls must not lock the machine's own tools out).
        (None, None, None) => Verdict::Refused,
    };
    match verdict {
        Verdict::Allowed => next.run(req).await,
        Verdict::Refused => refused(
            StatusCode::UNAUTHORIZED,
            "sign in: open the link the gateway printed at its start, or give its token (Authorization: Bearer TOKEN; the event stream: ?ticket= from POST /api/tickets)",
        ),
        Verdict::Throttled(d) => throttled(d),
    }
}

/// The session cookie: `HttpOnly` (no script reads it), `SameSite=Strict` (no other site's
/// page sends it), for the whole page.
fn session_cookie(name: &str, value: &str, max_age_s: u64) -> axum::http::HeaderValue {
    axum::http::HeaderValue::from_str(&format!(
        "{name}={value}; HttpOnly; SameSite=Strict; Path=/; Max-Age={max_age_s}"
    ))
    .expect("hex and fixed text")
}

/// `GET /login?once=SECRET`: the one-time link; the cookie, and on to the page.
async fn login_link(State(s): State<AppState>, req: Request) -> Response {
    let once = req.uri().query().unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("once="));
    let Some(once) = once else {
        return axum::response::Redirect::to("/").into_response();
    };
    match s.auth.sign_in_with_link(peer_of(&req), once, Instant::now()) {
        Ok(session) => {
            let mut r = axum::response::Redirect::to("/").into_response();
            let age = crate::auth::SESSION_LIFETIME.as_secs();
            r.headers_mut().insert(axum::http::header::SET_COOKIE, session_cookie(&s.policy.cookie, &session, age));
            r.headers_mut().insert(axum::http::header::CACHE_CONTROL, axum::http::HeaderValue::from_static("no-store"));
            r
        }
        Err(Verdict::Throttled(d)) => throttled(d),
        Err(_) => (
            StatusCode::UNAUTHORIZED,
            [(axum::http::header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            "This sign-in link was used already or is not this gateway's: open the page and give the gateway's token, or restart the gateway for a new link.\n",
        )
            .into_response(),
    }
}

/// `POST /login` with `{"token": ...}`: the page's form signs in with the token.
async fn login_token(State(s): State<AppState>, req: Request) -> Response {
    if let Some(why) = forged(&req, false, true) {
        return refused(StatusCode::FORBIDDEN, why);
    }
    let peer = peer_of(&req);
    let Ok(body) = axum::body::to_bytes(req.into_body(), MAX_BODY).await else {
        return refused(StatusCode::BAD_REQUEST, "the body could not be read");
    };
    let token = serde_json::from_slice::<Json_>(&body).ok().and_then(|v| v["token"].as_str().map(str::to_string));
    let Some(token) = token else { return refused(StatusCode::BAD_REQUEST, "give {\"token\": \"...\"}") };
    match s.auth.sign_in_with_token(peer, &token, Instant::now()) {
        Ok(session) => {
            let mut r = Json(json!({ "ok": true })).into_response();
            let age = crate::auth::SESSION_LIFETIME.as_secs();
            r.headers_mut().insert(axum::http::header::SET_COOKIE, session_cookie(&s.policy.cookie, &session, age));
            r
        }
        Err(Verdict::Throttled(d)) => throttled(d),
        Err(_) => refused(StatusCode::UNAUTHORIZED, "the gateway refused this token"),
    }
}

/// `POST /logout`: the session ends and its cookie goes.
async fn logout(State(s): State<AppState>, req: Request) -> Response {
    if let Some(why) = forged(&req, false, true) {
        return refused(StatusCode::FORBIDDEN, why);
    }
    if let Some(c) = cookie(&req, &s.policy.cookie) {
        s.auth.end_session(c, Instant::now());
    }
    let mut r = Json(json!({ "ok": true })).into_response();
    r.headers_mut().insert(axum::http::header::SET_COOKIE, session_cookie(&s.policy.cookie, "", 0));
    r
}

async fn ticket(State(s): State<AppState>) -> Result<Json<Json_>, ApiError> {
    match s.auth.issue_ticket(Instant::now()) {
        Some(t) => Ok(Json(json!({ "ticket": t, "expires_in_s": crate::auth::TICKET_LIFETIME.as_secs() }))),
        None => Err(ApiError(StatusCode::SERVICE_UNAVAILABLE, json!({ "error": "too many tickets outstanding" }))),
    }
}

/// The API's routes.
pub fn router(gw: Gateway, auth: Arc<Auth>, hands: Vec<u8>) -> Router {
    router_with(gw, auth, hands, Router::new())
}

/// The API's routes and `extra` ones (the sim-only endpoint), all behind the same token,
/// throttle, timeout and body limit, with the default [`Policy`].
pub fn router_with(gw: Gateway, auth: Arc<Auth>, hands: Vec<u8>, extra: Router) -> Router {
    router_with_policy(gw, auth, hands, extra, Policy::default())
}

/// The same under `policy` (the listener's names and cookie).
pub fn router_with_policy(gw: Gateway, auth: Arc<Auth>, hands: Vec<u8>, extra: Router, policy: Policy) -> Router {
    let policy = Arc::new(policy);
    let state = AppState { gw, auth, hands, policy: policy.clone() };
    let login = Router::new()
        .route("/login", get(login_link).post(login_token))
        .route("/logout", post(logout))
        .with_state(state.clone());
    Router::new()
        .route("/api/nodes", get(nodes))
        .route("/api/emcy", get(emcy))
        .route("/api/stats", get(stats))
        .route("/api/scan", post(scan))
        .route("/api/events", get(events))
        .route("/api/tickets", post(ticket))
        .route("/api/nodes/{node}/sdo/{index}/{sub}", get(sdo_read).put(sdo_write))
        .route("/api/nodes/{node}/nmt/{cmd}", post(nmt))
        .route("/api/nodes/{node}/override", post(override_hold))
        .with_state(state.clone())
        .merge(extra)
        .layer(axum::middleware::from_fn_with_state(state, require_auth))
        // The fitting page's files carry no data: no token (the API it calls asks for it).
        .merge(crate::app::page())
        .merge(login)
        .layer(axum::middleware::from_fn_with_state(policy, require_own_host))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, REQUEST_TIMEOUT))
        .layer(tower_http::limit::RequestBodyLimitLayer::new(MAX_BODY))
}

/// Serves the API on a bound listener, with the default cap on connections (64).
pub async fn serve(listener: tokio::net::TcpListener, app: Router) -> std::io::Result<()> {
    serve_capped(listener, app, 64).await
}
/// Largest request body accepted (a write's JSON is a few hundred bytes).
pub const MAX_BODY: usize = 64 * 1024;
/// Longest a request may take to be answered (a scan of 127 ids at its longest timeout is
/// 13 s); the event stream's answer is its start, the stream itself is not bounded.
pub const REQUEST_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

/// A listener that holds at most `max` connections at once: past the cap, new ones wait in
/// the kernel's backlog until one closes (the permit goes with the connection).
pub struct CappedListener {
    inner: tokio::net::TcpListener,
    permits: Arc<tokio::sync::Semaphore>,
}

impl CappedListener {
    pub fn new(inner: tokio::net::TcpListener, max: usize) -> CappedListener {
        CappedListener { inner, permits: Arc::new(tokio::sync::Semaphore::new(max)) }
    }
}

/// A connection and its place under the cap.
pub struct CappedStream {
    stream: WriteStall<tokio::net::TcpStream>,
    _permit: tokio::sync::OwnedSemaphorePermit,
}

/// How long a write may wait for the client to take what it was sent. A client that stops
/// reading (an event stream left open in a frozen tab, or a hostile one) then loses its
/// connection, and its place under the cap with it, instead of holding both forever.
pub const WRITE_STALL: std::time::Duration = std::time::Duration::from_secs(10);

/// A stream whose writes fail once one has waited [`WRITE_STALL`] (or the limit given) for
/// the peer to read.
pub struct WriteStall<S> {
    inner: S,
    limit: std::time::Duration,
    stalled: Option<std::pin::Pin<Box<tokio::time::Sleep>>>,
}

impl<S> WriteStall<S> {
    pub fn new(inner: S, limit: std::time::Duration) -> WriteStall<S> {
        WriteStall { inner, limit, stalled: None }
    }
}

impl<S: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for WriteStall<S> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<S: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for WriteStall<S> {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        use std::future::Future;
        use std::task::Poll;
        match std::pin::Pin::new(&mut self.inner).poll_write(cx, buf) {
            Poll::Pending => {
                let limit = self.limit;
                let timer = self.stalled.get_or_insert_with(|| Box::pin(tokio::time::sleep(limit)));
                match timer.as_mut().poll(cx) {
                    Poll::Ready(()) => Poll::Ready(Err(std::io::Error::new(
                        std::io::ErrorKind::TimedOut,
                        "the client stopped reading its answers",
                    ))),
                    Poll::Pending => Poll::Pending,
                }
            }
            done => {
                self.stalled = None;
                done
            }
        }
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

impl tokio::io::AsyncRead for CappedStream {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for CappedStream {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

impl axum::serve::Listener for CappedListener {
    type Io = CappedStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (CappedStream, SocketAddr) {
        let permit = self.permits.clone().acquire_owned().await.expect("the semaphore is never closed");
        // axum's own listener: a failed accept is retried after a pause, never in a spin.
        let (stream, addr) = axum::serve::Listener::accept(&mut self.inner).await;
        (CappedStream { stream: WriteStall::new(stream, WRITE_STALL), _permit: permit }, addr)
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.inner.local_addr()
    }
}

/// The peer's address, for the throttle of failed attempts.
#[derive(Clone, Copy, Debug)]
pub struct PeerAddr(pub SocketAddr);

impl axum::extract::connect_info::Connected<axum::serve::IncomingStream<'_, CappedListener>> for PeerAddr {
    fn connect_info(s: axum::serve::IncomingStream<'_, CappedListener>) -> PeerAddr {
        PeerAddr(*s.remote_addr())
    }
}

/// How long a client may take to send a request's headers (from the connection, or from
/// the end of the previous request on a kept-alive one): a client that opens connections
/// and trickles bytes (slowloris) holds no connection slot longer.
pub const HEADER_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Serves the API on a bound listener, at most `max_connections` at once, each under
/// [`HEADER_TIMEOUT`] ([`serve_with`]).
pub async fn serve_capped(
    listener: tokio::net::TcpListener,
    app: Router,
    max_connections: usize,
) -> std::io::Result<()> {
    serve_with(listener, app, max_connections, HEADER_TIMEOUT).await
}

/// The same with the header timeout given. hyper's own connection loop rather than
/// `axum::serve`, which sets no timer, so no header-read timeout (hyper's
/// `header_read_timeout` needs one).
pub async fn serve_with(
    listener: tokio::net::TcpListener,
    app: Router,
    max_connections: usize,
    header_timeout: std::time::Duration,
) -> std::io::Result<()> {
    use tower::ServiceExt;
    let mut listener = CappedListener::new(listener, max_connections);
    loop {
        let (io, addr) = axum::serve::Listener::accept(&mut listener).await;
        let app = app.clone();
        tokio::spawn(async move {
            let service = hyper::service::service_fn(move |mut req: axum::http::Request<hyper::body::Incoming>| {
                req.extensions_mut().insert(ConnectInfo(PeerAddr(addr)));
                app.clone().oneshot(req.map(axum::body::Body::new))
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(header_timeout)
                .serve_connection(hyper_util::rt::TokioIo::new(io), service);
            // A client that vanished, timed out or spoke no HTTP: its connection ends here.
            let _ = conn.await;
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;

    /// Issue 29, item 5: a client that stops reading (the peer of a tiny pipe here) fails the
    /// write after the stall limit, on the paused clock, and not before; one that reads
    /// again in time does not.
    #[tokio::test(start_paused = true)]
    async fn a_write_to_a_client_that_stopped_reading_fails_after_the_stall_limit() {
        let (ours, mut theirs) = tokio::io::duplex(64);
        let mut s = WriteStall::new(ours, std::time::Duration::from_secs(10));
        let t0 = tokio::time::Instant::now();
        let err = s.write_all(&[0u8; 4096]).await.unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::TimedOut);
        assert_eq!(t0.elapsed(), std::time::Duration::from_secs(10), "exactly the limit");
        // A reader that keeps up: the writes go through, whatever the total time.
        let (ours, mut theirs2) = tokio::io::duplex(64);
        let mut s = WriteStall::new(ours, std::time::Duration::from_secs(10));
        let reader = tokio::spawn(async move {
            use tokio::io::AsyncReadExt;
            let mut got = 0;
            let mut b = [0u8; 32];
            while got < 4096 {
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
                got += theirs2.read(&mut b).await.unwrap();
            }
        });
        s.write_all(&[0u8; 4096]).await.unwrap();
        reader.await.unwrap();
        drop(theirs.shutdown().await);
    }
}
