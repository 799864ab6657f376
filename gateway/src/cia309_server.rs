//! The CiA 309-3 ASCII gateway over TCP and a Unix socket, as CANopenLinux's `canopend`
//! offers it to `cocomm`: one request per line, answers `[seq] ...\r\n`. Lines longer than
//! [`MAX_LINE`](myohand_master::cia309::MAX_LINE) are refused (and discarded up to their end), a client that does not read its
//! answers is dropped after a timeout.
//!
//! Every TCP session must begin with `auth TOKEN`, loopback included (docs/security.md):
//! before it, a valid command is told so, and anything else closes the session. A line that
//! is HTTP (a request line or a header: a web page's cross-protocol request) closes the
//! session at once on every listener, before any line of its body can run. The Unix socket's
//! file mode and group are its access control: its sessions start authenticated.

use myohand_wire::lss::LssRequest;
use std::net::IpAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use crate::auth::{Auth, Verdict};
use crate::shell::{Gateway, GatewayError};
use myohand_master::cia309::{self as ascii, Command, RequestError};

const HELP: &str = "Commands (CiA 309-3, cocomm syntax): [seq] NODE read INDEX SUB TYPE | [seq] NODE write INDEX SUB TYPE VALUE | [seq] NODE start|stop|preop|reset node|reset comm | [seq] set sdo_timeout MS | lss_switch_glob 0|1 | lss_set_node NODE | lss_store | lss_get_node | _lss_fastscan [MS] | _nodes (NODE:STATE of each node heard, `lost` when its heartbeat stopped, `held` while its approved configuration is not verified) | NODE _override (start a held node anyway; logged) | help; TYPE: b i8 i16 i32 u8 u16 u32 vs";

/// How long a client may take to accept an answer before it is dropped.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// The bounds of the 309-3 servers (`--max-connections`, `--idle-timeout-s`,
/// `--auth-timeout-s`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Sessions at once per listener; one more is told so and closed.
    pub max_connections: usize,
    /// A session that sends no line for this long is closed.
    pub idle_timeout: Duration,
    /// A session that must authenticate and has not within this long is closed.
    pub auth_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits { max_connections: 64, idle_timeout: Duration::from_secs(300), auth_timeout: Duration::from_secs(10) }
    }
}

/// Per-connection state.
pub struct Session {
    pub sdo_timeout_ms: Option<u64>,
    authenticated: bool,
    /// The access control of a TCP session (none on the Unix socket).
    auth: Option<Arc<Auth>>,
    peer: IpAddr,
}

impl Session {
    /// A TCP session from `peer`: it must authenticate first.
    pub fn new(auth: Arc<Auth>, peer: IpAddr) -> Session {
        Session { sdo_timeout_ms: None, authenticated: false, auth: Some(auth), peer }
    }

    /// A Unix-socket session: the socket's mode and group let it in.
    pub fn local() -> Session {
        Session { sdo_timeout_ms: None, authenticated: true, auth: None, peer: IpAddr::from([0, 0, 0, 0]) }
    }

    pub fn authenticated(&self) -> bool {
        self.authenticated
    }
}

/// The answer to a line, and whether the session ends after it.
#[derive(Debug, PartialEq, Eq)]
pub struct Reply {
    pub line: String,
    pub close: bool,
}

impl Reply {
    fn line(line: String) -> Reply {
        Reply { line, close: false }
    }
    fn close(line: String) -> Reply {
        Reply { line, close: true }
    }
}

fn gateway_error(seq: Option<u32>, e: GatewayError) -> String {
    use myohand_master::sdo_client::SdoError;
    match e {
        GatewayError::Sdo(SdoError::Aborted(code)) => ascii::abort_error(seq, code),
        GatewayError::Sdo(SdoError::Timeout(_)) => ascii::request_error(seq, RequestError::Timeout),
        // (Another gateway's refusal: only a client of one, never this core, says so.)
        GatewayError::Sdo(SdoError::Protocol(_) | SdoError::Gateway(_)) => {
            ascii::abort_error(seq, myohand_wire::AbortCode(0x0504_0001)) // invalid command specifier
        }
        e @ (GatewayError::Held(_) | GatewayError::NotHeld(_)) => {
            ascii::request_error_because(seq, RequestError::State, &e.to_string())
        }
        GatewayError::Submit(_) | GatewayError::Stopped => ascii::request_error(seq, RequestError::State),
    }
}

