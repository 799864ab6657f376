//! Who may use the gateway, shared by the 309-3 and HTTP servers (docs/security.md). Sans-I/O:
//! the clock and the peer's address come in, decisions come out.
//!
//! - There is always a token: every TCP listener asks for it, loopback included (a web page
//!   in the clinician's browser and any other local program are hostile clients). Only the
//!   Unix socket, guarded by its file mode and group, needs none.
//! - The token is compared in constant time (`subtle`), and an empty one is refused at start.
//! - Failed attempts are counted per peer (an IPv4 address, an IPv6 /64: one host's whole
//!   prefix is one peer, so it cannot dodge the count by changing addresses): after
//!   [`FREE_FAILURES`], each further attempt waits twice as long as the last (1 s, 2 s, ...
//!   [`MAX_LOCKOUT`]); a success clears the count. The table is bounded ([`MAX_PEERS`]): the
//!   oldest entry goes first.
//! - A browser signs in once, by a one-time link the gateway prints at start (or with the
//!   token in the page's form), and holds an `HttpOnly`, `SameSite=Strict` session cookie
//!   from then on: no token in the page's script, storage or URL ([`Sessions`]).
//! - A non-browser client's EventSource-like stream cannot send a header, and a token in a
//!   URL ends up in logs and histories: it asks for a ticket with the token
//!   (`POST /api/tickets`) and opens the stream with that, once, within [`TICKET_LIFETIME`].

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use subtle::ConstantTimeEq;

/// Failed attempts a peer has before it must wait.
pub const FREE_FAILURES: u32 = 5;
/// The longest wait after failures.
pub const MAX_LOCKOUT: Duration = Duration::from_secs(60);
/// Peers remembered at most (a hostile client with many addresses cannot grow the table).
pub const MAX_PEERS: usize = 4096;
/// A peer's failures are forgotten after this long without one.
pub const FORGET_AFTER: Duration = Duration::from_secs(600);
/// A ticket opens one event stream within this long.
pub const TICKET_LIFETIME: Duration = Duration::from_secs(30);
/// Tickets outstanding at most.
pub const MAX_TICKETS: usize = 256;
/// A browser session lasts this long from its sign-in.
pub const SESSION_LIFETIME: Duration = Duration::from_secs(12 * 3600);
/// Browser sessions at once (the oldest ends first).
pub const MAX_SESSIONS: usize = 64;
/// A one-time sign-in link is good for this long, once.
pub const LOGIN_LINK_LIFETIME: Duration = Duration::from_secs(24 * 3600);
/// One-time sign-in links outstanding at most.
pub const MAX_LOGIN_LINKS: usize = 16;

/// The peer a failure counts against: an IPv4 address (an IPv4-mapped IPv6 one as IPv4), or
/// an IPv6 address's /64, the prefix one host or one site is given.
pub fn peer_key(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V4(_) => ip,
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let s = v6.segments();
                IpAddr::from([s[0], s[1], s[2], s[3], 0, 0, 0, 0])
            }
        },
    }
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum AuthError {
    #[error("the token is empty: give a token of at least 8 characters")]
    Empty,
    #[error("the token is shorter than 8 characters")]
    Short,
    #[error("the token contains whitespace or control characters")]
    Whitespace,
}

/// The clients' shared secret.
#[derive(Clone)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(..)") // never printed
    }
}

impl Token {
    /// A token as given (`--token`, the environment, or a file's first line with its end of
    /// line taken off).
    pub fn new(text: &str) -> Result<Token, AuthError> {
        let t = text.strip_suffix('\n').map(|t| t.strip_suffix('\r').unwrap_or(t)).unwrap_or(text);
        if t.is_empty() {
            return Err(AuthError::Empty);
        }
        if t.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err(AuthError::Whitespace);
        }
        if t.chars().count() < 8 {
            return Err(AuthError::Short);
        }
        Ok(Token(t.to_string()))
    }

    /// Whether `given` is the token, in time independent of where they differ.
    pub fn matches(&self, given: &str) -> bool {
        self.0.as_bytes().ct_eq(given.as_bytes()).into()
    }
}

/// What the throttle says of a peer's attempt.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gate {
    Open,
    /// Too many failures: try again after this long.
    Wait(Duration),
}

#[derive(Clone, Copy, Debug)]
struct Failures {
    count: u32,
    last: Instant,
}

