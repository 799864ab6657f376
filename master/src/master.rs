//! The master core, sans-I/O: every service of the gateway behind one state machine driven
//! by frames and time. NMT master and heartbeats ([`NmtMaster`]), one SDO client per node
//! with a bounded queue (one transfer per node at a time, nodes in parallel), EMCY collected
//! into a bounded log, PDOs decoded into signals. Its outputs are frames to send and events;
//! the tokio shell (`myohand-gateway`) only moves them.

use std::collections::{BTreeMap, VecDeque};

use myohand_wire::cob::{self, Cob};
use myohand_wire::CanFrame;

use crate::budget::{Budget, FairQueue};
use crate::emcy::Emcy;
use crate::lss::{Exchange, LssChannel};
use crate::nmt_master::{Held, MasterEvent, NmtMaster};
use crate::pdo::{PdoDecoder, Signal};
use crate::sdo_client::{SdoClient, SdoError, Step};

/// Identifies one submitted SDO transfer.
pub type RequestId = u64;

/// An SDO transfer to queue.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SdoRequest {
    Upload {
        index: u16,
        sub: u8,
    },
    Download {
        index: u16,
        sub: u8,
        data: Vec<u8>,
    },
    /// The same by block transfer (large objects; CRC-checked).
    BlockUpload {
        index: u16,
        sub: u8,
    },
    BlockDownload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
    },
}

/// What the core reports.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Nmt(MasterEvent),
    Emcy {
        at_us: u64,
        emcy: Emcy,
    },
    Pdo {
        at_us: u64,
        node: u8,
        pdo: u8,
        signals: Vec<Signal>,
    },
    SdoDone {
        id: RequestId,
        node: u8,
        result: Result<Vec<u8>, SdoError>,
    },
    /// An LSS exchange ended: the answer, or `None` (none expected, or none in time).
    LssDone {
        id: RequestId,
        answer: Option<[u8; 8]>,
    },
}

/// Why a request was not queued.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SubmitError {
    #[error("node id {0} is out of range (1-127)")]
    BadNode(u8),
    #[error("{0} transfers already wait for this node")]
    QueueFull(usize),
    #[error(transparent)]
    LssQueueFull(#[from] crate::lss::QueueFull),
}

/// Counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    pub frames_in: u64,
    pub frames_out: u64,
    /// Frames on a service's identifier with a wrong length (EMCY, heartbeat, SDO).
    pub malformed: u64,
    pub pdos: u64,
    pub emcys: u64,
    /// Events dropped because nobody drained them (the queue is bounded).
    pub events_dropped: u64,
    /// The clients' frames waiting for their share of the bus, now ([`Core::queued`]).
    pub queued: usize,
}

#[derive(Debug)]
struct NodeSdo {
    client: SdoClient,
    queue: VecDeque<(RequestId, SdoRequest, u64)>,
    current: Option<RequestId>,
}

/// The core.
#[derive(Debug)]
pub struct Core {
    pub nmt: NmtMaster,
    pub pdo: PdoDecoder,
    /// Default SDO timeout for new transfers (309-3 `set sdo_timeout`).
    pub sdo_timeout_ms: u64,
    pub max_queue: usize,
    pub max_events: usize,
    pub emcy_capacity: usize,
    sdo: BTreeMap<u8, NodeSdo>,
    verify_pending: BTreeMap<u8, u32>,
    lss: LssChannel,
    emcy_log: VecDeque<(u64, Emcy)>,
    /// The clients' frames (SDO, LSS, raw), each let out within the budget, fairly by node.
    tx: FairQueue,
    ready: VecDeque<CanFrame>,
    /// The clients' share of the bus ([`Budget`]); the NMT master's frames are outside it.
    pub budget: Budget,
    events: VecDeque<Event>,
    next_id: RequestId,
    stats: Stats,
}

