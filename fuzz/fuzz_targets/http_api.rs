//! The HTTP API (`http::router_with` and the fitting page's API, `app::api`, with the
//! authentication, body limit and timeout layers) fed
//! any method, path, query, headers and body, against a running gateway core with no node on
//! its bus, on the paused clock. Invariants: no panic and never a 500 (every bad request is
//! the client's 4xx, a node that does not answer a 504 or the like); nothing but a 401,
//! 403 or 429 without the token; nothing that changes state from another page's origin;
//! every answer's body bounded; the core's queue of client frames within its bound.
#![no_main]
#[path = "common.rs"]
mod common;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::ConnectInfo;
use http_body_util::BodyExt;
use libfuzzer_sys::fuzz_target;
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::http::{router_with, PeerAddr};
use tower::ServiceExt;

/// The gateway and the API with each access mode, built once: a fresh peer address for each
/// input keeps one input's failed attempts from throttling the next (the throttle's table is
/// bounded, and forgets).
struct Rig {
    rt: tokio::runtime::Runtime,
    guarded: axum::Router,
    gw: myohand_gateway::shell::Gateway,
    next_peer: std::cell::Cell<u32>,
}

thread_local! {
    static RIG: Rig = {
        let (rt, gw) = common::gateway();
        let app = || {
            let config = myohand_gateway::app::Config { key: Some(myohand_od::table::FACTORY_KEY), profiles: None };
            rt.block_on(async { myohand_gateway::app::api(gw.clone(), vec![16], config) })
        };
        let guarded = router_with(gw.clone(), Arc::new(Auth::with_token(Token::new(TOKEN).unwrap())), vec![16], app());
        Rig { rt, guarded, gw, next_peer: std::cell::Cell::new(0) }
    };
}

const TOKEN: &str = "fuzz-token-1";
const METHODS: [&str; 6] = ["GET", "PUT", "POST", "DELETE", "PATCH", "OPTIONS"];

fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    let (mode, rest) = (data[0], &data[1..]);
    // The low bit: a request as the page's own script makes it (its origin, the custom
    // header), else one from another page.
    let own_page = mode & 1 == 1;
    let bearer = mode & 2 == 2;
    let method = METHODS[(mode >> 2) as usize % METHODS.len()];
    // The path (and query) up to the first newline, one header line after it, the body after.
    let mut parts = rest.splitn(3, |&b| b == b'\n');
    let target = String::from_utf8_lossy(parts.next().unwrap_or_default()).into_owned();
    let header = parts.next().unwrap_or_default().to_vec();
    let body = parts.next().unwrap_or_default().to_vec();
    let mut req = axum::http::Request::builder().method(method).uri(format!("/api/{target}"));
    if let Some((name, value)) = std::str::from_utf8(&header).ok().and_then(|h| h.split_once(':')) {
        req = req.header(name.trim(), value.trim());
    }
    if bearer {
        req = req.header("authorization", format!("Bearer {TOKEN}"));
    }
    req = req.header("host", "127.0.0.1:8080");
    req = if own_page {
        req.header("origin", "http://127.0.0.1:8080").header("x-myohand-request", "1")
    } else {
        req.header("origin", "http://127.0.0.1:9999")
    };
    // What hyper itself would refuse (a bad URI or header) never reaches the router.
    let Ok(mut req) = req.body(Body::from(body)) else { return };
    let (status, len) = RIG.with(|rig| {
        let n = rig.next_peer.get().wrapping_add(1);
        rig.next_peer.set(n);
        let peer = std::net::SocketAddr::from((std::net::Ipv4Addr::from(0x0A00_0000 | (n & 0x00FF_FFFF)), 40000));
        req.extensions_mut().insert(ConnectInfo(PeerAddr(peer)));
        let app = rig.guarded.clone();
        rig.rt.block_on(async {
            let resp = app.oneshot(req).await.expect("the router's error type is Infallible");
            let status = resp.status();
            // The event stream never ends: a bounded read of what it has.
            let body = tokio::time::timeout(std::time::Duration::from_millis(200), resp.into_body().collect()).await;
            (status, body.map(|b| b.map(|c| c.to_bytes().len()).unwrap_or(0)).unwrap_or(0))
        })
    });
    RIG.with(|rig| common::assert_bounded(&rig.rt, &rig.gw));
    assert_ne!(status.as_u16(), 500, "an internal error for {method} /api/{target}");
    assert!(len <= 1 << 20, "an answer of {len} bytes");
    // (A fuzzed header line may replace the Origin or add a credential: the oracle then
    // stands aside.)
    let fuzzed = String::from_utf8_lossy(&header).to_ascii_lowercase();
    let own_headers = !["origin", "referer", "cookie", "authorization", "host"].iter().any(|h| fuzzed.starts_with(h));
    if !bearer && !target.starts_with("events") && own_headers {
        assert!(
            matches!(status.as_u16(), 401 | 403 | 429 | 404 | 405),
            "served without the token: {status} for {method} /api/{target}"
        );
    }
    if !own_page && own_headers && !matches!(method, "GET" | "OPTIONS") {
        assert!(
            matches!(status.as_u16(), 403 | 404 | 405),
            "another page's {method} /api/{target} was not refused: {status}"
        );
    }
});
