//! LSS master (CiA 305), sans-I/O: the one LSS channel of the bus (requests on 0x7E5 one at
//! a time, answers on 0x7E4 or a timeout), and the Fastscan of an unconfigured node on
//! canopen-rs's codecs and bisection. canopen-rs's `FastscanMaster` moves on after a failed
//! confirmation of a sub (it ignores the missing answer); here a missing confirmation fails
//! the scan, so a node that left half way is never "found" with a wrong address.

use std::collections::VecDeque;

use canopen_rs::lss::FastscanMaster;
pub use myohand_wire::lss::LssAddress;
use myohand_wire::CanFrame;

pub const MASTER_ID: u16 = myohand_wire::cob::LSS_MASTER;
pub const SLAVE_ID: u16 = myohand_wire::cob::LSS_SLAVE;

/// One LSS exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exchange {
    pub request: [u8; 8],
    /// Whether an answer is expected (switch-global and activate-bit-timing have none).
    pub answered: bool,
    pub timeout_us: u64,
}

/// LSS exchanges waiting at most: one more is refused ([`QueueFull`]). The bus has one LSS
/// channel and a client's exchange takes a frame time and its timeout.
pub const MAX_QUEUE: usize = 16;

/// The LSS channel's queue is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{MAX_QUEUE} LSS exchanges already wait for the bus's one LSS channel")]
pub struct QueueFull;

/// The bus's LSS channel: exchanges queue (at most [`MAX_QUEUE`]) and run one at a time;
/// an answer's timeout counts from its request's release onto the bus, not its submission.
#[derive(Debug, Default)]
pub struct LssChannel {
    queue: VecDeque<(u64, Exchange)>,
    /// The running exchange: its id, and its deadline once its request is on the bus (or its
    /// timeout, until then).
    current: Option<(u64, Deadline)>,
    tx: VecDeque<CanFrame>,
    done: VecDeque<(u64, Option<[u8; 8]>)>,
    /// Frames handed out and not yet on the bus ([`LssChannel::sent`]). The next exchange
    /// waits for them: an unanswered exchange is done at once, so a client sending those in
    /// a loop piled frames up behind the clients' share of the bus without bound.
    unsent: usize,
}

/// When an exchange's wait for its answer ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Deadline {
    /// The request waits for its slot on the bus: the answer's timeout (µs) starts then.
    Unsent(u64),
    At(u64),
}

impl LssChannel {
    /// Queues an exchange, or refuses it when [`MAX_QUEUE`] already wait.
    pub fn submit(&mut self, _now_us: u64, id: u64, ex: Exchange) -> Result<(), QueueFull> {
        if self.queue.len() >= MAX_QUEUE {
            return Err(QueueFull);
        }
        self.queue.push_back((id, ex));
        self.start();
        Ok(())
    }

    fn start(&mut self) {
        while self.current.is_none() && self.unsent == 0 {
            let Some((id, ex)) = self.queue.pop_front() else { return };
            self.tx.push_back(CanFrame::full(MASTER_ID, ex.request));
            self.unsent += 1;
            if ex.answered {
                self.current = Some((id, Deadline::Unsent(ex.timeout_us)));
            } else {
                self.done.push_back((id, None));
            }
        }
    }

    /// An answer on 0x7E4 (to the running exchange, once its request is on the bus: before
    /// that, it answers something else).
    pub fn handle_frame(&mut self, _now_us: u64, data: &[u8]) {
        let (Some((id, Deadline::At(_))), Ok(answer)) = (self.current, <[u8; 8]>::try_from(data)) else { return };
        self.current = None;
        self.done.push_back((id, Some(answer)));
        self.start();
    }

    pub fn handle_timeout(&mut self, now_us: u64) {
        if let Some((id, Deadline::At(deadline))) = self.current {
            if now_us >= deadline {
                self.current = None;
                self.done.push_back((id, None));
                self.start();
            }
        }
    }

    /// One of its frames went on the bus: the running exchange's timeout starts, and the
    /// next exchange may start.
    pub fn sent(&mut self, now_us: u64) {
        self.unsent = self.unsent.saturating_sub(1);
        if let Some((id, Deadline::Unsent(timeout))) = self.current {
            self.current = Some((id, Deadline::At(now_us + timeout)));
        }
        self.start();
    }

    pub fn deadline_us(&self) -> Option<u64> {
        match self.current {
            Some((_, Deadline::At(d))) => Some(d),
            _ => None,
        }
    }

    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    /// A finished exchange: its id and the answer (`None`: no answer in time).
    pub fn poll_done(&mut self) -> Option<(u64, Option<[u8; 8]>)> {
        self.done.pop_front()
    }
}