impl Core {
    /// A master with node id `node_id` (heartbeat producer every 100 ms).
    pub fn new(node_id: u8) -> Core {
        Core {
            nmt: NmtMaster::new(node_id),
            pdo: PdoDecoder::new(),
            sdo_timeout_ms: 1000,
            max_queue: 64,
            max_events: 16_384,
            emcy_capacity: 1000,
            sdo: BTreeMap::new(),
            verify_pending: BTreeMap::new(),
            lss: LssChannel::default(),
            emcy_log: VecDeque::new(),
            tx: FairQueue::default(),
            ready: VecDeque::new(),
            budget: Budget::new(1_000_000, 0.5),
            events: VecDeque::new(),
            next_id: 1,
            stats: Stats::default(),
        }
    }

    pub fn stats(&self) -> Stats {
        Stats { queued: self.tx.len(), ..self.stats }
    }

    /// The most client frames that can wait at once: a block of segments and an abort per
    /// node, and an LSS exchange's frames (whatever the clients do; raw frames aside).
    pub const MAX_QUEUED: usize = 127 * (127 + 1) + 8;

    /// The EMCY log, oldest first.
    pub fn emcy_log(&self) -> impl Iterator<Item = &(u64, Emcy)> {
        self.emcy_log.iter()
    }

    fn event(&mut self, e: Event) {
        if self.events.len() >= self.max_events {
            self.events.pop_front();
            self.stats.events_dropped += 1;
        }
        self.events.push_back(e);
    }

    /// Queues an SDO transfer; it starts at once when the node's channel is free.
    pub fn submit(&mut self, now_us: u64, node: u8, req: SdoRequest) -> Result<RequestId, SubmitError> {
        self.submit_with_timeout(now_us, node, req, self.sdo_timeout_ms)
    }

    pub fn submit_with_timeout(
        &mut self,
        now_us: u64,
        node: u8,
        req: SdoRequest,
        timeout_ms: u64,
    ) -> Result<RequestId, SubmitError> {
        if !(1..=127).contains(&node) {
            return Err(SubmitError::BadNode(node));
        }
        let max = self.max_queue;
        let n = self.sdo.entry(node).or_insert_with(|| NodeSdo {
            client: SdoClient::new(node),
            queue: VecDeque::new(),
            current: None,
        });
        if n.queue.len() >= max {
            return Err(SubmitError::QueueFull(max));
        }
        let id = self.next_id;
        self.next_id += 1;
        n.queue.push_back((id, req, timeout_ms));
        self.start_next(now_us, node);
        self.release(now_us);
        Ok(id)
    }

    fn start_next(&mut self, now_us: u64, node: u8) {
        let Some(n) = self.sdo.get_mut(&node) else { return };
        if n.current.is_some() {
            return;
        }
        let Some((id, req, timeout)) = n.queue.pop_front() else { return };
        n.client.timeout_ms = timeout;
        let first = match &req {
            SdoRequest::Upload { index, sub } => n.client.upload(now_us, *index, *sub),
            SdoRequest::Download { index, sub, data } => n.client.download(now_us, *index, *sub, data),
            SdoRequest::BlockUpload { index, sub } => n.client.upload_block(now_us, *index, *sub),
            SdoRequest::BlockDownload { index, sub, data } => n.client.download_block(now_us, *index, *sub, data),
        };
        n.current = Some(id);
        n.client.hold_until_released();
        let rid = n.client.request_id();
        self.tx.push(CanFrame::full(rid, first));
    }

    fn sdo_step(&mut self, now_us: u64, node: u8, step: Step) {
        let Some(n) = self.sdo.get_mut(&node) else { return };
        let rid = n.client.request_id();
        match step {
            Step::Send(f) => self.tx.push(CanFrame::full(rid, f)),
            Step::SendBlock(fs) => {
                for f in fs {
                    self.tx.push(CanFrame::full(rid, f));
                }
            }
            Step::Ignore => {}
            Step::Done(result, abort) => {
                // What the transfer still had waiting for its slots never goes out: a block's
                // segments after the server's abort would reach its next transfer, and a
                // request that timed out before it went out would pile up behind the next
                // (127 nodes read every 50 ms queued 5,000 frames a second for a share of
                // 1,852: the queue grew without bound).
                self.tx.remove(rid);
                if let Some(a) = abort {
                    self.tx.push(CanFrame::full(rid, a));
                }
                if let Some(id) = n.current.take() {
                    self.event(Event::SdoDone { id, node, result });
                }
                self.start_next(now_us, node);
            }
        }
    }