/// An LSS step's answer: `OK` (or the value), a time-out, or the node's refusal.
fn lss_answer(
    seq: Option<u32>,
    r: Result<Result<Option<[u8; 8]>, String>, GatewayError>,
    value: impl Fn(Option<[u8; 8]>) -> Option<String>,
) -> String {
    match r {
        Ok(Ok(f)) => match value(f) {
            Some(v) => format!("{}{v}", ascii::prefix(seq)),
            None => ascii::ok(seq),
        },
        Ok(Err(why)) if why.starts_with("no LSS answer") => ascii::request_error(seq, RequestError::Timeout),
        Ok(Err(why)) => format!("{}ERROR: 102 #{why}", ascii::prefix(seq)),
        Err(e) => gateway_error(seq, e),
    }
}

/// Answers one request line.
pub async fn answer(gw: &Gateway, session: &mut Session, line: &str) -> Reply {
    let trimmed = line.trim();
    if ascii::looks_like_http(trimmed) {
        tracing::warn!("309-3: an HTTP line from {}: the session is closed (a web page's request?)", session.peer);
        return Reply::close("ERROR: 102 #This is a CiA 309-3 gateway, not HTTP: the session is closed.".into());
    }
    if !session.authenticated {
        return authenticate(session, trimmed);
    }
    Reply::line(command(gw, session, trimmed).await)
}

/// The answer that closes a session which has not authenticated and sent no command.
fn not_a_command(seq: Option<u32>) -> String {
    format!("{}ERROR: 102 #Not a 309-3 command, and not authenticated: the session is closed.", ascii::prefix(seq))
}

/// A line before the session has authenticated: `auth TOKEN`, or a valid command told to
/// authenticate first; anything else closes the session.
fn authenticate(session: &mut Session, trimmed: &str) -> Reply {
    let mut w = trimmed.split_whitespace();
    let first = w.next();
    let (seq, cmd) = match first.and_then(|f| f.strip_prefix('[')).and_then(|f| f.strip_suffix(']')) {
        Some(s) => (s.parse().ok(), w.next()),
        None => (None, first),
    };
    if cmd != Some("auth") {
        let (seq, parsed) = ascii::parse(trimmed);
        return if parsed.is_ok() {
            Reply::line(format!("{}ERROR: 102 #Authentication required: send `auth TOKEN` first.", ascii::prefix(seq)))
        } else {
            Reply::close(not_a_command(seq))
        };
    }
    let given = w.next().filter(|_| w.next().is_none());
    let Some(auth) = &session.auth else {
        session.authenticated = true;
        return Reply::line(ascii::ok(seq));
    };
    Reply::line(match auth.check(session.peer, given, Instant::now()) {
        Verdict::Allowed => {
            session.authenticated = true;
            ascii::ok(seq)
        }
        Verdict::Refused => format!("{}ERROR: 102 #Authentication failed.", ascii::prefix(seq)),
        Verdict::Throttled(d) => format!(
            "{}ERROR: 102 #Too many failed attempts from this address: try again in {} s.",
            ascii::prefix(seq),
            d.as_secs_f32().ceil() as u64
        ),
    })
}

