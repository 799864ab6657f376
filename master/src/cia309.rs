//! CiA 309-3 ASCII gateway commands, sans-I/O: one request line parsed into a typed command,
//! and answers formatted as CANopenLinux's `canopend` gives them to `cocomm`:
//! `[1] 16 read 0x1017 0 u16` -> `[1] 1000`; `[2] 16 write 0x1017 0 u16 500` -> `[2] OK`;
//! errors `[seq] ERROR: <code> #<text>` (100-108 request errors, 0x... SDO aborts).

use myohand_wire::AbortCode;

/// Longest request accepted (a longer line is refused, never buffered without bound).
pub const MAX_LINE: usize = 512;

/// Data types of 309-3 requests: the dictionary's own, by their short names (`u16`, `vs`...).
pub use myohand_od::DataType as Type;

/// A parsed request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Command {
    Read {
        node: u8,
        index: u16,
        sub: u8,
        ty: Type,
    },
    Write {
        node: u8,
        index: u16,
        sub: u8,
        ty: Type,
        data: Vec<u8>,
    },
    /// NMT: start, stop, preop, reset node, reset communication (code as on the bus).
    Nmt {
        node: u8,
        cs: u8,
    },
    SetSdoTimeout {
        ms: u64,
    },
    /// LSS (CiA 305) as cocomm spells it: `lss_switch_glob 0|1`, `lss_set_node N`,
    /// `lss_store`, `lss_get_node`, `_lss_fastscan [TIMEOUT_MS]`.
    LssSwitchGlobal {
        configuration: bool,
    },
    LssSetNode {
        node: u8,
    },
    LssStore,
    LssGetNode,
    LssFastscan {
        timeout_ms: u64,
    },
    /// `_nodes` (this gateway's own): the nodes heard on the bus and their states.
    Nodes,
    /// `NODE _override` (this gateway's own): an operator starts a node held in
    /// pre-operational (its approved configuration not verified); logged.
    Override {
        node: u8,
    },
    Help,
}

/// A request error (309-3 codes 100-108).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RequestError {
    /// 100: request not supported.
    NotSupported,
    /// 101: syntax error.
    Syntax,
    /// 102: request not processed due to internal state.
    State,
    /// 103: time-out.
    Timeout,
    /// 106: value out of range (node, number, type).
    Range,
}

impl RequestError {
    pub fn code(self) -> u16 {
        match self {
            RequestError::NotSupported => 100,
            RequestError::Syntax => 101,
            RequestError::State => 102,
            RequestError::Timeout => 103,
            RequestError::Range => 106,
        }
    }
    pub fn text(self) -> &'static str {
        match self {
            RequestError::NotSupported => "Request not supported.",
            RequestError::Syntax => "Syntax error.",
            RequestError::State => "Request not processed due to internal state.",
            RequestError::Timeout => "Time-out.",
            RequestError::Range => "Value out of range.",
        }
    }
}

/// A number as 309-3 (and the HTTP API's paths) write them: decimal or `0x` hex.
pub fn number(s: &str) -> Option<u64> {
    myohand_od::parse_integer(s).and_then(|v| u64::try_from(v).ok())
}

fn value(ty: Type, s: &str) -> Result<Vec<u8>, RequestError> {
    let Some(size) = ty.size_bytes() else {
        // Text as is, or quoted (`"..."`, a quote inside doubled): the way to write "" too.
        return Ok(unquote_vs(s).into_bytes());
    };
    let v = myohand_od::parse_integer(s).ok_or(RequestError::Syntax)?;
    let (lo, hi) = ty.type_bounds();
    if v < lo || v > hi {
        return Err(RequestError::Range);
    }
    Ok((v as u32).to_le_bytes()[..size].to_vec())
}

