//! Who may use the gateway, shared by the 309-3 and HTTP servers. Sans-I/O: the clock and
//! the peer's address come in, decisions come out.
//!
//! - The token is compared in constant time (`subtle`), and an empty one is refused at start.
//! - Failed attempts are counted per peer address: after [`FREE_FAILURES`], each further
//!   attempt waits twice as long as the last (1 s, 2 s, ... [`MAX_LOCKOUT`]); a success
//!   clears the count. The table is bounded ([`MAX_PEERS`]): the oldest entry goes first.
//! - A browser's EventSource cannot send a header, and a token in a URL ends up in logs and
//!   histories: it asks for a ticket with the token (`POST /api/tickets`) and opens the
//!   stream with that, once, within [`TICKET_LIFETIME`].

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
        match self.peers.get(&peer) {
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
        self.peers.remove(&peer);
    }

    pub fn peers(&self) -> usize {
        self.peers.len()
    }
}

/// Single-use tickets for the event stream.
#[derive(Debug, Default)]
pub struct Tickets {
    issued: HashMap<String, Instant>,
}

impl Tickets {
    /// A new ticket (128 random bits, hex), or none when too many are outstanding.
    pub fn issue(&mut self, now: Instant) -> Option<String> {
        self.issued.retain(|_, t| now.saturating_duration_since(*t) < TICKET_LIFETIME);
        if self.issued.len() >= MAX_TICKETS {
            return None;
        }
        let mut b = [0u8; 16];
        getrandom::fill(&mut b).ok()?;
        let t = hex::encode(b);
        self.issued.insert(t.clone(), now);
        Some(t)
    }

    /// Uses a ticket: true once, within its lifetime.
    pub fn redeem(&mut self, ticket: &str, now: Instant) -> bool {
        match self.issued.remove(ticket) {
            Some(t) => now.saturating_duration_since(t) < TICKET_LIFETIME,
            None => false,
        }
    }
}

/// The gateway's access control: the token (none on loopback-only listeners) and the
/// throttle and tickets every server shares.
#[derive(Debug, Default)]
pub struct Auth {
    token: Option<Token>,
    throttle: Mutex<Throttle>,
    tickets: Mutex<Tickets>,
}

/// The outcome of one attempt with a credential.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Allowed,
    Refused,
    /// Not even tried: the peer failed too often.
    Throttled(Duration),
}

impl Auth {
    /// Open to every client (loopback listeners only).
    pub fn open() -> Auth {
        Auth::default()
    }

    pub fn with_token(token: Token) -> Auth {
        Auth { token: Some(token), ..Auth::default() }
    }

    /// Whether clients must authenticate.
    pub fn required(&self) -> bool {
        self.token.is_some()
    }

    /// One attempt by `peer` with `given` (none: no credential at all, which counts as a
    /// failure only when a token is required).
    pub fn check(&self, peer: IpAddr, given: Option<&str>, now: Instant) -> Verdict {
        let Some(token) = &self.token else { return Verdict::Allowed };
        let mut th = self.throttle.lock().unwrap_or_else(|e| e.into_inner());
        if let Gate::Wait(d) = th.gate(peer, now) {
            return Verdict::Throttled(d);
        }
        if given.is_some_and(|g| token.matches(g)) {
            th.succeeded(peer);
            Verdict::Allowed
        } else {
            th.failed(peer, now);
            Verdict::Refused
        }
    }

    /// A ticket for the event stream (the caller has authenticated).
    pub fn issue_ticket(&self, now: Instant) -> Option<String> {
        self.tickets.lock().unwrap_or_else(|e| e.into_inner()).issue(now)
    }

    /// One attempt with a ticket: counted by the throttle as a token attempt is.
    pub fn check_ticket(&self, peer: IpAddr, ticket: &str, now: Instant) -> Verdict {
        if self.token.is_none() {
            return Verdict::Allowed;
        }
        let mut th = self.throttle.lock().unwrap_or_else(|e| e.into_inner());
        if let Gate::Wait(d) = th.gate(peer, now) {
            return Verdict::Throttled(d);
        }
        if self.tickets.lock().unwrap_or_else(|e| e.into_inner()).redeem(ticket, now) {
            Verdict::Allowed
        } else {
            th.failed(peer, now);
            Verdict::Refused
        }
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
        // Without a token everything is allowed and nothing is counted.
        let open = Auth::open();
        assert_eq!(open.check(ip(3), None, t0), Verdict::Allowed);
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
