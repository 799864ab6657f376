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
//! With a token (required on a non-loopback address), every request needs
//! `Authorization: Bearer TOKEN` (the event stream a ticket instead); a peer that fails too
//! often is answered 429 with `Retry-After` (`auth`).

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

async fn require_auth(State(s): State<AppState>, req: Request, next: Next) -> Response {
    if !s.auth.required() {
        return next.run(req).await;
    }
    let peer =
        req.extensions().get::<ConnectInfo<PeerAddr>>().map(|c| c.0 .0.ip()).unwrap_or(IpAddr::from([0, 0, 0, 0]));
    let now = Instant::now();
    let bearer =
        req.headers().get("authorization").and_then(|h| h.to_str().ok()).and_then(|h| h.strip_prefix("Bearer "));
    let ticket = (req.uri().path() == "/api/events" && bearer.is_none())
        .then(|| req.uri().query().unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("ticket=")))
        .flatten();
    let verdict = match ticket {
        Some(t) => s.auth.check_ticket(peer, t, now),
        None => s.auth.check(peer, bearer, now),
    };
    match verdict {
        Verdict::Allowed => next.run(req).await,
        Verdict::Refused => ApiError(
            StatusCode::UNAUTHORIZED,
            json!({ "error": "a token is required (Authorization: Bearer TOKEN; the event stream: ?ticket= from POST /api/tickets)" }),
        )
        .into_response(),
        Verdict::Throttled(d) => {
            let secs = d.as_secs_f32().ceil() as u64;
            let mut r = ApiError(
                StatusCode::TOO_MANY_REQUESTS,
                json!({ "error": format!("too many failed attempts from this address: try again in {secs} s") }),
            )
            .into_response();
            r.headers_mut().insert("retry-after", axum::http::HeaderValue::from(secs));
            r
        }
    }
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
/// throttle, timeout and body limit.
pub fn router_with(gw: Gateway, auth: Arc<Auth>, hands: Vec<u8>, extra: Router) -> Router {
    let state = AppState { gw, auth, hands };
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
    stream: tokio::net::TcpStream,
    _permit: tokio::sync::OwnedSemaphorePermit,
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
        (CappedStream { stream, _permit: permit }, addr)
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