/// A command of an authenticated session.
async fn command(gw: &Gateway, session: &mut Session, trimmed: &str) -> String {
    let (seq, cmd) = ascii::parse(trimmed);
    let cmd = match cmd {
        Ok(c) => c,
        Err(e) => return ascii::request_error(seq, e),
    };
    match cmd {
        Command::Help => format!("{}{HELP}", ascii::prefix(seq)),
        Command::Nodes => match gw.nodes().await {
            Ok(mut rows) => {
                rows.sort_by_key(|r| r.node);
                // A held node shows why, in one word: verifying, or failed (the reason is in
                // /api/nodes and the config event).
                let state = |r: &crate::shell::NodeRow| match (&r.held, r.alive) {
                    (_, false) => "lost",
                    (Some(h), _) if h.starts_with("verifying") => "held(verifying)",
                    (Some(_), _) => "held(failed)",
                    (None, _) => r.state,
                };
                let list: Vec<String> = rows.iter().map(|r| format!("{}:{}", r.node, state(r))).collect();
                format!("{}{}", ascii::prefix(seq), list.join(" "))
            }
            Err(_) => ascii::request_error(seq, RequestError::NotSupported),
        },
        Command::SetSdoTimeout { ms } => {
            if !(1..=60_000).contains(&ms) {
                return ascii::request_error(seq, RequestError::Range);
            }
            session.sdo_timeout_ms = Some(ms);
            ascii::ok(seq)
        }
        Command::LssSwitchGlobal { configuration } => {
            lss_answer(seq, gw.lss_command(LssRequest::SwitchGlobal { configuration }.encode(), false).await, |_| None)
        }
        Command::LssSetNode { node } => {
            lss_answer(seq, gw.lss_command(LssRequest::ConfigureNodeId { node }.encode(), true).await, |_| None)
        }
        Command::LssStore => {
            lss_answer(seq, gw.lss_command(LssRequest::StoreConfiguration.encode(), true).await, |_| None)
        }
        Command::LssGetNode => lss_answer(seq, gw.lss_command(LssRequest::InquireNodeId.encode(), true).await, |f| {
            f.map(|f| f[1].to_string())
        }),
        Command::LssFastscan { timeout_ms } => match gw.lss_fastscan(timeout_ms).await {
            Ok(Ok(a)) => format!(
                "{}0x{:08X} 0x{:08X} 0x{:08X} 0x{:08X}",
                ascii::prefix(seq),
                a.vendor_id,
                a.product_code,
                a.revision,
                a.serial
            ),
            Ok(Err(_)) => ascii::request_error(seq, RequestError::Timeout),
            Err(e) => gateway_error(seq, e),
        },
        Command::Nmt { node, cs } => match gw.nmt(cs, node).await {
            Ok(()) => ascii::ok(seq),
            Err(e) => gateway_error(seq, e),
        },
        Command::Override { node } => match gw.override_hold(node).await {
            Ok(()) => ascii::ok(seq),
            Err(e) => gateway_error(seq, e),
        },
        Command::Read { node, index, sub, ty } => {
            let req = myohand_master::master::SdoRequest::Upload { index, sub };
            match gw.sdo(node, req, session.sdo_timeout_ms).await {
                Ok(bytes) => ascii::value_answer(seq, ty, &bytes),
                Err(e) => gateway_error(seq, e),
            }
        }
        Command::Write { node, index, sub, data, .. } => {
            let req = myohand_master::master::SdoRequest::Download { index, sub, data };
            match gw.sdo(node, req, session.sdo_timeout_ms).await {
                Ok(_) => ascii::ok(seq),
                Err(e) => gateway_error(seq, e),
            }
        }
    }
}

