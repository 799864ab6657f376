//! can-utils' `candump -l` log format: `(1436509052.249713) vcan0 123#DEADBEEF`. Logs written
//! here replay with `canplayer`; logs from `candump -l` (or `-L`) replay here with their
//! timing. Parsing is strict: a malformed line is an error naming the line, never a guess.
//! The format itself is the `socketcan` crate's (`socketcan::dump`); this module keeps the
//! CANopen view (standard data frames) and the line numbers of errors.

use myohand_wire::CanFrame;
use socketcan::dump::CanDumpRecord;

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

/// Formats one line (interface name as given, `vcan0` by default in the tools), by the
/// `socketcan` crate's candump record.
pub fn format_line(e: &Entry, iface: &str) -> String {
    use socketcan::{EmbeddedFrame, StandardId};
    let id = StandardId::new(e.frame.id()).expect("a CanFrame's identifier is 11 bits");
    let frame = socketcan::CanDataFrame::new(id, e.frame.data()).expect("a CanFrame has 0 to 8 bytes");
    let record = CanDumpRecord {
        t_us: e.t_us,
        device: iface.to_string(),
        frame: socketcan::CanAnyFrame::Normal(frame),
        direction: None,
    };
    record.to_string()
}

/// What a line's error is, in words.
fn why(e: &socketcan::dump::ParseError) -> &'static str {
    use socketcan::dump::ParseError as P;
    match e {
        P::UnexpectedEndOfLine => "the line ends before its interface name and frame",
        P::InvalidTimestamp => "the time is not `(seconds.microseconds)`",
        P::InvalidDeviceName => "the interface name is not valid",
        P::InvalidFrameDirection => "the direction is not R or T",
        P::ConstructionError(_) => "the frame cannot be built (its identifier or length)",
        P::InvalidCanFrame | P::Io(_) => "the frame is not ID#DATA (3 or 8 hex digits, 0 to 8 bytes of hex)",
    }
}

/// Parses one line, by the `socketcan` crate's candump reader (can-utils' format, strictly).
/// Blank lines and `#` comments are skipped; extended-id, remote, error and CAN FD frames
/// are reported as not supported (`Ok(None)`): they are not CANopen traffic of this bus.
pub fn parse_line(text: &str, line: usize) -> Result<Option<Entry>, ParseError> {
    use socketcan::{EmbeddedFrame, Frame};
    let err = |why| ParseError { line, why, text: text.chars().take(80).collect() };
    let t = text.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    if t.contains('\n') {
        return Err(err("more than one line"));
    }
    let record = socketcan::dump::Reader::from_reader(t.as_bytes())
        .next_record()
        .map_err(|e| err(why(&e)))?
        .ok_or_else(|| err("no frame"))?;
    let socketcan::CanAnyFrame::Normal(f) = record.frame else { return Ok(None) };
    if f.is_extended() {
        return Ok(None);
    }
    let frame = CanFrame::new(f.raw_id() as u16, f.data()).ok_or_else(|| err("the identifier is above 0x7FF"))?;
    Ok(Some(Entry { t_us: record.t_us, frame }))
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
        assert_eq!(e.line, 4);
        assert!(e.why.contains("ID#DATA"), "{}", e.why);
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
