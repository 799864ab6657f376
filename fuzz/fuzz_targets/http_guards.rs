//! The HTTP listener's guards (`myohand_gateway::guard`, in the router as the daemon runs
//! it) fed any `Host`, `Origin`, `Referer`, cookie, content type, custom header and method,
//! with and without the bearer token. The oracle is independent of the guards' own parsing:
//! the `url` crate (the WHATWG URL parser, as a browser reads these headers) decides what
//! host a request names and whether two origins are the same. Invariants: a request served
//! past the guards names an IP literal, `localhost` or the allowed name in its `Host`; one
//! that changes state and is served has the gateway's own origin, or no `Origin` and no
//! `Referer` and the bearer token; nothing without a credential is served; no panic.
#![no_main]
#[path = "common.rs"]
mod common;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::ConnectInfo;
use libfuzzer_sys::fuzz_target;
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::http::{router_with_policy, PeerAddr, Policy};
use tower::ServiceExt;

const TOKEN: &str = "fuzz-token-1";
const ALLOWED: &str = "hand-bench.local";
const METHODS: [&str; 5] = ["GET", "POST", "PUT", "DELETE", "OPTIONS"];

struct Rig {
    rt: tokio::runtime::Runtime,
    app: axum::Router,
    gw: myohand_gateway::shell::Gateway,
    next_peer: std::cell::Cell<u32>,
}

thread_local! {
    static RIG: Rig = {
        let (rt, gw) = common::gateway();
        let policy = Policy::for_port(8080, vec![ALLOWED.into()]);
        let app = rt.block_on(async {
            let auth = Arc::new(Auth::with_token(Token::new(TOKEN).unwrap()));
            router_with_policy(gw.clone(), auth, vec![16], axum::Router::new(), policy)
        });
        Rig { rt, app, gw, next_peer: std::cell::Cell::new(0) }
    };
}

/// The host a `Host` header names, by the URL parser: an IP address, or a domain. (A field
/// value's surrounding spaces and tabs are not part of it: RFC 9110, 5.5.)
fn oracle_host(host: &str) -> Option<url::Host> {
    let host = host.trim_matches([' ', '\t']);
    let u = url::Url::parse(&format!("http://{host}/")).ok()?;
    // The parser reads `a@b` as a user and a host: not a Host header's form.
    if !u.username().is_empty() || u.password().is_some() || u.path() != "/" || u.query().is_some() {
        return None;
    }
    u.host().map(|h| h.to_owned())
}

fn oracle_origin(url: &str) -> Option<url::Origin> {
    url::Url::parse(url).ok().map(|u| u.origin()).filter(|o| o.is_tuple())
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    let (mode, rest) = (data[0], &data[1..]);
    let method = METHODS[(mode & 7) as usize % METHODS.len()];
    let bearer = mode & 8 != 0;
    let json = mode & 16 != 0;
    let custom = mode & 32 != 0;
    // Host, Origin, Referer, Cookie: one line each.
    let mut parts = rest.splitn(5, |&b| b == b'\n').map(|p| std::str::from_utf8(p).ok());
    let host = parts.next().flatten();
    let origin = parts.next().flatten().filter(|s| !s.is_empty());
    let referer = parts.next().flatten().filter(|s| !s.is_empty());
    let cookie = parts.next().flatten().filter(|s| !s.is_empty());
    let path = if method == "GET" { "/api/stats" } else { "/api/nodes/16/nmt/start" };
    let mut req = axum::http::Request::builder().method(method).uri(path);
    for (name, value) in [("host", host), ("origin", origin), ("referer", referer), ("cookie", cookie)] {
        if let Some(v) = value {
            req = req.header(name, v);
        }
    }
    if bearer {
        req = req.header("authorization", format!("Bearer {TOKEN}"));
    }
    if json {
        req = req.header("content-type", "application/json");
    }
    if custom {
        req = req.header("x-myohand-request", "1");
    }
    // What hyper would refuse (a header value it cannot carry) never reaches the router.
    let Ok(mut req) = req.body(Body::empty()) else { return };
    let status = RIG.with(|rig| {
        let n = rig.next_peer.get().wrapping_add(1);
        rig.next_peer.set(n);
        let peer = std::net::SocketAddr::from((std::net::Ipv4Addr::from(0x0A00_0000 | (n & 0x00FF_FFFF)), 40000));
        req.extensions_mut().insert(ConnectInfo(PeerAddr(peer)));
        rig.rt.block_on(async { rig.app.clone().oneshot(req).await.expect("infallible").status().as_u16() })
    });
    RIG.with(|rig| common::assert_bounded(&rig.rt, &rig.gw));
    assert_ne!(status, 500);
    // Past the guards: anything but their refusals (and the node's own absence is a 504).
    let served = !matches!(status, 421 | 403 | 401 | 429);
    if !served {
        return;
    }
    if let Some(h) = host {
        let ok = match oracle_host(h) {
            Some(url::Host::Ipv4(_)) | Some(url::Host::Ipv6(_)) => true,
            Some(url::Host::Domain(d)) => {
                let d = d.trim_end_matches('.');
                d == "localhost" || d == ALLOWED
            }
            None => false,
        };
        assert!(ok, "served for Host {h:?}: {status}");
    }
    assert!(bearer, "served without a credential: {status} (cookie {cookie:?})");
    if method != "GET" && method != "OPTIONS" {
        let own = host.and_then(|h| oracle_origin(&format!("http://{}", h.trim_matches([' ', '\t']))));
        let from_own = |o: Option<url::Origin>| o.is_some() && o == own;
        let ok = match (origin, referer) {
            (Some(o), _) => from_own(oracle_origin(o)),
            (None, Some(r)) => from_own(oracle_origin(r)),
            (None, None) => bearer,
        };
        assert!(ok, "{method} served from Origin {origin:?} / Referer {referer:?} for Host {host:?}: {status}");
    }
});