    /// An NMT command (0x01 start, 0x02 stop, 0x80 pre-operational, 0x81 reset node, 0x82
    /// reset communication) to a node or to all (0); a start of a held node is refused.
    pub fn nmt_command(&mut self, cs: u8, node: u8) -> Result<(), Held> {
        self.nmt.command(cs, node)
    }

    /// The next check the configuration manager has to run: a node and its boot. At most one
    /// per node waits (the latest boot), so none is ever dropped and the queue never grows
    /// past the node count.
    pub fn poll_verify_request(&mut self) -> Option<(u8, u32)> {
        self.verify_pending.pop_first()
    }

    /// Queues an LSS exchange (the bus has one LSS channel: they run one at a time, and at
    /// most [`crate::lss::MAX_QUEUE`] wait).
    pub fn submit_lss(&mut self, now_us: u64, ex: Exchange) -> Result<RequestId, SubmitError> {
        let id = self.next_id;
        self.lss.submit(now_us, id, ex)?;
        self.next_id += 1;
        self.collect_lss();
        self.release(now_us);
        Ok(id)
    }

    fn collect_lss(&mut self) {
        while let Some((id, answer)) = self.lss.poll_done() {
            self.event(Event::LssDone { id, answer });
        }
        while let Some(f) = self.lss.poll_transmit() {
            self.tx.push(f);
        }
    }

    /// Any frame to send on the bus (not through the core's services): LSS, SYNC, a tool's;
    /// within the clients' budget, from the next `handle_timeout` (due at once if it allows).
    pub fn send_raw(&mut self, frame: CanFrame) {
        self.tx.push(frame);
    }

    /// Lets the clients' frames out, fairly by node, as far as the budget allows now.
    fn release(&mut self, now_us: u64) {
        while !self.tx.is_empty() && self.budget.take(now_us) {
            let Some(f) = self.tx.pop() else { break };
            self.ready.push_back(f);
            if f.id() == crate::lss::MASTER_ID {
                self.lss.sent(now_us);
                self.collect_lss();
            } else if let Some(n) = myohand_wire::cob::sdo_rx_node(f.id()).and_then(|node| self.sdo.get_mut(&node)) {
                n.client.released(now_us);
            }
        }
    }

