//! The clients' share of the bus, sans-I/O: a token bucket in frame slots.
//!
//! The frames the gateway sends for its clients (SDO transfers, LSS, raw frames) have lower
//! CAN identifiers than the heartbeats (0x700 + node): on a full bus they win every
//! arbitration, and the heartbeats the hands watch wait behind them. The flood benchmark
//! (`benches/flood.rs`) measured it: 8 clients pipelining SDO reads filled the bus to 98 %
//! and the master's heartbeat was 10 ms late at p99, wherever the core ran. The core keeps
//! its clients' frames within a share of the bus's capacity (half, by default), so the
//! process data and the heartbeats always find the bus free within a frame or two.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use myohand_wire::CanFrame;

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
///
/// Each identifier has its own queue, and the identifiers with frames waiting are kept ordered
/// by (the turn they were last served, the arrival of their first frame): a push and a pop
/// cost a few `log n` steps however long the queue. (One queue scanned at every pop made
/// letting out a long queue quadratic: the HTTP fuzz target fell from 20,000 executions a
/// second to 40.)
#[derive(Clone, Debug, Default)]
pub struct FairQueue {
    /// Each identifier's frames in arrival order, with their arrival numbers.
    queues: BTreeMap<u16, VecDeque<(u64, CanFrame)>>,
    /// The identifiers with frames waiting: (last served, arrival of the first, identifier).
    order: BTreeSet<(u64, u64, u16)>,
    /// When each identifier was last served (turns, counted from 1; 0 for never).
    served: BTreeMap<u16, u64>,
    turn: u64,
    arrivals: u64,
    len: usize,
}

impl FairQueue {
    pub fn push(&mut self, f: CanFrame) {
        let (id, seq) = (f.id(), self.arrivals);
        self.arrivals += 1;
        let q = self.queues.entry(id).or_default();
        if q.is_empty() {
            self.order.insert((self.served.get(&id).copied().unwrap_or(0), seq, id));
        }
        q.push_back((seq, f));
        self.len += 1;
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn len(&self) -> usize {
        self.len
    }

    /// The next frame to let out.
    pub fn pop(&mut self) -> Option<CanFrame> {
        let (_, _, id) = self.order.pop_first()?;
        let q = self.queues.get_mut(&id)?;
        let (_, f) = q.pop_front()?;
        self.len -= 1;
        self.turn += 1;
        self.served.insert(id, self.turn);
        match q.front() {
            Some(&(seq, _)) => {
                self.order.insert((self.turn, seq, id));
            }
            None => {
                self.queues.remove(&id);
            }
        }
        Some(f)
    }

    /// Drops the frames of `id` still waiting (those of a transfer that ended); how many.
    pub fn remove(&mut self, id: u16) -> usize {
        let Some(q) = self.queues.remove(&id) else { return 0 };
        if let Some(&(seq, _)) = q.front() {
            self.order.remove(&(self.served.get(&id).copied().unwrap_or(0), seq, id));
        }
        self.len -= q.len();
        q.len()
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

    /// The queue's rule, stated plainly: the first waiting frame of the identifier served
    /// longest ago (never served first), ties to the frame that came first.
    #[derive(Default)]
    struct Model {
        frames: Vec<CanFrame>,
        served: BTreeMap<u16, u64>,
        turn: u64,
    }

    impl Model {
        fn pop(&mut self) -> Option<CanFrame> {
            let last = |f: &CanFrame| self.served.get(&f.id()).copied().unwrap_or(0);
            let i = (0..self.frames.len()).min_by_key(|&i| (last(&self.frames[i]), i))?;
            let f = self.frames.remove(i);
            self.turn += 1;
            self.served.insert(f.id(), self.turn);
            Some(f)
        }
    }

    proptest::proptest! {
        /// Any interleaving of pushes, pops and removals: the same frames out in the same
        /// order as the rule's plain statement, and the same length.
        #[test]
        fn it_serves_as_the_rule_says(ops in proptest::collection::vec((0u8..4, 0x600u16..0x606), 0..300)) {
            let (mut q, mut m) = (FairQueue::default(), Model::default());
            for (n, (op, id)) in ops.into_iter().enumerate() {
                match op {
                    0 | 1 => {
                        let fr = f(id, n as u8);
                        q.push(fr);
                        m.frames.push(fr);
                    }
                    2 => proptest::prop_assert_eq!(q.pop(), m.pop()),
                    _ => {
                        let before = m.frames.len();
                        m.frames.retain(|x| x.id() != id);
                        proptest::prop_assert_eq!(q.remove(id), before - m.frames.len());
                    }
                }
                proptest::prop_assert_eq!(q.len(), m.frames.len());
                proptest::prop_assert_eq!(q.is_empty(), m.frames.is_empty());
            }
            while let Some(x) = m.pop() {
                proptest::prop_assert_eq!(q.pop(), Some(x));
            }
            proptest::prop_assert_eq!(q.pop(), None);
        }
    }
}