/// Failed attempts per peer.
#[derive(Debug, Default)]
pub struct Throttle {
    peers: HashMap<IpAddr, Failures>,
}

impl Throttle {
    fn lockout(count: u32) -> Duration {
        if count < FREE_FAILURES {
            return Duration::ZERO;
        }
        let doublings = (count - FREE_FAILURES).min(16);
        Duration::from_secs(1 << doublings).min(MAX_LOCKOUT)
    }

    /// May this peer try now?
    pub fn gate(&self, peer: IpAddr, now: Instant) -> Gate {
        match self.peers.get(&peer_key(peer)) {
            Some(f) => {
                let until = f.last + Self::lockout(f.count);
                if now < until {
                    Gate::Wait(until - now)
                } else {
                    Gate::Open
                }
            }
            None => Gate::Open,
        }
    }

    /// A failed attempt.
    pub fn failed(&mut self, peer: IpAddr, now: Instant) {
        let peer = peer_key(peer);
        self.peers.retain(|_, f| now.saturating_duration_since(f.last) < FORGET_AFTER);
        if !self.peers.contains_key(&peer) && self.peers.len() >= MAX_PEERS {
            if let Some(oldest) = self.peers.iter().min_by_key(|(_, f)| f.last).map(|(p, _)| *p) {
                self.peers.remove(&oldest);
            }
        }
        let f = self.peers.entry(peer).or_insert(Failures { count: 0, last: now });
        f.count = f.count.saturating_add(1);
        f.last = now;
    }

    /// A successful one: the count starts again.
    pub fn succeeded(&mut self, peer: IpAddr) {
        self.peers.remove(&peer_key(peer));
    }

    pub fn peers(&self) -> usize {
        self.peers.len()
    }
}

/// 128 random bits from the operating system, in hex.
fn random_hex() -> Option<String> {
    let mut b = [0u8; 16];
    getrandom::fill(&mut b).ok()?;
    Some(hex::encode(b))
}

/// Single-use secrets that expire: the event stream's tickets, the sign-in links, the
/// browser sessions. Bounded: past `max`, the oldest goes (sessions) or none is issued.
#[derive(Debug)]
struct Secrets {
    issued: HashMap<String, Instant>,
    lifetime: Duration,
    max: usize,
}

impl Secrets {
    fn new(lifetime: Duration, max: usize) -> Secrets {
        Secrets { issued: HashMap::new(), lifetime, max }
    }

    fn expire(&mut self, now: Instant) {
        let lifetime = self.lifetime;
        self.issued.retain(|_, t| now.saturating_duration_since(*t) < lifetime);
    }

    /// A new secret; when full, the oldest makes room if `evict`, else none is issued.
    fn issue(&mut self, now: Instant, evict: bool) -> Option<String> {
        self.expire(now);
        if self.issued.len() >= self.max {
            let oldest = self.issued.iter().min_by_key(|(_, t)| **t).map(|(k, _)| k.clone())?;
            if !evict {
                return None;
            }
            self.issued.remove(&oldest);
        }
        let s = random_hex()?;
        self.issued.insert(s.clone(), now);
        Some(s)
    }

    /// Whether `s` is a live secret, found in time independent of how it differs from the
    /// others; `take` uses it up.
    fn find(&mut self, s: &str, now: Instant, take: bool) -> bool {
        self.expire(now);
        let hit = self.issued.keys().find(|k| bool::from(k.as_bytes().ct_eq(s.as_bytes()))).cloned();
        match hit {
            Some(k) if take => self.issued.remove(&k).is_some(),
            Some(_) => true,
            None => false,
        }
    }
}

/// The browser sessions and the one-time sign-in links that open them.
#[derive(Debug)]
pub struct Sessions {
    sessions: Secrets,
    links: Secrets,
}

impl Default for Sessions {
    fn default() -> Sessions {
        Sessions {
            sessions: Secrets::new(SESSION_LIFETIME, MAX_SESSIONS),
            links: Secrets::new(LOGIN_LINK_LIFETIME, MAX_LOGIN_LINKS),
        }
    }
}

/// Single-use tickets for the event stream.
#[derive(Debug)]
pub struct Tickets(Secrets);

