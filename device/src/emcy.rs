//! EMCY producer (CiA 301 7.2.7): active errors, the error register 0x1001, the history
//! 0x1003, inhibit time 0x1015, and the "error reset" message when the last error clears.

use heapless::Deque;
use myohand_wire::emcy::Emergency;

/// The communication error codes (CiA 301 table 21).
pub use myohand_wire::emcy::code;

/// Error register bits (0x1001).
pub mod register {
    pub const GENERIC: u8 = 0x01;
    pub const CURRENT: u8 = 0x02;
    pub const VOLTAGE: u8 = 0x04;
    pub const TEMPERATURE: u8 = 0x08;
    pub const COMMUNICATION: u8 = 0x10;
    pub const MANUFACTURER: u8 = 0x80;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Active {
    code: u16,
    bits: u8,
}

/// Active errors and the messages waiting for the inhibit time.
#[derive(Clone, Debug, Default)]
pub struct Emcy {
    active: heapless::Vec<Active, 8>,
    queue: Deque<[u8; 8], 8>,
    next_allowed_us: u64,
    /// Messages dropped because the queue was full (a babbling fault).
    pub dropped: u32,
}

impl Emcy {
    /// The error register for the active errors.
    pub fn register(&self) -> u8 {
        let bits = self.active.iter().fold(0, |r, a| r | a.bits);
        if self.active.is_empty() {
            0
        } else {
            bits | register::GENERIC
        }
    }

    pub fn is_active(&self, code: u16) -> bool {
        self.active.iter().any(|a| a.code == code)
    }

    pub fn any_active(&self) -> bool {
        !self.active.is_empty()
    }

    /// Raises an error; returns false when it was already active (no new message).
    pub fn raise(&mut self, code: u16, bits: u8, info: [u8; 5]) -> bool {
        if self.is_active(code) {
            return false;
        }
        if self.active.push(Active { code, bits }).is_err() {
            // Eight distinct faults at once: keep the first ones; the register still says so.
            self.dropped += 1;
        }
        self.enqueue(Emergency::new(code, self.register(), info).encode());
        true
    }

    /// Clears an error; sends the error reset when none remains. Returns whether it was active.
    pub fn clear(&mut self, code: u16) -> bool {
        let Some(pos) = self.active.iter().position(|a| a.code == code) else { return false };
        self.active.remove(pos);
        if self.active.is_empty() {
            self.enqueue(Emergency::reset(self.register()).encode());
        }
        true
    }

    /// Forgets every error (NMT reset).
    pub fn reset(&mut self) {
        self.active.clear();
        self.queue.clear();
    }

    fn enqueue(&mut self, frame: [u8; 8]) {
        if self.queue.push_back(frame).is_err() {
            self.dropped += 1;
        }
    }

    /// The next message to send, if the inhibit time allows it now.
    pub fn poll(&mut self, now_us: u64, inhibit_us: u64) -> Option<[u8; 8]> {
        if now_us < self.next_allowed_us {
            return None;
        }
        let f = self.queue.pop_front()?;
        self.next_allowed_us = now_us + inhibit_us;
        Some(f)
    }

    /// When a queued message may go out.
    pub fn deadline_us(&self) -> Option<u64> {
        (!self.queue.is_empty()).then_some(self.next_allowed_us)
    }
}

/// The pre-defined error field 0x1003 (CiA 301 7.5.2.5): the newest error word in sub 1,
/// at most eight, the count in sub 0. Kept in the dictionary's values.
pub mod history {
    use crate::abort::AbortCode;
    use crate::values::Values;

    /// The number of entries 0x1003 keeps.
    pub const DEPTH: u8 = 8;

    /// The value slots of subs 1-8, consecutive in the dictionary's order (checked when
    /// built).
    const FIRST: usize = myohand_od::ordinal(0x1003, 1);
    const _: () = assert!(myohand_od::ordinal(0x1003, DEPTH) == FIRST + DEPTH as usize - 1);

    /// Records an error word (code in bits 15-0, manufacturer information above).
    pub fn record(values: &mut Values, word: u32) {
        for k in (1..DEPTH as usize).rev() {
            values.set_slot(FIRST + k, values.slot(FIRST + k - 1));
        }
        values.set_slot(FIRST, word);
        let n = (values.of::<0x1003, 0>() + 1).min(DEPTH as u32);
        values.set_of::<0x1003, 0>(n);
    }

    /// Only 0 may be written (to sub 0): it clears the history.
    pub fn check_write(raw: u32) -> Result<(), AbortCode> {
        if raw == 0 {
            Ok(())
        } else {
            Err(AbortCode::INVALID_VALUE)
        }
    }

    /// Empties the history.
    pub fn clear(values: &mut Values) {
        values.set_of::<0x1003, 0>(0);
        for k in 0..DEPTH as usize {
            values.set_slot(FIRST + k, 0);
        }
    }
}
