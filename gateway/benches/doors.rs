//! What the doors' checks (issue 29) cost a client's read, in one run on this machine:
//! the median round trip of a 309-3 SDO read and of an HTTP SDO read of the simulated hand
//! (the gateway as the daemon runs it, on the in-process bus), beside the CPU time of the
//! work the checks add to each: per 309-3 line, the HTTP-line test; per HTTP request, the
//! `Host` and `Origin` rules, the cookie lookup and the token's check under the throttle
//! (which loopback requests skipped before). The added work is timed over a million calls,
//! not as the difference of two noisy round trips: that difference would be below their
//! spread. Prints both and their ratio; the goal is under 2 %.
//!
//! `cargo bench -p myohand-gateway --bench doors`

use std::io::{BufRead, BufReader, Read, Write};
use std::sync::Arc;
use std::time::{Duration, Instant};

use myohand_bus::canbus::Hub;
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::shell::{Gateway, Options};
use myohand_gateway::{cia309_server, guard, http};

const TOKEN: &str = "bench-token-1";
const READS: usize = 2000;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The CPU time of one call of `f`, ns, over `n` calls.
fn per_call_ns(n: u32, mut f: impl FnMut(u32)) -> f64 {
    let t = Instant::now();
    for i in 0..n {
        f(i);
    }
    t.elapsed().as_nanos() as f64 / n as f64
}

fn main() {
    let hub = Hub::new(1_000_000);
    let hand = myohand_sim::serve::Background::on_bus(myohand_sim::serve::Options::hand(16, 7), hub.port());
    let auth = Arc::new(Auth::with_token(Token::new(TOKEN).unwrap()));
    let ascii = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let web = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let (ascii_addr, web_addr) = (ascii.local_addr().unwrap(), web.local_addr().unwrap());
    let a2 = auth.clone();
    let server = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap(); // as the daemon
        rt.block_on(async move {
            let h = hub.clone();
            let gw = Gateway::spawn(Options::default(), move || Ok(h.async_port()));
            ascii.set_nonblocking(true).unwrap();
            web.set_nonblocking(true).unwrap();
            let l = tokio::net::TcpListener::from_std(ascii).unwrap();
            tokio::spawn(cia309_server::serve_tcp(gw.clone(), l, a2.clone(), Default::default()));
            let l = tokio::net::TcpListener::from_std(web).unwrap();
            let app =
                http::router_with_policy(gw, a2, vec![16], axum::Router::new(), http::Policy::for_port(0, vec![]));
            http::serve(l, app).await
        })
    });
    std::thread::sleep(Duration::from_millis(800)); // the hand booted and started

    // 309-3: one authenticated session, reads paced (the clients' share of the bus).
    let s = std::net::TcpStream::connect(ascii_addr).unwrap();
    s.set_nodelay(true).unwrap();
    let mut r = BufReader::new(s);
    let mut line = String::new();
    r.get_mut().write_all(format!("auth {TOKEN}\n").as_bytes()).unwrap();
    r.read_line(&mut line).unwrap();
    assert_eq!(line, "OK\r\n");
    let mut ascii_us = vec![];
    for i in 0..READS + 50 {
        line.clear();
        let t = Instant::now();
        r.get_mut().write_all(format!("[{i}] 16 read 0x1018 4 u32\n").as_bytes()).unwrap();
        r.read_line(&mut line).unwrap();
        assert_eq!(line.trim_end(), format!("[{i}] 7"));
        if i >= 50 {
            ascii_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    // HTTP: one kept-alive connection, the browser's headers, the bearer token.
    let host = format!("127.0.0.1:{}", web_addr.port());
    let req = format!(
        "GET /api/nodes/16/sdo/0x1018/4 HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {TOKEN}\r\nOrigin: http://{host}\r\nReferer: http://{host}/\r\nCookie: theme=dark; myohand_session_0=0\r\n\r\n"
    );
    let s = std::net::TcpStream::connect(web_addr).unwrap();
    s.set_nodelay(true).unwrap();
    let mut r = BufReader::new(s);
    let mut http_us = vec![];
    for i in 0..READS + 50 {
        let t = Instant::now();
        r.get_mut().write_all(req.as_bytes()).unwrap();
        let mut len = 0usize;
        loop {
            line.clear();
            r.read_line(&mut line).unwrap();
            if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                len = v.trim().parse().unwrap();
            }
            if line == "\r\n" {
                break;
            }
        }
        let mut body = vec![0u8; len];
        r.read_exact(&mut body).unwrap();
        assert!(String::from_utf8_lossy(&body).contains("\"value\":7"), "{}", String::from_utf8_lossy(&body));
        if i >= 50 {
            http_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    // The checks' own work, per request, on the same headers.
    let cmd = "[1234] 16 read 0x1018 4 u32";
    let ascii_check_ns = per_call_ns(1_000_000, |_| {
        std::hint::black_box(myohand_master::cia309::looks_like_http(std::hint::black_box(cmd)));
    });
    let origin = format!("http://{host}");
    let referer = format!("http://{host}/");
    let cookie = "theme=dark; myohand_session_0=0";
    let now = Instant::now();
    let peer = std::net::IpAddr::from([127, 0, 0, 1]);
    let http_check_ns = per_call_ns(1_000_000, |_| {
        let h = std::hint::black_box(host.as_str());
        // Each as a state-changing request needs them, none skipped.
        let ok = (
            guard::host_allowed(Some(h), &[]),
            guard::changes_state(std::hint::black_box("POST")),
            guard::origin_of_request(Some(&origin), Some(&referer), Some(h)),
            guard::cookie_request_is_scripted(Some("application/json"), false),
        );
        let c = cookie
            .split(';')
            .find_map(|kv| kv.trim().strip_prefix("myohand_session_0").and_then(|v| v.strip_prefix('=')));
        std::hint::black_box((ok, c, auth.check(peer, Some(TOKEN), now)));
    });
    let (a, h) = (median(ascii_us), median(http_us));
    println!("309-3 SDO read, median of {READS}: {a:.1} us; the HTTP-line check per line: {ascii_check_ns:.1} ns: {:.3} % of the read (goal < 2 %)", ascii_check_ns / 10.0 / a);
    println!("HTTP SDO read, median of {READS}: {h:.1} us; Host, Origin, cookie and token checks per request: {http_check_ns:.1} ns: {:.3} % of the read (goal < 2 %)", http_check_ns / 10.0 / h);
    drop(hand);
    drop(server);
}