/// Parses one line: `[seq] [net] node command ...`. Returns the sequence number (for the
/// answer) and the command or why it is refused.
pub fn parse(line: &str) -> (Option<u32>, Result<Command, RequestError>) {
    if line.len() > MAX_LINE {
        return (sequence(line.as_bytes()), Err(RequestError::Syntax));
    }
    let mut words = line.split_whitespace().peekable();
    let seq = match words.peek().and_then(|w| w.strip_prefix('[')).and_then(|w| w.strip_suffix(']')) {
        Some(n) => {
            let s = n.parse().ok();
            words.next();
            if s.is_none() {
                return (None, Err(RequestError::Syntax));
            }
            s
        }
        None => None,
    };
    let w: Vec<&str> = words.collect();
    let r = (|| {
        match w.as_slice() {
            ["help"] => return Ok(Command::Help),
            ["_nodes"] => return Ok(Command::Nodes),
            ["lss_switch_glob", m] => {
                return match *m {
                    "0" => Ok(Command::LssSwitchGlobal { configuration: false }),
                    "1" => Ok(Command::LssSwitchGlobal { configuration: true }),
                    _ => Err(RequestError::Syntax),
                }
            }
            ["lss_set_node", n] => {
                let n = number(n).ok_or(RequestError::Syntax)?;
                // 1-127, or 255 (back to unconfigured).
                return if (1..=127).contains(&n) || n == 255 {
                    Ok(Command::LssSetNode { node: n as u8 })
                } else {
                    Err(RequestError::Range)
                };
            }
            ["lss_store"] => return Ok(Command::LssStore),
            ["lss_get_node"] => return Ok(Command::LssGetNode),
            ["_lss_fastscan"] => return Ok(Command::LssFastscan { timeout_ms: 100 }),
            ["_lss_fastscan", t] => {
                let t = number(t).ok_or(RequestError::Syntax)?;
                return if (1..=10_000).contains(&t) {
                    Ok(Command::LssFastscan { timeout_ms: t })
                } else {
                    Err(RequestError::Range)
                };
            }
            ["set", "sdo_timeout", ms] => {
                return number(ms).map(|ms| Command::SetSdoTimeout { ms }).ok_or(RequestError::Syntax)
            }
            _ => {}
        }
        let (node, rest) = match w.split_first() {
            Some((n, rest)) => (number(n).ok_or(RequestError::Syntax)?, rest),
            None => return Err(RequestError::Syntax),
        };
        // Node 0 (every node) only for NMT commands.
        let broadcast_nmt = node == 0 && matches!(rest.first(), Some(&"start" | &"stop" | &"preop" | &"reset"));
        if !((1..=127).contains(&node) || broadcast_nmt) {
            return Err(RequestError::Range);
        }
        let node = node as u8;
        let addr = |i: &str, s: &str| -> Result<(u16, u8), RequestError> {
            let i = number(i).ok_or(RequestError::Syntax)?;
            let s = number(s).ok_or(RequestError::Syntax)?;
            if i > 0xFFFF || s > 0xFF {
                return Err(RequestError::Range);
            }
            Ok((i as u16, s as u8))
        };
        match rest {
            ["read" | "r", i, s, t] => {
                let (index, sub) = addr(i, s)?;
                let ty = Type::from_short_name(t).ok_or(RequestError::Syntax)?;
                Ok(Command::Read { node, index, sub, ty })
            }
            ["write" | "w", i, s, t, v @ ..] if !v.is_empty() => {
                let (index, sub) = addr(i, s)?;
                let ty = Type::from_short_name(t).ok_or(RequestError::Syntax)?;
                let text = v.join(" ");
                Ok(Command::Write { node, index, sub, ty, data: value(ty, &text)? })
            }
            ["start"] => Ok(Command::Nmt { node, cs: 0x01 }),
            ["stop"] => Ok(Command::Nmt { node, cs: 0x02 }),
            ["preop" | "preoperational"] => Ok(Command::Nmt { node, cs: 0x80 }),
            ["reset", "node"] => Ok(Command::Nmt { node, cs: 0x81 }),
            ["reset", "comm" | "communication"] => Ok(Command::Nmt { node, cs: 0x82 }),
            ["_override"] if node != 0 => Ok(Command::Override { node }),
            [] => Err(RequestError::Syntax),
            [cmd, ..] if ["read", "r", "write", "w", "start", "stop", "preop", "reset"].contains(cmd) => {
                Err(RequestError::Syntax)
            }
            _ => Err(RequestError::NotSupported),
        }
    })();
    (seq, r)
}

