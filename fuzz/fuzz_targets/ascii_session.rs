//! A CiA 309-3 session (`cia309_server::serve_connection`: the line framer, the parser and
//! every command) fed any bytes, against a running gateway core with no node on its bus, on
//! the paused clock (an SDO or LSS timeout passes at once; a session that stopped answering
//! would meet its idle timeout and close, which the count below then catches). Invariants:
//! no panic; exactly one answer line per request line, whatever the line (no answer forges a
//! line break) until the session closes, and the session closes only with an answer that
//! says so; an HTTP line always closes it, and nothing after it is answered; every answer
//! bounded in size; nothing but `auth` with the token succeeds before it is given; the core's
//! queue of client frames within its bound. The first byte's low bit sends the right `auth`
//! first, so that the commands themselves are fuzzed too.
#![no_main]
#[path = "common.rs"]
mod common;
use std::sync::Arc;

use libfuzzer_sys::fuzz_target;
use myohand_gateway::cia309_server::{serve_connection, Limits, Session};
use myohand_gateway::auth::{Auth, Token};
use myohand_master::cia309::MAX_LINE;
use myohand_gateway::shell::Gateway;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

thread_local! {
    static RIG: (tokio::runtime::Runtime, Gateway) = common::gateway();
}

const TOKEN: &str = "fuzz-token-1";

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let mut input = Vec::new();
    if mode & 1 == 1 {
        input.extend_from_slice(format!("auth {TOKEN}\n").as_bytes());
    }
    input.extend_from_slice(rest);
    let input = &input[..];
    let lines = input.iter().filter(|&&b| b == b'\n').count();
    let out = RIG.with(|(rt, gw)| {
        rt.block_on(async {
            let auth = Arc::new(Auth::with_token(Token::new(TOKEN).unwrap()));
            let session = Session::new(auth, std::net::IpAddr::from([127, 0, 0, 1]));
            let (client, server) = tokio::io::duplex(1 << 16);
            let task = tokio::spawn(serve_connection(gw.clone(), server, session, Limits::default()));
            let (mut rd, mut wr) = tokio::io::split(client);
            let write = async {
                let _ = wr.write_all(input).await;
                wr
            };
            let read = async {
                let mut out = Vec::new();
                let mut buf = [0u8; 4096];
                // Until every line is answered (the session stays open for more), or it closes.
                while out.iter().filter(|&&b| b == b'\n').count() < lines {
                    match rd.read(&mut buf).await {
                        Ok(0) | Err(_) => break,
                        Ok(n) => out.extend_from_slice(&buf[..n]),
                    }
                }
                out
            };
            let (_wr, out) = tokio::join!(write, read);
            // Ended, and its memory freed before the next input (the leak check's count).
            task.abort();
            let _ = task.await;
            out
        })
    });
    RIG.with(|(rt, gw)| common::assert_bounded(rt, gw));
    let text = String::from_utf8_lossy(&out);
    let answers: Vec<&str> = text.split_terminator('\n').collect();
    assert!(answers.len() <= lines, "at most one answer per line: {answers:?}");
    let closed = |a: &str| a.contains("the session is closed");
    if answers.len() < lines {
        assert!(answers.last().is_some_and(|a| closed(a)), "ended without saying so: {answers:?}");
    }
    let mut authenticated = false;
    let requests = input.split(|&b| b == b'\n');
    for (i, (answer, request)) in answers.iter().zip(requests).enumerate() {
        let text = String::from_utf8_lossy(request);
        if myohand_master::cia309::looks_like_http(text.trim()) {
            assert!(closed(answer) && i + 1 == answers.len(), "an HTTP line did not end the session: {answers:?}");
        }
        assert!(
            answer.ends_with('\r') && !answer[..answer.len() - 1].contains('\r'),
            "one CR LF per answer: {answer:?}"
        );
        assert!(answer.len() <= MAX_LINE + 2048, "an answer of {} bytes", answer.len());
        let request = String::from_utf8_lossy(request);
        if !authenticated && !answer.trim().is_empty() && !answer.contains("ERROR") {
            assert!(request.contains(TOKEN), "served before the token: {request:?} -> {answer:?}");
            authenticated = true;
        }
    }
});
