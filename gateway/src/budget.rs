//! The clients' share of the bus, sans-I/O: a token bucket in frame slots.
//!
//! The frames the gateway sends for its clients (SDO transfers, LSS, raw frames) have lower
//! CAN identifiers than the heartbeats (0x700 + node): on a full bus they win every
//! arbitration, and the heartbeats the hands watch wait behind them. The flood benchmark
//! (`benches/flood.rs`) measured it: 8 clients pipelining SDO reads filled the bus to 98 %
//! and the master's heartbeat was 10 ms late at p99, wherever the core ran. The core keeps
//! its clients' frames within a share of the bus's capacity (half, by default), so the
//! process data and the heartbeats always find the bus free within a frame or two.

use std::collections::{BTreeMap, VecDeque};

use myohand_device::CanFrame;

/// The longest 8-byte standard frame with its worst-case bit stuffing, bits.
pub const FRAME_BITS: f64 = 135.0;
/// A client frame's cost in slots: its own and the answer it asks for.
pub const COST: f64 = 2.0;
/// Slots a quiet period saves up: a short burst (16 frames) goes out at once.
pub const BURST: f64 = 32.0;
/// The burst in frames.
pub const BURST_FRAMES: f64 = BURST / COST;

/// A token bucket of frame slots, refilled at `share` of the bus's frame rate.
#[derive(Clone, Debug)]
pub struct Budget {
    per_us: f64,
    tokens: f64,
    at_us: u64,
}

impl Budget {
    /// `share` (0-1] of a bus at `bitrate` bit/s.
    pub fn new(bitrate: u32, share: f64) -> Budget {
        let per_us = share.clamp(1e-3, 1.0) * bitrate.max(1) as f64 / FRAME_BITS / 1e6;
        Budget { per_us, tokens: BURST, at_us: 0 }
    }

    /// Client frames per second it lets through, sustained.
    pub fn frames_per_s(&self) -> f64 {
        self.per_us * 1e6 / COST
    }

    fn refill(&mut self, now_us: u64) {
        if now_us > self.at_us {
            self.tokens = (self.tokens + (now_us - self.at_us) as f64 * self.per_us).min(BURST);
            self.at_us = now_us;
        }
    }

    /// Takes one client frame's slots if there are enough now.
    pub fn take(&mut self, now_us: u64) -> bool {
        self.refill(now_us);
        if self.tokens >= COST {
            self.tokens -= COST;
            true
        } else {
            false
        }
    }

    /// When a frame's slots are there (as of the last `take`).
    pub fn ready_at_us(&self) -> u64 {
        let missing = (COST - self.tokens).max(0.0);
        self.at_us + (missing / self.per_us).ceil() as u64
    }
}

/// The clients' frames waiting for their slots, served fairly by CAN identifier: the next
/// frame out is the first of the identifier served longest ago (each SDO server's channel,
/// LSS, a tool's raw frames), and frames of one identifier keep their order. A node's stream
/// (a client pipelining reads of it) then delays another node's request by at most its own
/// share of the slots, where one queue in arrival order put it behind the stream's frames.
#[derive(Clone, Debug, Default)]
pub struct FairQueue {
    frames: VecDeque<CanFrame>,
    /// When each identifier was last served (turns, counted from 1).
    served: BTreeMap<u16, u64>,
    turn: u64,
}

impl FairQueue {
    pub fn push(&mut self, f: CanFrame) {
        self.frames.push_back(f);
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// The next frame to let out.
    pub fn pop(&mut self) -> Option<CanFrame> {
        let mut seen: Vec<u16> = Vec::new();
        let mut best: Option<(usize, u64)> = None;
        for (i, f) in self.frames.iter().enumerate() {
            if seen.contains(&f.id()) {
                continue;
            }
            seen.push(f.id());
            let last = self.served.get(&f.id()).copied().unwrap_or(0);
            if best.is_none_or(|(_, b)| last < b) {
                best = Some((i, last));
            }
        }
        let f = self.frames.remove(best?.0)?;
        self.turn += 1;
        self.served.insert(f.id(), self.turn);
        Some(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16, b: u8) -> CanFrame {
        CanFrame::new(id, &[b]).unwrap()
    }

    #[test]
    fn a_newcomer_goes_before_a_stream_and_each_identifier_keeps_its_order() {
        let mut q = FairQueue::default();
        for b in 0..4 {
            q.push(f(0x611, b)); // a stream of node 17
        }
        assert_eq!(q.pop(), Some(f(0x611, 0)));
        q.push(f(0x610, 0)); // node 16's one request, behind three of node 17's
        q.push(f(0x610, 1));
        assert_eq!(q.pop(), Some(f(0x610, 0)), "the identifier served longest ago first");
        // Then turn by turn, each in its own order.
        let rest: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        assert_eq!(rest, [f(0x611, 1), f(0x610, 1), f(0x611, 2), f(0x611, 3)]);
        assert!(q.is_empty());
    }

    #[test]
    fn a_burst_goes_at_once_then_the_share_holds() {
        // Half of 1 Mbit/s: 3,704 slots/s, 1,852 client frames/s.
        let mut b = Budget::new(1_000_000, 0.5);
        assert!((b.frames_per_s() - 1851.85).abs() < 0.1);
        let at_once = (0..100).take_while(|_| b.take(0)).count();
        assert_eq!(at_once, 16, "the burst");
        // Over one second from then, the share and no more.
        let mut sent = 0;
        for us in (0..1_000_000).step_by(50) {
            if b.take(us) {
                sent += 1;
            }
        }
        assert!((1845..=1853).contains(&sent), "{sent} frames in 1 s");
    }

    #[test]
    fn the_next_frame_is_due_when_its_slots_are() {
        let mut b = Budget::new(1_000_000, 0.5);
        while b.take(1000) {}
        let due = b.ready_at_us();
        assert!(!b.take(due - 1), "not before");
        assert!(b.take(due), "then, at {due}");
        assert!((due - 1000) as f64 <= COST / (0.5 * 1e6 / FRAME_BITS / 1e6) + 1.0);
    }
}