    pub fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.stats.frames_in += 1;
        let id = frame.id();
        match cob::classify(id) {
            Cob::LssSlave => {
                self.lss.handle_frame(now_us, frame.data());
                self.collect_lss();
            }
            Cob::ErrorControl(_) => {
                if frame.len() != 1 {
                    self.stats.malformed += 1;
                }
                self.nmt.handle_frame(now_us, frame);
            }
            Cob::SdoTx(node) => {
                if let Some(n) = self.sdo.get_mut(&node) {
                    if n.current.is_some() {
                        let step = n.client.handle_response(now_us, frame.data());
                        self.sdo_step(now_us, node, step);
                    }
                }
            }
            Cob::Emcy(_) => match Emcy::decode(id, frame.data()) {
                Some(emcy) => {
                    self.stats.emcys += 1;
                    if self.emcy_log.len() >= self.emcy_capacity {
                        self.emcy_log.pop_front();
                    }
                    self.emcy_log.push_back((now_us, emcy));
                    self.event(Event::Emcy { at_us: now_us, emcy });
                }
                None => self.stats.malformed += 1,
            },
            _ => {
                if let Some((layout, signals)) = self.pdo.decode(id, frame.data()) {
                    let (node, pdo) = (layout.node, layout.pdo);
                    self.stats.pdos += 1;
                    self.event(Event::Pdo { at_us: now_us, node, pdo, signals });
                }
            }
        }
        self.collect_nmt();
        self.release(now_us);
    }

    fn collect_nmt(&mut self) {
        while let Some(e) = self.nmt.poll_event() {
            if let MasterEvent::VerifyNeeded { node, boot } = e {
                self.verify_pending.insert(node, boot);
            }
            self.event(Event::Nmt(e));
        }
    }

    pub fn handle_timeout(&mut self, now_us: u64) {
        self.nmt.handle_timeout(now_us);
        self.collect_nmt();
        self.lss.handle_timeout(now_us);
        self.collect_lss();
        let due: Vec<u8> = self
            .sdo
            .iter()
            .filter(|(_, n)| n.client.deadline_us().is_some_and(|d| now_us >= d))
            .map(|(k, _)| *k)
            .collect();
        for node in due {
            let step = self.sdo.get_mut(&node).and_then(|n| n.client.handle_timeout(now_us));
            if let Some(step) = step {
                self.sdo_step(now_us, node, step);
            }
        }
        self.release(now_us);
    }

    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        let f = self.nmt.poll_transmit().or_else(|| self.ready.pop_front());
        if f.is_some() {
            self.stats.frames_out += 1;
        }
        f
    }

    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When `handle_timeout` must next be called.
    pub fn poll_timeout(&self) -> u64 {
        let sdo = self.sdo.values().filter_map(|n| n.client.deadline_us()).chain(self.lss.deadline_us()).min();
        let held = (!self.tx.is_empty()).then(|| self.budget.ready_at_us());
        let nmt = self.nmt.poll_timeout();
        sdo.into_iter().chain(held).fold(nmt, u64::min)
    }

    /// Whether a client waits for an answer from the bus (an SDO transfer or an LSS exchange
    /// under way): the shell then times its coalesced reads exactly.
    pub fn awaiting_answers(&self) -> bool {
        self.sdo.values().any(|n| n.current.is_some()) || self.lss.deadline_us().is_some()
    }

    /// The clients' frames waiting for their share of the bus.
    pub fn queued(&self) -> usize {
        self.tx.len()
    }

    /// Transfers waiting or running for a node.
    pub fn pending(&self, node: u8) -> usize {
        self.sdo.get(&node).map_or(0, |n| n.queue.len() + usize::from(n.current.is_some()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::budget::BURST_FRAMES;

    fn drain(c: &mut Core) -> Vec<CanFrame> {
        std::iter::from_fn(|| c.poll_transmit()).collect()
    }

    #[test]
    fn transfers_to_one_node_queue_and_to_two_nodes_run_in_parallel() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        let a = c.submit(0, 16, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        let b = c.submit(0, 16, SdoRequest::Upload { index: 0x1017, sub: 0 }).unwrap();
        let x = c.submit(0, 17, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        let out = drain(&mut c);
        assert_eq!(out.iter().map(|f| f.id()).collect::<Vec<_>>(), vec![0x610, 0x611], "one per node");
        assert_eq!(c.pending(16), 2);
        // Node 16 answers the first: the second starts.
        c.handle_frame(10, &CanFrame::new(0x590, &[0x43, 0x00, 0x10, 0, 1, 2, 3, 4]).unwrap());
        assert_eq!(c.poll_event(), Some(Event::SdoDone { id: a, node: 16, result: Ok(vec![1, 2, 3, 4]) }));
        let out = drain(&mut c);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].data()[1..3], [0x17, 0x10]);
        // Node 17 never answers: timeout, abort on the bus.
        c.handle_timeout(2_000_000);
        let mut done = vec![];
        while let Some(e) = c.poll_event() {
            done.push(e);
        }
        assert!(done
            .iter()
            .any(|e| matches!(e, Event::SdoDone { id, result: Err(SdoError::Timeout(_)), .. } if *id == x)));
        assert!(done.iter().any(|e| matches!(e, Event::SdoDone { id, .. } if *id == b)));
        let aborts = drain(&mut c);
        assert!(aborts.iter().all(|f| f.data()[0] == 0x80), "{aborts:?}");
    }

    /// The clients' frames stay within their share of the bus (half of 1 Mbit/s: 1,852
    /// frames/s after a burst of 16), in order, and the master's heartbeat is outside it: on
    /// time whatever the clients ask.
    #[test]
    fn the_clients_share_of_the_bus_is_bounded_and_the_heartbeat_is_not_in_it() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 10;
        for node in 2..=127 {
            for _ in 0..4 {
                c.submit(0, node, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
            }
        }
        let (mut sdo, mut beats, mut now) = (vec![], vec![], 0u64);
        while now <= 80_000 {
            c.handle_timeout(now);
            while let Some(f) = c.poll_transmit() {
                match f.id() {
                    0x701 => beats.push(now),
                    0x602..=0x67F => sdo.push((now, f.id())),
                    other => panic!("{other:x}"),
                }
            }
            now = c.poll_timeout().max(now + 1);
        }
        // 126 first requests (one per node: the others wait for their answers).
        assert_eq!(sdo.len(), 126, "each node's first request went out");
        let last = sdo.last().unwrap().0;
        let expected = (126.0 - 16.0) / c.budget.frames_per_s() * 1e6;
        assert!((last as f64 - expected).abs() < 1000.0, "the last at {last} us, the share says {expected:.0}");
        assert!(sdo.windows(2).all(|w| w[0].1 < w[1].1), "in the order asked");
        assert_eq!(beats, (0..=8).map(|k| k * 10_000).collect::<Vec<_>>(), "the heartbeat on time");
    }

    /// A tool streaming frames at node 17 (raw, 64 of them, past the burst) and then a read of
    /// node 16: the read goes out with the next slot, not behind the stream's 48 waiting.
    #[test]
    fn a_stream_at_one_node_does_not_hold_another_nodes_request_back() {
        let mut c = Core::new(1);
        for b in 0..64u8 {
            c.send_raw(CanFrame::new(0x611, &[b]).unwrap());
        }
        c.handle_timeout(0);
        let mut sent = vec![];
        while let Some(f) = c.poll_transmit() {
            sent.push(f.id());
        }
        assert_eq!(sent.iter().filter(|&&id| id == 0x611).count() as f64, BURST_FRAMES, "the burst");
        c.submit(0, 16, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        let (mut now, mut order) = (0u64, vec![]);
        while order.len() < 3 {
            now = c.poll_timeout().max(now + 1);
            c.handle_timeout(now);
            while let Some(f) = c.poll_transmit() {
                if f.id() != 0x701 {
                    order.push((now, f.id(), f.data()[0]));
                }
            }
        }
        let slot = (1e6 / c.budget.frames_per_s()).ceil() as u64;
        assert_eq!(order[0].1, 0x610, "node 16's request first: {order:x?}");
        assert!(order[0].0 <= slot, "within one slot ({slot} us): at {} us", order[0].0);
        assert_eq!((order[1].1, order[1].2, order[2].2), (0x611, 16, 17), "then the stream, in its order");
    }

    /// 126 nodes read again as soon as each read ends, with a 50 ms timeout, and none
    /// answers: 2,520 requests and as many aborts a second asked of a share of 1,852 frames.
    /// What timed out before it went out is dropped with its transfer, so the queue stays
    /// within a request and an abort per node (it grew by 3,000 frames a second) and the
    /// share is used to the full.
    #[test]
    fn transfers_that_time_out_before_they_go_out_leave_nothing_queued() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        let (mut now, mut most, mut out) = (0u64, 0usize, 0usize);
        while now < 10_000_000 {
            for node in 2..=127 {
                if c.pending(node) == 0 {
                    c.submit_with_timeout(now, node, SdoRequest::Upload { index: 0x1000, sub: 0 }, 50).unwrap();
                }
            }
            c.handle_timeout(now);
            out += drain(&mut c).len();
            while c.poll_event().is_some() {}
            most = most.max(c.queued());
            now = c.poll_timeout().max(now + 1);
        }
        assert!(most <= 2 * 126, "{most} frames queued at most");
        let share = 10.0 * c.budget.frames_per_s();
        assert!(out as f64 >= 0.95 * share && out as f64 <= share + BURST_FRAMES, "{out} frames out in 10 s");
    }

    /// Issue 29, item 5: a transfer queued behind the clients' share of the bus is timed from
    /// its request's release onto the bus, not its submission. Reads to every node at once
    /// with a 20 ms timeout: the last requests leave about 60 ms later; each still goes out,
    /// and times out 20 ms after its own release (the oracle: the frames as they leave).
    #[test]
    fn an_sdo_timeout_counts_from_the_requests_release_onto_the_bus() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        c.sdo_timeout_ms = 20;
        for node in 1..=127 {
            c.submit(0, node, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        }
        let (mut now, mut released, mut timed_out) = (0u64, BTreeMap::new(), BTreeMap::new());
        while timed_out.len() < 127 && now < 1_000_000 {
            c.handle_timeout(now);
            for f in drain(&mut c) {
                if let Some(node) = myohand_wire::cob::sdo_rx_node(f.id()) {
                    // The first frame of a node is its request; its abort after the timeout
                    // follows later.
                    released.entry(node).or_insert(now);
                }
            }
            while let Some(e) = c.poll_event() {
                if let Event::SdoDone { node, result: Err(crate::sdo_client::SdoError::Timeout(_)), .. } = e {
                    timed_out.insert(node, now);
                }
            }
            now = c.poll_timeout().clamp(now + 1, now + 1000);
        }
        assert_eq!(released.len(), 127, "every request went out");
        let last = *released.values().max().unwrap();
        assert!(last >= 40_000, "the share of the bus held the last ones back: {last} us");
        for (node, t) in &timed_out {
            let waited = t - released[node];
            assert!((20_000..=21_000).contains(&waited), "node {node}: timed out {waited} us after its release");
        }
    }

    /// Issue 29, item 5: the LSS channel's queue is bounded, and an exchange's timeout counts
    /// from its request's release too.
    #[test]
    fn the_lss_queue_is_bounded_and_its_timeout_counts_from_the_release() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        let ex = Exchange { request: [0x5E, 0, 0, 0, 0, 0, 0, 0], answered: true, timeout_us: 10_000 };
        // The one running and MAX_QUEUE waiting; one more is refused.
        for _ in 0..=crate::lss::MAX_QUEUE {
            c.submit_lss(0, ex).unwrap();
        }
        assert_eq!(c.submit_lss(0, ex), Err(SubmitError::LssQueueFull(crate::lss::QueueFull)));
        // The budget spent on other frames first: the LSS request waits for its slot.
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        for node in 1..=60 {
            c.submit(0, node, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        }
        c.submit_lss(0, ex).unwrap();
        let (mut now, mut sent_at, mut done_at) = (0u64, None, None);
        while done_at.is_none() && now < 1_000_000 {
            c.handle_timeout(now);
            if drain(&mut c).iter().any(|f| f.id() == crate::lss::MASTER_ID) {
                sent_at.get_or_insert(now);
            }
            while let Some(e) = c.poll_event() {
                if matches!(e, Event::LssDone { answer: None, .. }) {
                    done_at = Some(now);
                }
            }
            now = c.poll_timeout().clamp(now + 1, now + 1000);
        }
        let (sent, done) = (sent_at.expect("the LSS request went out"), done_at.expect("it timed out"));
        assert!(sent > 10_000, "it waited for the bus: {sent} us");
        assert!((10_000..=11_000).contains(&(done - sent)), "timed out {} us after its release", done - sent);
    }

    /// A client sending an unanswered LSS command again as soon as the last is done (each is
    /// done once its frame is queued): one frame waits at a time, and the exchanges go at the
    /// clients' share of the bus (the frames piled up, one more per command, without bound).
    #[test]
    fn unanswered_lss_exchanges_wait_for_their_frames() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        let ex = Exchange { request: [0x04, 0, 0, 0, 0, 0, 0, 0], answered: false, timeout_us: 0 };
        let (mut now, mut out, mut waiting) = (0u64, 0usize, false);
        for _ in 0..20_000 {
            if !waiting {
                c.submit_lss(now, ex).unwrap();
                waiting = true;
            }
            assert!(c.queued() <= 1, "{} LSS frames waiting", c.queued());
            while let Some(e) = c.poll_event() {
                waiting &= !matches!(e, Event::LssDone { .. });
            }
            c.handle_timeout(now);
            out += drain(&mut c).iter().filter(|f| f.id() == crate::lss::MASTER_ID).count();
            if waiting {
                now = c.poll_timeout().min(now + 1000).max(now + 1);
            }
        }
        let share = now as f64 / 1e6 * c.budget.frames_per_s();
        assert!(now > 1_000_000, "time went on: {now} us");
        assert!(out as f64 >= 0.95 * share && out as f64 <= share + BURST_FRAMES + 1.0, "{out} frames in {now} us");
    }

    /// A block download the server aborts after its first 16 segments went out (the burst):
    /// the 4 still waiting for their slots never go out after the abort.
    #[test]
    fn a_blocks_segments_do_not_go_out_after_the_servers_abort() {
        let mut c = Core::new(1);
        c.nmt.heartbeat_ms = 0;
        let data = vec![0x5A; 7 * 20];
        c.submit(0, 16, SdoRequest::BlockDownload { index: 0x2000, sub: 1, data }).unwrap();
        assert_eq!(drain(&mut c).len(), 1, "the initiate");
        c.handle_timeout(100_000); // the burst saved up again
        c.handle_frame(100_000, &CanFrame::new(0x590, &[0xA4, 0x00, 0x20, 1, 127, 0, 0, 0]).unwrap());
        let first = drain(&mut c);
        assert_eq!(first.len() as f64, BURST_FRAMES, "the burst of segments");
        assert!(c.queued() > 0, "segments wait for their slots");
        c.handle_frame(100_100, &CanFrame::new(0x590, &[0x80, 0x00, 0x20, 1, 0x00, 0x00, 0x02, 0x06]).unwrap());
        assert!(matches!(c.poll_event(), Some(Event::SdoDone { result: Err(SdoError::Aborted(_)), .. })));
        assert_eq!(c.queued(), 0);
        let mut now = 100_100;
        for _ in 0..100 {
            now += 1000;
            c.handle_timeout(now);
            assert_eq!(drain(&mut c), vec![], "nothing after the abort");
        }
    }

    #[test]
    fn bad_nodes_and_full_queues_are_refused() {
        let mut c = Core::new(1);
        assert_eq!(c.submit(0, 0, SdoRequest::Upload { index: 0, sub: 0 }), Err(SubmitError::BadNode(0)));
        assert_eq!(c.submit(0, 128, SdoRequest::Upload { index: 0, sub: 0 }), Err(SubmitError::BadNode(128)));
        c.max_queue = 2;
        for _ in 0..3 {
            c.submit(0, 5, SdoRequest::Upload { index: 0x1000, sub: 0 }).unwrap();
        }
        assert_eq!(c.submit(0, 5, SdoRequest::Upload { index: 0x1000, sub: 0 }), Err(SubmitError::QueueFull(2)));
    }

    #[test]
    fn emcy_pdo_and_malformed_frames() {
        let mut c = Core::new(1);
        c.pdo.add_hand(16);
        c.handle_frame(5, &CanFrame::new(0x90, &[0x10, 0x42, 0x81, 0, 0, 0, 0, 0]).unwrap());
        c.handle_frame(6, &CanFrame::new(0x90, &[0x10]).unwrap());
        c.handle_frame(7, &CanFrame::new(0x190, &[2, 1, 0x10, 0x27, 0xC2, 0x01, 0, 0]).unwrap());
        c.handle_frame(8, &CanFrame::new(0x710, &[0x05, 0x00]).unwrap());
        let ev: Vec<Event> = std::iter::from_fn(|| c.poll_event()).collect();
        assert!(matches!(ev[0], Event::Emcy { emcy: Emcy { node: 16, code: 0x4210, .. }, .. }));
        assert!(matches!(&ev[1], Event::Pdo { node: 16, pdo: 1, signals, .. } if signals.len() == 5));
        assert_eq!(c.stats().malformed, 2);
        assert_eq!(c.emcy_log().count(), 1);
    }

    #[test]
    fn the_event_queue_is_bounded() {
        let mut c = Core::new(1);
        c.max_events = 10;
        for i in 0..100 {
            c.handle_frame(i, &CanFrame::new(0x90, &[0, 0, 0, 0, 0, 0, 0, 0]).unwrap());
        }
        assert_eq!(std::iter::from_fn(|| c.poll_event()).count(), 10);
        assert_eq!(c.stats().events_dropped, 90);
    }
}
