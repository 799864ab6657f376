//! can-utils' `candump -l` log format: `(1436509052.249713) vcan0 123#DEADBEEF`. Logs written
//! here replay with `canplayer`; logs from `candump -l` (or `-L`) replay here with their
//! timing. Parsing is strict: a malformed line is an error naming the line, never a guess.

use myohand_wire::CanFrame;

/// One logged frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Entry {
    /// Time of the frame (us since the epoch, or since the start of a simulation).
    pub t_us: u64,
    pub frame: CanFrame,
}

/// Why a line is not a candump log line.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {why} (`{text}`)")]
pub struct ParseError {
    pub line: usize,
    pub why: &'static str,
    pub text: String,
}

/// Formats one line (interface name as given, `vcan0` by default in the tools).
pub fn format_line(e: &Entry, iface: &str) -> String {
    let (t, id, data) = (e.t_us, e.frame.id(), hex::encode_upper(e.frame.data()));
    format!("({}.{:06}) {iface} {id:03X}#{data}", t / 1_000_000, t % 1_000_000)
}

/// Parses one line. Extended-id, remote and CAN FD frames are reported as not supported
/// (`Ok(None)`): they are not CANopen traffic of this bus.
pub fn parse_line(text: &str, line: usize) -> Result<Option<Entry>, ParseError> {
    let err = |why| ParseError { line, why, text: text.chars().take(80).collect() };
    let t = text.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    let rest = t.strip_prefix('(').ok_or_else(|| err("no `(time)` at the start"))?;
    let (time, rest) = rest.split_once(')').ok_or_else(|| err("the time is not closed by `)`"))?;
    let (secs, micros) = time.split_once('.').ok_or_else(|| err("the time has no `.`"))?;
    if micros.len() != 6
        || !micros.bytes().all(|b| b.is_ascii_digit())
        || secs.is_empty()
        || !secs.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(err("the time is not seconds.microseconds"));
    }
    let secs: u64 = secs.parse().map_err(|_| err("the time is out of range"))?;
    let t_us = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros.parse::<u64>().unwrap_or(0)))
        .ok_or_else(|| err("the time is out of range"))?;
    let mut words = rest.split_whitespace();
    let _iface = words.next().ok_or_else(|| err("no interface name"))?;
    let frame = words.next().ok_or_else(|| err("no frame"))?;
    let (id, data) = frame.split_once('#').ok_or_else(|| err("the frame has no `#`"))?;
    if data.starts_with('#') || data.starts_with('R') || id.len() == 8 {
        return Ok(None); // CAN FD, remote or extended: not this bus's traffic
    }
    if id.len() != 3 {
        return Err(err("the identifier is not 3 (or 8) hex digits"));
    }
    let id = u16::from_str_radix(id, 16).map_err(|_| err("the identifier is not hexadecimal"))?;
    if data.len() % 2 != 0 || data.len() > 16 {
        return Err(err("the data is not 0 to 8 bytes of hex"));
    }
    // (A character of more than one byte once cut inside by a hand-written slicing in twos:
    // found by fuzz/candump, it panicked.)
    let bytes = hex::decode(data).map_err(|_| err("the data is not hexadecimal"))?;
    let frame = CanFrame::new(id, &bytes).ok_or_else(|| err("the identifier is above 0x7FF"))?;
    Ok(Some(Entry { t_us, frame }))
}

/// Parses a whole log.
pub fn parse(text: &str) -> Result<Vec<Entry>, ParseError> {
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if let Some(e) = parse_line(l, i + 1)? {
            out.push(e);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// What fuzz/candump found: data of an even byte length with a character of two bytes
    /// in it panicked when cut in twos.
    #[test]
    fn data_that_is_not_ascii_hex_is_an_error_not_a_panic() {
        let e = parse_line("(1.000000) vcan0 123#DEADB\u{13a}F", 4).unwrap_err();
        assert_eq!((e.line, e.why), (4, "the data is not hexadecimal"));
        assert!(parse("(1.000000) vcan0 123#DEADBEEF\n(1.000001) vcan0 123#\u{e9}\u{e9}").is_err());
    }

    #[test]
    fn a_candump_line_parses() {
        let e = parse_line("(1436509052.249713) vcan0 123#DEADBEEF", 1).unwrap().unwrap();
        assert_eq!(e.t_us, 1_436_509_052_249_713);
        assert_eq!((e.frame.id(), e.frame.data()), (0x123, &[0xDE, 0xAD, 0xBE, 0xEF][..]));
        let e = parse_line("(0.000001) can0 710#", 1).unwrap().unwrap();
        assert!(e.frame.is_empty());
    }

    #[test]
    fn remote_extended_and_fd_frames_are_skipped() {
        for l in ["(1.000000) vcan0 123#R", "(1.000000) vcan0 12345678#00", "(1.000000) vcan0 123##1DEAD"] {
            assert_eq!(parse_line(l, 1), Ok(None), "{l}");
        }
    }

    #[test]
    fn malformed_lines_name_their_line() {
        for l in [
            "1.0 vcan0 123#00",
            "(1.0) vcan0 123#00",
            "(1.000000 vcan0 123#00",
            "(1.000000) vcan0 1234#00",
            "(1.000000) vcan0 12G#00",
            "(1.000000) vcan0 123#0",
            "(1.000000) vcan0 123#001122334455667788",
            "(1.000000) vcan0 800#00",
            "(1.000000) vcan0",
            "(99999999999999999999.000000) vcan0 123#00",
        ] {
            let e = parse(&format!("(0.000000) vcan0 100#\n{l}\n")).unwrap_err();
            assert_eq!(e.line, 2, "{l}");
        }
    }

    proptest! {
        #[test]
        fn lines_round_trip(t in 0u64..4_000_000_000_000_000, id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let e = Entry { t_us: t, frame: CanFrame::new(id, &data).unwrap() };
            prop_assert_eq!(parse_line(&format_line(&e, "vcan0"), 1), Ok(Some(e)));
        }

        #[test]
        fn any_text_parses_or_errs_without_panic(s in "\\PC{0,60}") {
            let _ = parse(&s);
        }
    }
}