/// Why a Fastscan did not find a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ScanError {
    #[error("no unconfigured node answered")]
    NoneFound,
    #[error("the node stopped answering during the scan (sub {0} not confirmed)")]
    Lost(u8),
}

/// Fastscan as a sequence of exchanges: `next_exchange()` gives the request to send, `answer()`
/// takes whether one came.
#[derive(Debug)]
pub struct Fastscan {
    inner: FastscanMaster,
    confirming: Option<u8>,
    pub timeout_us: u64,
    failed: Option<ScanError>,
}

impl Fastscan {
    pub fn new(timeout_us: u64) -> Fastscan {
        Fastscan { inner: FastscanMaster::new(), confirming: None, timeout_us, failed: None }
    }

    /// The next exchange, or the outcome.
    pub fn next_exchange(&mut self) -> Result<Option<Exchange>, ScanError> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        if self.inner.is_complete() {
            return if self.inner.found() { Ok(None) } else { Err(ScanError::NoneFound) };
        }
        let request = self.inner.next_request().expect("not complete");
        // Byte 5 is the bit checked; 0 with lss_next moving on is a sub's confirmation.
        self.confirming = (request[5] == 0 && request[6] != request[7]).then_some(request[6]);
        Ok(Some(Exchange { request, answered: true, timeout_us: self.timeout_us }))
    }

    pub fn answer(&mut self, answered: bool) {
        if let (Some(sub), false) = (self.confirming, answered) {
            self.failed = Some(ScanError::Lost(sub));
            return;
        }
        self.inner.on_response(answered);
    }

    pub fn address(&self) -> LssAddress {
        self.inner.address().into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use canopen_rs::lss::LssSlave;

    fn scan(slave: &mut Option<LssSlave>, leave_after: Option<usize>) -> Result<LssAddress, ScanError> {
        let mut f = Fastscan::new(10_000);
        let mut n = 0;
        while let Some(ex) = f.next_exchange()? {
            n += 1;
            if leave_after == Some(n) {
                *slave = None;
            }
            let answered = slave.as_mut().and_then(|s| s.handle(&ex.request)).is_some();
            f.answer(answered);
        }
        Ok(f.address())
    }

    #[test]
    fn fastscan_finds_an_unconfigured_node_and_fails_cleanly_when_it_leaves() {
        let address =
            LssAddress { vendor_id: 0x4D59_4F00, product_code: 1, revision: 0x0001_0000, serial: 0xDEAD_BEEF };
        let mut slave = Some(LssSlave::new(address.into(), 0xFF));
        assert_eq!(scan(&mut slave, None), Ok(address));
        assert_eq!(slave.unwrap().state(), canopen_rs::lss::LssState::Configuration);
        assert_eq!(scan(&mut None, None), Err(ScanError::NoneFound));
        // The node goes away during the vendor-id bisection: the confirmation fails.
        let mut slave = Some(LssSlave::new(address.into(), 0xFF));
        assert_eq!(scan(&mut slave, Some(20)), Err(ScanError::Lost(0)));
    }

    #[test]
    fn the_channel_runs_one_exchange_at_a_time_with_timeouts() {
        let mut ch = LssChannel::default();
        let ex = |answered| Exchange { request: [0x5E, 0, 0, 0, 0, 0, 0, 0], answered, timeout_us: 1000 };
        ch.submit(0, 1, ex(true)).unwrap();
        ch.submit(0, 2, ex(false)).unwrap();
        ch.submit(0, 3, ex(true)).unwrap();
        assert!(ch.poll_transmit().is_some());
        assert!(ch.poll_transmit().is_none(), "one at a time");
        ch.sent(5); // the first one's frame on the bus
        ch.handle_frame(10, &[0x5E, 20, 0, 0, 0, 0, 0, 0]);
        assert_eq!(ch.poll_done(), Some((1, Some([0x5E, 20, 0, 0, 0, 0, 0, 0]))));
        assert_eq!(ch.poll_done(), Some((2, None)), "no answer expected");
        assert!(ch.poll_transmit().is_some(), "the second's");
        assert!(ch.poll_transmit().is_none(), "the third waits until the second's frame is out");
        ch.sent(20);
        assert!(ch.poll_transmit().is_some(), "the third's");
        ch.handle_timeout(5000);
        assert_eq!(ch.poll_done(), None, "its timeout starts once its frame is on the bus");
        ch.sent(6000);
        ch.handle_timeout(6999);
        assert_eq!(ch.poll_done(), None);
        ch.handle_timeout(7000);
        assert_eq!(ch.poll_done(), Some((3, None)), "timed out");
    }
}