/// The sequence number a line starts with (`[seq]`, after any blanks), if it has one that
/// can be read: what an error answer carries even when the rest of the line is refused.
pub fn sequence(line: &[u8]) -> Option<u32> {
    let start = line.iter().position(|b| !b.is_ascii_whitespace())?;
    let rest = line[start..].strip_prefix(b"[")?;
    let end = rest.iter().position(|&b| b == b']')?;
    std::str::from_utf8(&rest[..end]).ok()?.parse().ok()
}

/// A line that gets an empty answer, as CANopenNode's gateway gives: blank, or a comment
/// (`#` first).
pub fn is_blank_or_comment(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

/// A line that is HTTP, not 309-3: a request line (`POST / HTTP/1.1`, or a method and a
/// path) or a header (`Host: ...`). A web page can make the browser send one to any port
/// (cross-protocol scripting, as Redis met it): the servers close such a session at once,
/// before the body's lines can run as commands. No 309-3 command looks like either: none is
/// three words ending with `HTTP/x`, and none has a colon in its first word.
pub fn looks_like_http(line: &str) -> bool {
    const METHODS: [&str; 9] = ["GET", "POST", "PUT", "DELETE", "HEAD", "OPTIONS", "PATCH", "CONNECT", "TRACE"];
    let mut words = line.split_whitespace();
    let Some(first) = words.next() else { return false };
    if first.starts_with('#') {
        return false; // a comment, answered empty
    }
    let second = words.next();
    let third = words.next();
    let token =
        |w: &str| !w.is_empty() && w.bytes().all(|b| b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b));
    // A request line is exactly METHOD TARGET VERSION (RFC 9112).
    (token(first) && third.is_some_and(|v| v.starts_with("HTTP/")) && words.next().is_none())
        || (METHODS.contains(&first) && second.is_some_and(|p| p.starts_with('/') || p.contains("://") || p == "*"))
        || line.trim_start().split_once(':').is_some_and(|(name, _)| token(name))
}

/// What the framer found in the byte stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Frame {
    /// A request line, its end of line taken off (a CR before the LF too).
    Line(String),
    /// A line longer than [`MAX_LINE`], discarded up to its end; the sequence number its
    /// start carried, if any.
    Oversized { seq: Option<u32> },
}

/// Splits a client's byte stream into request lines, within [`MAX_LINE`]: memory bounded
/// whatever the client sends, one [`Frame`] per line ended by LF.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Discarding an oversized line: the sequence number of its start.
    discarding: Option<Option<u32>>,
}

impl Framer {
    /// One byte in; a frame out when it ends a line.
    pub fn push(&mut self, b: u8) -> Option<Frame> {
        if b == b'\n' {
            if let Some(seq) = self.discarding.take() {
                return Some(Frame::Oversized { seq });
            }
            if self.buf.last() == Some(&b'\r') {
                self.buf.pop();
            }
            let line = String::from_utf8_lossy(&self.buf).into_owned();
            self.buf.clear();
            return Some(Frame::Line(line));
        }
        if self.discarding.is_none() {
            if self.buf.len() >= MAX_LINE {
                self.discarding = Some(sequence(&self.buf));
                self.buf.clear();
            } else {
                self.buf.push(b);
            }
        }
        None
    }

    /// Bytes held for the line in progress (never more than [`MAX_LINE`]).
    pub fn pending(&self) -> usize {
        self.buf.len()
    }
}