/// Serves one connection until it closes (or stops reading its answers).
pub async fn serve_connection<S: AsyncRead + AsyncWrite + Unpin>(
    gw: Gateway,
    mut stream: S,
    mut session: Session,
    limits: Limits,
) {
    let mut framer = ascii::Framer::default();
    let mut chunk = [0u8; 1024];
    // One timer for the session, moved on at each line (not one armed per read): the
    // authentication's deadline until the session has authenticated, then the idle time.
    let auth_deadline = tokio::time::Instant::now() + limits.auth_timeout;
    let deadline = |s: &Session| {
        if s.authenticated {
            tokio::time::Instant::now() + limits.idle_timeout
        } else {
            auth_deadline
        }
    };
    let timer = tokio::time::sleep_until(deadline(&session));
    tokio::pin!(timer);
    loop {
        let n = tokio::select! {
            r = stream.read(&mut chunk) => match r {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            },
            _ = &mut timer => {
                let why = if session.authenticated { "Idle for too long" } else { "Authentication timed out" };
                let line = format!("ERROR: 102 #{why}: the session is closed.\r\n");
                let _ = tokio::time::timeout(WRITE_TIMEOUT, stream.write_all(line.as_bytes())).await;
                return;
            }
        };
        for &b in &chunk[..n] {
            // Every line gets exactly one answer: a blank or comment line an empty one, an
            // oversized one its error with the sequence number its start carried.
            let reply = match framer.push(b) {
                None => None,
                // Before authentication, an oversized line is not a command: the end.
                Some(ascii::Frame::Oversized { seq }) if !session.authenticated => {
                    Some(Reply::close(not_a_command(seq)))
                }
                Some(ascii::Frame::Oversized { seq }) => {
                    Some(Reply::line(ascii::request_error(seq, RequestError::Syntax)))
                }
                Some(ascii::Frame::Line(line)) if ascii::is_blank_or_comment(&line) => Some(Reply::line(String::new())),
                Some(ascii::Frame::Line(line)) => Some(answer(&gw, &mut session, &line).await),
            };
            if reply.is_some() {
                timer.as_mut().reset(deadline(&session));
            }
            let Some(Reply { line: mut r, close }) = reply else { continue };
            r.push_str("\r\n");
            // Most answers go out at once; only what the socket does not take now waits,
            // under the timeout (no timer armed for the common case).
            let bytes = r.as_bytes();
            let sent = match futures_util::FutureExt::now_or_never(stream.write(bytes)) {
                Some(Ok(n)) => n,
                Some(Err(_)) => return,
                None => 0,
            };
            if sent < bytes.len() {
                match tokio::time::timeout(WRITE_TIMEOUT, stream.write_all(&bytes[sent..])).await {
                    Ok(Ok(())) => {}
                    _ => return, // a vanished or stuck client
                }
            }
            if close {
                // Nothing after this line is read: the rest of an HTTP request's body never
                // reaches the parser.
                let _ = tokio::time::timeout(WRITE_TIMEOUT, stream.shutdown()).await;
                return;
            }
        }
    }
}

/// Accepts TCP clients forever.
pub async fn serve_tcp(gw: Gateway, listener: tokio::net::TcpListener, auth: Arc<Auth>, limits: Limits) {
    let mut admit = Admission::new(limits);
    loop {
        let Some((s, peer)) = admit.accepted(listener.accept().await).await else { continue };
        let _ = s.set_nodelay(true);
        tracing::info!("309-3 client {peer}");
        admit.spawn(gw.clone(), s, Session::new(auth.clone(), peer.ip())).await;
    }
}

/// Accepts Unix-socket clients forever (file permissions are the access control).
pub async fn serve_unix(gw: Gateway, listener: tokio::net::UnixListener, limits: Limits) {
    let mut admit = Admission::new(limits);
    loop {
        let Some((s, _)) = admit.accepted(listener.accept().await).await else { continue };
        admit.spawn(gw.clone(), s, Session::local()).await;
    }
}

/// A listener's admission of sessions: the cap on sessions at once, and the wait after a
/// failed accept (out of file descriptors, say), doubling from 10 ms to 1 s, so that a
/// listener that cannot accept does not spin.
struct Admission {
    limits: Limits,
    sessions: Arc<tokio::sync::Semaphore>,
    backoff: Duration,
}

impl Admission {
    fn new(limits: Limits) -> Admission {
        let sessions = Arc::new(tokio::sync::Semaphore::new(limits.max_connections));
        Admission { limits, sessions, backoff: Duration::from_millis(10) }
    }

    /// The accepted connection, or none after the wait for a failed accept.
    async fn accepted<T>(&mut self, r: std::io::Result<T>) -> Option<T> {
        match r {
            Ok(t) => {
                self.backoff = Duration::from_millis(10);
                Some(t)
            }
            Err(e) => {
                tracing::warn!("309-3: accept failed ({e}); again in {} ms", self.backoff.as_millis());
                tokio::time::sleep(self.backoff).await;
                self.backoff = (self.backoff * 2).min(Duration::from_secs(1));
                None
            }
        }
    }

    /// Serves the session, or over the cap tells it so and closes it.
    async fn spawn<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(&self, gw: Gateway, mut s: S, session: Session) {
        let Ok(permit) = self.sessions.clone().try_acquire_owned() else {
            tracing::warn!("309-3: a session refused, the connection cap is reached");
            let line = b"ERROR: 102 #Too many sessions at once: try again later.\r\n";
            let _ = tokio::time::timeout(WRITE_TIMEOUT, s.write_all(line)).await;
            return;
        };
        let limits = self.limits;
        tokio::spawn(async move {
            serve_connection(gw, s, session, limits).await;
            drop(permit);
        });
    }
}
