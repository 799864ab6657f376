//! SLCAN (Lawicel ASCII) frame lines, `tIIILDD..`: the part of the protocol both a host's
//! adapter driver (`myohand_bus::slcan`) and the firmware's processor-in-the-loop link
//! (`myohand_device::pil`) carry frames with. No allocation: the target has none.

use crate::CanFrame;

/// The longest frame line: `t`, 3 identifier digits, the length, 16 data digits, a 4-digit
/// timestamp.
pub const MAX_FRAME_LINE: usize = 1 + 3 + 1 + 16 + 4;

/// Why a frame line's body is not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameLineError {
    /// Too short, not ASCII, or a character that is not a hex digit: the offending digits'
    /// place in the body, `from..to`.
    Hex {
        from: usize,
        to: usize,
    },
    Identifier(u32),
    Length(u8),
    /// The data has `got` hex digits where the length says `want` (or `want` + 4 with a
    /// timestamp).
    Data {
        got: usize,
        want: usize,
    },
}

fn nibble(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

/// A run of hex digits as a number (1 to 8 digits).
pub fn hex(digits: &[u8]) -> Option<u32> {
    if digits.is_empty() || digits.len() > 8 {
        return None;
    }
    digits.iter().try_fold(0u32, |acc, &b| Some(acc << 4 | nibble(b)? as u32))
}

/// The digits of `body[from..to]`, or the error naming them.
fn digits(body: &[u8], from: usize, to: usize) -> Result<u32, FrameLineError> {
    hex(&body[from..to]).ok_or(FrameLineError::Hex { from, to })
}

/// A frame line's body after its `t`: `IIILDD..[TTTT]`; the frame and its timestamp (ms).
pub fn parse_body(body: &[u8]) -> Result<(CanFrame, Option<u16>), FrameLineError> {
    if body.len() < 4 || !body.is_ascii() {
        return Err(FrameLineError::Hex { from: 0, to: body.len() });
    }
    let id = digits(body, 0, 3)?;
    if id > 0x7FF {
        return Err(FrameLineError::Identifier(id));
    }
    let len = digits(body, 3, 4)? as u8;
    if len > 8 {
        return Err(FrameLineError::Length(len));
    }
    let want = len as usize * 2;
    let stamp = match body.len() - 4 {
        n if n == want => None,
        n if n == want + 4 => Some(digits(body, 4 + want, body.len())? as u16),
        got => return Err(FrameLineError::Data { got, want }),
    };
    let mut bytes = [0u8; 8];
    for (i, b) in bytes.iter_mut().take(len as usize).enumerate() {
        *b = digits(body, 4 + 2 * i, 6 + 2 * i)? as u8;
    }
    let f = CanFrame::new(id as u16, &bytes[..len as usize]).ok_or(FrameLineError::Identifier(id))?;
    Ok((f, stamp))
}

const DIGITS: &[u8; 16] = b"0123456789ABCDEF";

/// Writes `f` as `tIIILDD..` (and the timestamp, ms modulo 60,000, when given), without the
/// CR, into `out`; the bytes written.
pub fn write_line(f: &CanFrame, stamp_ms: Option<u64>, out: &mut [u8; MAX_FRAME_LINE]) -> usize {
    let mut n = 0;
    let mut put = |b: u8| {
        out[n] = b;
        n += 1;
    };
    put(b't');
    for shift in [8, 4, 0] {
        put(DIGITS[(f.id() >> shift) as usize & 0xF]);
    }
    put(DIGITS[f.len()]);
    for b in f.data() {
        put(DIGITS[(b >> 4) as usize]);
        put(DIGITS[(b & 0xF) as usize]);
    }
    if let Some(ms) = stamp_ms {
        let ms = (ms % 60_000) as u16;
        for shift in [12, 8, 4, 0] {
            put(DIGITS[(ms >> shift) as usize & 0xF]);
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_line_and_its_errors() {
        let (f, stamp) = parse_body(b"60184001100000000000").unwrap();
        assert_eq!((f.id(), f.data(), stamp), (0x601, &[0x40, 0x01, 0x10, 0, 0, 0, 0, 0][..], None));
        assert_eq!(parse_body(b"7001001234").unwrap().1, Some(0x1234));
        assert_eq!(parse_body(b"80010"), Err(FrameLineError::Identifier(0x800)));
        assert_eq!(parse_body(b"7009"), Err(FrameLineError::Length(9)));
        assert_eq!(parse_body(b"70010"), Err(FrameLineError::Data { got: 1, want: 2 }));
        assert_eq!(parse_body(b"70G0"), Err(FrameLineError::Hex { from: 0, to: 3 }));
        assert_eq!(parse_body(b"701"), Err(FrameLineError::Hex { from: 0, to: 3 }));
        assert_eq!(parse_body(b"7001 0"), Err(FrameLineError::Hex { from: 4, to: 6 }));
        assert_eq!(parse_body(b"1001GG"), Err(FrameLineError::Hex { from: 4, to: 6 }));
    }

    proptest! {
        #[test]
        fn every_frame_round_trips(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8), stamp in proptest::option::of(0u64..200_000)) {
            let f = CanFrame::new(id, &data).unwrap();
            let mut out = [0u8; MAX_FRAME_LINE];
            let n = write_line(&f, stamp, &mut out);
            prop_assert_eq!(out[0], b't');
            let (back, s) = parse_body(&out[1..n]).unwrap();
            prop_assert_eq!(back, f);
            prop_assert_eq!(s, stamp.map(|ms| (ms % 60_000) as u16));
        }

        #[test]
        fn any_bytes_give_a_frame_or_an_error(body in proptest::collection::vec(any::<u8>(), 0..40)) {
            let _ = parse_body(&body);
        }
    }
}