/// A visible string as a 309-3 value: in double quotes, a quote inside doubled, as
/// CANopenNode's gateway writes it. A NUL or a CR (which it drops too) is left out and a LF
/// becomes a space: no byte of a device's text may end or split the answer's line.
pub fn quote_vs(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '\0' | '\r' => {}
            '\n' => out.push(' '),
            '"' => out.push_str("\"\""),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A visible string's value from an answer or a request: quoted (`quote_vs`), or as is from
/// a gateway or a client that does not quote.
pub fn unquote_vs(s: &str) -> String {
    match s.strip_prefix('"').and_then(|t| t.strip_suffix('"')) {
        Some(inner) if s.len() >= 2 => inner.replace("\"\"", "\""),
        _ => s.to_string(),
    }
}

/// The answer's `[seq] ` (nothing without a sequence number).
pub fn prefix(seq: Option<u32>) -> String {
    seq.map(|s| format!("[{s}] ")).unwrap_or_default()
}

/// `[seq] OK`.
pub fn ok(seq: Option<u32>) -> String {
    format!("{}OK", prefix(seq))
}

/// A read's answer: the value in decimal, text quoted (`quote_vs`).
pub fn value_answer(seq: Option<u32>, ty: Type, bytes: &[u8]) -> String {
    let text = if ty == Type::VisibleString {
        quote_vs(bytes)
    } else {
        let mut b = [0u8; 4];
        let n = bytes.len().min(4);
        b[..n].copy_from_slice(&bytes[..n]);
        ty.from_raw_u32(u32::from_le_bytes(b)).to_string()
    };
    format!("{}{text}", prefix(seq))
}

/// `[seq] ERROR: 101 #Syntax error.`
pub fn request_error(seq: Option<u32>, e: RequestError) -> String {
    format!("{}ERROR: {} #{}", prefix(seq), e.code(), e.text())
}

/// The same with the gateway's own reason as the comment.
pub fn request_error_because(seq: Option<u32>, e: RequestError, why: &str) -> String {
    format!("{}ERROR: {} #{}", prefix(seq), e.code(), why.replace(['\r', '\n'], " "))
}

/// `[seq] ERROR: 0x06090011 #Sub-index does not exist.`
pub fn abort_error(seq: Option<u32>, code: AbortCode) -> String {
    format!("{}ERROR: 0x{:08X} #{}", prefix(seq), code.0, code.meaning())
}

#[cfg(test)]
mod http_tests {
    use super::*;

    #[test]
    fn http_lines_are_told_from_309_3_commands() {
        for http in [
            "POST / HTTP/1.1",
            "GET /api/nodes HTTP/1.0",
            "PUT http://127.0.0.1:60000/x HTTP/1.1",
            "OPTIONS * HTTP/1.1",
            "GET /",
            "Host: 127.0.0.1:60000",
            "Content-Type: text/plain",
            "Origin: http://evil.example",
            "sec-fetch-mode: no-cors",
            "Accept:*/*",
        ] {
            assert!(looks_like_http(http), "{http}");
        }
        for cmd in [
            "[1] 16 read 0x1017 0 u16",
            "16 write 0x2100 1 u16 400",
            "auth s3cret-token",
            "[2] 16 start",
            "help",
            "_nodes",
            "[3] set sdo_timeout 50",
            "16 write 0x1008 0 vs GET /x",
            "16 write 0x1008 0 vs HTTP/1.1",
            "",
            "# Host: a comment",
            "# a HTTP/comment",
        ] {
            assert!(!looks_like_http(cmd), "{cmd}");
        }
        // Every command the parser accepts is not HTTP.
        for line in ["[9] 16 read 0x1000 0 u32", "lss_store", "lss_switch_glob 1", "_lss_fastscan 50"] {
            assert!(parse(line).1.is_ok() && !looks_like_http(line), "{line}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn cocomm_requests_parse() {
        assert_eq!(
            parse("[1] 16 read 0x1017 0 u16"),
            (Some(1), Ok(Command::Read { node: 16, index: 0x1017, sub: 0, ty: Type::Unsigned16 }))
        );
        assert_eq!(
            parse("[2] 16 write 0x1017 0 u16 500"),
            (
                Some(2),
                Ok(Command::Write { node: 16, index: 0x1017, sub: 0, ty: Type::Unsigned16, data: vec![0xF4, 0x01] })
            )
        );
        assert_eq!(parse("[3] 16 start").1, Ok(Command::Nmt { node: 16, cs: 0x01 }));
        assert_eq!(parse("[4] 0 reset node").1, Ok(Command::Nmt { node: 0, cs: 0x81 }));
        assert_eq!(parse("[5] 16 reset comm").1, Ok(Command::Nmt { node: 16, cs: 0x82 }));
        assert_eq!(parse("[6] set sdo_timeout 500").1, Ok(Command::SetSdoTimeout { ms: 500 }));
        assert_eq!(parse("help").1, Ok(Command::Help));
        assert_eq!(parse("[3] _nodes").1, Ok(Command::Nodes));
        assert_eq!(parse("[3] _nodes 4").1, Err(RequestError::Syntax));
        assert_eq!(parse("[3] 16 _override").1, Ok(Command::Override { node: 16 }));
        assert_eq!(parse("[3] 0 _override").1, Err(RequestError::Range));
        assert_eq!(parse("[7] lss_switch_glob 1").1, Ok(Command::LssSwitchGlobal { configuration: true }));
        assert_eq!(parse("[8] lss_set_node 20").1, Ok(Command::LssSetNode { node: 20 }));
        assert_eq!(parse("[9] _lss_fastscan 50").1, Ok(Command::LssFastscan { timeout_ms: 50 }));
        assert_eq!(parse("lss_store").1, Ok(Command::LssStore));
        assert_eq!(parse("lss_set_node 200").1, Err(RequestError::Range));
        assert_eq!(parse("lss_switch_glob 2").1, Err(RequestError::Syntax));
        assert_eq!(
            parse(r#"16 w 0x2F01 0 vs "say ""hi"" twice""#).1.unwrap(),
            Command::Write {
                node: 16,
                index: 0x2F01,
                sub: 0,
                ty: Type::VisibleString,
                data: br#"say "hi" twice"#.to_vec()
            }
        );
        assert_eq!(
            parse(r#"16 w 0x2F01 0 vs """#).1.unwrap(),
            Command::Write { node: 16, index: 0x2F01, sub: 0, ty: Type::VisibleString, data: vec![] }
        );
        assert_eq!(
            parse("16 w 0x2F01 0 vs fitting 2026").1.unwrap(),
            Command::Write { node: 16, index: 0x2F01, sub: 0, ty: Type::VisibleString, data: b"fitting 2026".to_vec() }
        );
    }

    #[test]
    fn bad_requests_get_the_protocols_error_codes() {
        for (line, code) in [
            ("[1] 16 read 0x1017 0", 101),
            ("[1] 16 read 0x1017 0 u17", 101),
            ("[1] 200 read 0x1017 0 u16", 106),
            ("[1] 0 read 0x1017 0 u16", 106),
            ("[1] 16 read 0x10170 0 u16", 106),
            ("[1] 16 write 0x1017 0 u8 300", 106),
            ("[1] 16 write 0x1017 0 u16 abc", 101),
            ("[1] 16 fly away", 100),
            ("[x] 16 start", 101),
            ("", 101),
        ] {
            let (_, r) = parse(line);
            assert_eq!(r.map_err(|e| e.code()), Err(code), "{line}");
        }
        assert_eq!(parse(&"x".repeat(MAX_LINE + 1)).1, Err(RequestError::Syntax));
        assert_eq!(parse(&format!("[77] 16 read {}", "x".repeat(MAX_LINE))), (Some(77), Err(RequestError::Syntax)));
    }

    #[test]
    fn the_sequence_number_is_read_from_the_start_of_any_line() {
        assert_eq!(sequence(b"[12] 16 read 0x1017 0 u16"), Some(12));
        assert_eq!(sequence(b"  [3]16 start"), Some(3));
        assert_eq!(sequence(b"16 start"), None);
        assert_eq!(sequence(b"[x] 16 start"), None);
        assert_eq!(sequence(b"[99999999999] 16 start"), None, "not a u32");
        assert_eq!(sequence(b"[12"), None);
    }

    #[test]
    fn the_framer_gives_one_frame_per_line_and_holds_at_most_a_line() {
        let mut f = Framer::default();
        let feed = |bytes: &[u8], f: &mut Framer| bytes.iter().filter_map(|&b| f.push(b)).collect::<Vec<_>>();
        assert_eq!(
            feed(b"[1] 16 start\r\n\n# note\n", &mut f),
            vec![Frame::Line("[1] 16 start".into()), Frame::Line("".into()), Frame::Line("# note".into())]
        );
        let long = format!("[42] 16 write 0x2F01 0 vs {}\n[43] help\n", "y".repeat(3 * MAX_LINE));
        let frames = feed(long.as_bytes(), &mut f);
        assert_eq!(frames, vec![Frame::Oversized { seq: Some(42) }, Frame::Line("[43] help".into())]);
        let mut big = vec![b'z'; 10 * MAX_LINE];
        big.push(b'\n');
        assert_eq!(feed(&big, &mut f), vec![Frame::Oversized { seq: None }]);
        assert!(is_blank_or_comment("   ") && is_blank_or_comment(" # x") && !is_blank_or_comment("[1] help"));
    }

    #[test]
    fn text_answers_are_quoted_and_no_byte_of_them_ends_the_line() {
        assert_eq!(value_answer(Some(1), Type::VisibleString, b"myohand"), "[1] \"myohand\"");
        assert_eq!(quote_vs(br#"say "hi""#), r#""say ""hi""""#);
        let forged = quote_vs(b"x\r\n[2] OK\0");
        assert!(!forged.contains(['\r', '\n', '\0']), "{forged:?}");
        assert_eq!(forged, "\"x [2] OK\"");
        assert_eq!(unquote_vs(&quote_vs(br#"a "b" c"#)), r#"a "b" c"#);
        assert_eq!(unquote_vs("plain"), "plain", "another gateway's unquoted text");
        assert_eq!(unquote_vs("\"\""), "");
    }

    #[test]
    fn answers_are_formatted_as_canopend_does() {
        assert_eq!(value_answer(Some(1), Type::Unsigned16, &[0xE8, 0x03]), "[1] 1000");
        assert_eq!(value_answer(Some(2), Type::Integer16, &[0xFF, 0xFF]), "[2] -1");
        assert_eq!(ok(Some(3)), "[3] OK");
        assert_eq!(request_error(Some(4), RequestError::Syntax), "[4] ERROR: 101 #Syntax error.");
        assert!(abort_error(Some(5), AbortCode::NO_SUB).starts_with("[5] ERROR: 0x06090011 #"));
    }

    proptest! {
        #[test]
        fn any_line_parses_or_errs_without_panic(s in "\\PC{0,80}") {
            let _ = parse(&s);
        }

        /// Any bytes: one frame per LF, never more held than a line, and any text quoted
        /// and read back the same (less what cannot be on a line).
        #[test]
        fn the_framer_is_bounded_and_quoting_round_trips(bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
            let mut f = Framer::default();
            let frames = bytes.iter().filter_map(|&b| f.push(b)).count();
            prop_assert_eq!(frames, bytes.iter().filter(|&&b| b == b'\n').count());
            prop_assert!(f.pending() <= MAX_LINE);
            let text = String::from_utf8_lossy(&bytes).replace(['\0', '\r'], "").replace('\n', " ");
            let q = quote_vs(&bytes);
            prop_assert!(!q.contains(['\r', '\n']));
            prop_assert_eq!(unquote_vs(&q), text);
        }
    }
}