impl Default for Tickets {
    fn default() -> Tickets {
        Tickets(Secrets::new(TICKET_LIFETIME, MAX_TICKETS))
    }
}

impl Tickets {
    /// A new ticket (128 random bits, hex), or none when too many are outstanding.
    pub fn issue(&mut self, now: Instant) -> Option<String> {
        self.0.issue(now, false)
    }

    /// Uses a ticket: true once, within its lifetime.
    pub fn redeem(&mut self, ticket: &str, now: Instant) -> bool {
        self.0.find(ticket, now, true)
    }
}

/// The gateway's access control: the token, and the throttle, tickets and browser sessions
/// every server shares.
#[derive(Debug)]
pub struct Auth {
    token: Token,
    throttle: Mutex<Throttle>,
    tickets: Mutex<Tickets>,
    sessions: Mutex<Sessions>,
}

/// The outcome of one attempt with a credential.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Allowed,
    Refused,
    /// Not even tried: the peer failed too often.
    Throttled(Duration),
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Auth {
    pub fn with_token(token: Token) -> Auth {
        Auth { token, throttle: Mutex::default(), tickets: Mutex::default(), sessions: Mutex::new(Sessions::default()) }
    }

    /// One attempt by `peer` with a secret, under the throttle: `ok` says whether it is good.
    fn attempt(&self, peer: IpAddr, now: Instant, ok: impl FnOnce() -> bool) -> Verdict {
        let mut th = locked(&self.throttle);
        if let Gate::Wait(d) = th.gate(peer, now) {
            return Verdict::Throttled(d);
        }
        if ok() {
            th.succeeded(peer);
            Verdict::Allowed
        } else {
            th.failed(peer, now);
            Verdict::Refused
        }
    }

    /// One attempt by `peer` with `given` (none: no credential at all, a failure too).
    pub fn check(&self, peer: IpAddr, given: Option<&str>, now: Instant) -> Verdict {
        self.attempt(peer, now, || given.is_some_and(|g| self.token.matches(g)))
    }

    /// A ticket for the event stream (the caller has authenticated).
    pub fn issue_ticket(&self, now: Instant) -> Option<String> {
        locked(&self.tickets).issue(now)
    }

    /// One attempt with a ticket: counted by the throttle as a token attempt is.
    pub fn check_ticket(&self, peer: IpAddr, ticket: &str, now: Instant) -> Verdict {
        self.attempt(peer, now, || locked(&self.tickets).redeem(ticket, now))
    }

    /// A one-time sign-in link's secret (the gateway prints the link at start), or none
    /// while too many are outstanding.
    pub fn issue_login_link(&self, now: Instant) -> Option<String> {
        locked(&self.sessions).links.issue(now, false)
    }

    /// A sign-in with a one-time link's secret, used up: a new session's secret (the
    /// cookie's value), or why not.
    pub fn sign_in_with_link(&self, peer: IpAddr, link: &str, now: Instant) -> Result<String, Verdict> {
        let verdict = self.attempt(peer, now, || locked(&self.sessions).links.find(link, now, true));
        self.open_session(verdict, now)
    }

    /// A sign-in with the token itself (the page's form): a new session's secret.
    pub fn sign_in_with_token(&self, peer: IpAddr, token: &str, now: Instant) -> Result<String, Verdict> {
        let verdict = self.check(peer, Some(token), now);
        self.open_session(verdict, now)
    }

    fn open_session(&self, verdict: Verdict, now: Instant) -> Result<String, Verdict> {
        match verdict {
            // The oldest session ends when there are too many.
            Verdict::Allowed => locked(&self.sessions).sessions.issue(now, true).ok_or(Verdict::Refused),
            v => Err(v),
        }
    }

    /// One request with a session cookie's value: counted by the throttle as a token is.
    pub fn check_session(&self, peer: IpAddr, session: &str, now: Instant) -> Verdict {
        self.attempt(peer, now, || locked(&self.sessions).sessions.find(session, now, false))
    }

    /// Signs a session out.
    pub fn end_session(&self, session: &str, now: Instant) {
        locked(&self.sessions).sessions.find(session, now, true);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ip(n: u8) -> IpAddr {
        IpAddr::from([10, 0, 0, n])
    }

    #[test]
    fn a_token_must_be_something_and_is_matched_whole() {
        assert_eq!(Token::new("").unwrap_err(), AuthError::Empty);
        assert_eq!(Token::new("\n").unwrap_err(), AuthError::Empty);
        assert_eq!(Token::new("short").unwrap_err(), AuthError::Short);
        assert_eq!(Token::new("with space").unwrap_err(), AuthError::Whitespace);
        let t = Token::new("s3cret-token\r\n").unwrap();
        assert!(t.matches("s3cret-token"));
        for wrong in ["", "s3cret-toke", "s3cret-token ", "S3cret-token", "s3cret-token\n"] {
            assert!(!t.matches(wrong), "{wrong:?}");
        }
        assert_eq!(format!("{t:?}"), "Token(..)", "never printed");
    }

    #[test]
    fn failures_lock_a_peer_out_for_longer_each_time_and_a_success_clears_them() {
        let auth = Auth::with_token(Token::new("s3cret-token").unwrap());
        let t0 = Instant::now();
        for _ in 0..FREE_FAILURES {
            assert_eq!(auth.check(ip(1), Some("guess"), t0), Verdict::Refused);
        }
        // Locked out: even the right token is not tried, and another peer is not affected.
        assert_eq!(auth.check(ip(1), Some("s3cret-token"), t0), Verdict::Throttled(Duration::from_secs(1)));
        assert_eq!(auth.check(ip(2), Some("s3cret-token"), t0), Verdict::Allowed);
        let t1 = t0 + Duration::from_secs(1);
        assert_eq!(auth.check(ip(1), Some("guess"), t1), Verdict::Refused);
        assert_eq!(
            auth.check(ip(1), None, t1 + Duration::from_millis(1500)),
            Verdict::Throttled(Duration::from_millis(500))
        );
        let t2 = t1 + Duration::from_secs(2);
        assert_eq!(auth.check(ip(1), Some("s3cret-token"), t2), Verdict::Allowed);
        assert_eq!(auth.check(ip(1), Some("guess"), t2), Verdict::Refused, "counted from zero again");
        assert_eq!(auth.check(ip(1), Some("s3cret-token"), t2), Verdict::Allowed);
        // No credential at all is a failure too.
        for _ in 0..FREE_FAILURES {
            assert_eq!(auth.check(ip(3), None, t0), Verdict::Refused);
        }
        assert!(matches!(auth.check(ip(3), Some("s3cret-token"), t0), Verdict::Throttled(_)));
    }

    #[test]
    fn one_ipv6_prefix_is_one_peer_and_a_mapped_ipv4_address_is_its_ipv4_one() {
        let auth = Auth::with_token(Token::new("s3cret-token").unwrap());
        let t0 = Instant::now();
        // Each failure from another address of the same /64: still one peer.
        for i in 0..FREE_FAILURES as u16 {
            let a = IpAddr::from([0x2001, 0xdb8, 1, 2, i, 0xbeef, i * 7, i + 1]);
            assert_eq!(auth.check(a, Some("guess"), t0), Verdict::Refused);
        }
        let same_prefix = IpAddr::from([0x2001, 0xdb8, 1, 2, 0xffff, 1, 2, 3]);
        assert!(matches!(auth.check(same_prefix, Some("s3cret-token"), t0), Verdict::Throttled(_)));
        let next_prefix = IpAddr::from([0x2001, 0xdb8, 1, 3, 0, 0, 0, 1]);
        assert_eq!(auth.check(next_prefix, Some("s3cret-token"), t0), Verdict::Allowed);
        // ::ffff:10.0.0.9 is 10.0.0.9.
        for _ in 0..FREE_FAILURES {
            auth.check("::ffff:10.0.0.9".parse().unwrap(), None, t0);
        }
        assert!(matches!(auth.check(ip(9), Some("s3cret-token"), t0), Verdict::Throttled(_)));
        assert_eq!(peer_key("::ffff:10.0.0.9".parse().unwrap()), ip(9));
    }

    #[test]
    fn a_sign_in_link_opens_one_session_once_and_a_session_holds_until_it_ends() {
        let auth = Auth::with_token(Token::new("s3cret-token").unwrap());
        let t0 = Instant::now();
        let link = auth.issue_login_link(t0).unwrap();
        let session = auth.sign_in_with_link(ip(1), &link, t0).unwrap();
        assert_ne!(session, link);
        assert_eq!(auth.sign_in_with_link(ip(1), &link, t0), Err(Verdict::Refused), "once");
        assert_eq!(auth.check_session(ip(1), &session, t0), Verdict::Allowed);
        assert_eq!(auth.check_session(ip(1), &link, t0), Verdict::Refused, "a link is not a session");
        assert_eq!(auth.check_session(ip(1), &session, t0 + SESSION_LIFETIME), Verdict::Refused, "expired");
        // With the token itself; a wrong one opens nothing.
        let s2 = auth.sign_in_with_token(ip(2), "s3cret-token", t0).unwrap();
        assert_eq!(auth.sign_in_with_token(ip(2), "wrong-token", t0), Err(Verdict::Refused));
        auth.end_session(&s2, t0);
        assert_eq!(auth.check_session(ip(2), &s2, t0), Verdict::Refused, "signed out");
        // Links are bounded; sessions too, the oldest ending first.
        let auth = Auth::with_token(Token::new("s3cret-token").unwrap());
        for _ in 0..MAX_LOGIN_LINKS {
            assert!(auth.issue_login_link(t0).is_some());
        }
        assert!(auth.issue_login_link(t0).is_none());
        let first = auth.sign_in_with_token(ip(3), "s3cret-token", t0).unwrap();
        for i in 0..MAX_SESSIONS as u32 {
            auth.sign_in_with_token(ip(3), "s3cret-token", t0 + Duration::from_millis(1 + i as u64)).unwrap();
        }
        assert_eq!(auth.check_session(ip(3), &first, t0 + Duration::from_secs(1)), Verdict::Refused, "evicted");
    }

    #[test]
    fn the_lockout_never_passes_its_ceiling() {
        let mut th = Throttle::default();
        let mut now = Instant::now();
        for _ in 0..100 {
            th.failed(ip(1), now);
            match th.gate(ip(1), now) {
                Gate::Wait(d) => assert!(d <= MAX_LOCKOUT),
                Gate::Open => {}
            }
            now += MAX_LOCKOUT;
        }
        assert_eq!(th.gate(ip(1), now - MAX_LOCKOUT), Gate::Wait(MAX_LOCKOUT));
        assert_eq!(th.gate(ip(1), now), Gate::Open);
    }

    #[test]
    fn a_ticket_opens_once_and_only_within_its_lifetime() {
        let auth = Auth::with_token(Token::new("s3cret-token").unwrap());
        let t0 = Instant::now();
        let a = auth.issue_ticket(t0).unwrap();
        let b = auth.issue_ticket(t0).unwrap();
        assert_ne!(a, b);
        assert_eq!(a.len(), 32);
        assert_eq!(auth.check_ticket(ip(1), &a, t0), Verdict::Allowed);
        assert_eq!(auth.check_ticket(ip(1), &a, t0), Verdict::Refused, "once");
        assert_eq!(auth.check_ticket(ip(1), &b, t0 + TICKET_LIFETIME), Verdict::Refused, "expired");
        let mut t = Tickets::default();
        for _ in 0..MAX_TICKETS {
            assert!(t.issue(t0).is_some());
        }
        assert!(t.issue(t0).is_none(), "bounded");
        assert!(t.issue(t0 + TICKET_LIFETIME).is_some(), "the expired ones make room");
    }

    proptest! {
        /// Any attempts from any of many peers: the table stays bounded, and a peer under
        /// its free failures is never held back.
        #[test]
        fn the_throttle_is_bounded_and_fair(attempts in proptest::collection::vec((any::<u16>(), any::<bool>(), 0u64..5000), 1..400)) {
            let mut th = Throttle::default();
            let t0 = Instant::now();
            let mut count: HashMap<IpAddr, u32> = HashMap::new();
            let mut now = t0;
            for (peer, ok, dt) in attempts {
                now += Duration::from_millis(dt);
                let p = IpAddr::from([10, 0, (peer >> 8) as u8, peer as u8]);
                if count.get(&p).copied().unwrap_or(0) < FREE_FAILURES && th.peers() < MAX_PEERS {
                    prop_assert_eq!(th.gate(p, now), Gate::Open);
                }
                if ok { th.succeeded(p); count.remove(&p); } else { th.failed(p, now); *count.entry(p).or_default() += 1; }
                prop_assert!(th.peers() <= MAX_PEERS);
            }
        }
    }
}
