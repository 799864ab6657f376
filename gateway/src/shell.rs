//! The gateway's tokio shell around the sans-I/O [`Core`]: one task owns the core and reads
//! the bus, on a thread and runtime of its own ([`Gateway::spawn`]); a writer task sends (a full bus queue never blocks the reader); requests come in
//! on a bounded channel and are answered through oneshots; events go out on a broadcast
//! channel (a slow subscriber lags and is told so, it never slows the bus). The interface
//! is reopened when it goes down.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use myohand_bus::canbus::{AsyncCanBus, BusError, BusEvent};
use myohand_wire::CanFrame;
use serde::Serialize;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

use crate::timer::Deadline;
use myohand_master::master::{Core, Event, RequestId, SdoRequest, SubmitError};
use myohand_master::nmt_master::MasterEvent;
use myohand_master::pdo::Signal;
use myohand_master::sdo_client::SdoError;

/// Why a request through the gateway failed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Sdo(#[from] SdoError),
    #[error(transparent)]
    Submit(#[from] SubmitError),
    #[error(transparent)]
    Held(#[from] myohand_master::nmt_master::Held),
    #[error("node {0} is not held")]
    NotHeld(u8),
    #[error("the gateway is shutting down")]
    Stopped,
}

/// One row of the node table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NodeRow {
    pub node: u8,
    pub state: &'static str,
    pub alive: bool,
    pub boots: u32,
    pub last_seen_ms: u64,
    /// Why the node is held in pre-operational (verified before operational), if it is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub held: Option<String>,
}

/// A node found by [`Gateway::scan`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanRow {
    pub node: u8,
    pub device_type: u32,
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
    pub revision: Option<u32>,
    pub serial: Option<u32>,
}

/// An EMCY as the gateway keeps it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EmcyRow {
    pub at_ms: u64,
    pub node: u8,
    pub code: String,
    pub register: u8,
    pub info: String,
    pub meaning: &'static str,
}

/// What subscribers get (and the SSE stream and the event log carry, as JSON).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum GwEvent {
    NodeUp {
        node: u8,
    },
    NodeDown {
        node: u8,
    },
    StateChanged {
        node: u8,
        from: &'static str,
        to: &'static str,
    },
    Rebooted {
        node: u8,
    },
    Emcy(EmcyRow),
    Pdo {
        at_ms: f64,
        node: u8,
        pdo: u8,
        signals: Vec<Signal>,
    },
    Bus {
        condition: String,
    },
    Config {
        node: u8,
        outcome: String,
    },
    /// A node with an approved configuration booted: held in pre-operational until checked.
    Held {
        node: u8,
        boot: u32,
    },
    /// An operator started a held node anyway (what was overridden).
    Override {
        node: u8,
        overridden: String,
    },
    /// A locked write, a restore or an unlock was refused: the gateway has no access key
    /// (it never falls back to the factory key).
    NoKey {
        node: u8,
        action: String,
    },
}

/// The NMT master's events as the daemon publishes them (states in words).
impl From<MasterEvent> for GwEvent {
    fn from(m: MasterEvent) -> GwEvent {
        match m {
            MasterEvent::Up { node } => GwEvent::NodeUp { node },
            MasterEvent::Down { node } => GwEvent::NodeDown { node },
            MasterEvent::StateChanged { node, from, to } => {
                GwEvent::StateChanged { node, from: from.name(), to: to.name() }
            }
            MasterEvent::Rebooted { node } => GwEvent::Rebooted { node },
            MasterEvent::VerifyNeeded { node, boot } => GwEvent::Held { node, boot },
        }
    }
}

/// Counters of the shell and the core.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GwStats {
    pub core: myohand_master::master::Stats,
    /// Frames the writer could not queue (the bus was full for too long).
    pub tx_dropped: u64,
    pub reconnects: u64,
    pub bus_errors: u64,
    pub up: bool,
}

enum Cmd {
    Sdo {
        node: u8,
        req: SdoRequest,
        timeout_ms: Option<u64>,
        reply: oneshot::Sender<Result<Vec<u8>, GatewayError>>,
    },
    Nmt {
        cs: u8,
        node: u8,
        reply: oneshot::Sender<Result<(), myohand_master::nmt_master::Held>>,
    },
    /// The configuration manager: where checks are asked for, which nodes have an approved
    /// configuration, and each check's outcome.
    Verifier {
        tx: mpsc::UnboundedSender<(u8, u32)>,
        nodes: Vec<u8>,
        reply: oneshot::Sender<()>,
    },
    RequireVerification {
        node: u8,
        on: bool,
    },
    Verified {
        node: u8,
        boot: u32,
        result: Result<(), String>,
    },
    Override {
        node: u8,
        reply: oneshot::Sender<Option<String>>,
    },
    Raw(CanFrame),
    Nodes(oneshot::Sender<Vec<NodeRow>>),
    Emcy(oneshot::Sender<Vec<EmcyRow>>),
    Stats(oneshot::Sender<GwStats>),
    SdoTimeout(u64),
    Publish(GwEvent),
    Lss {
        ex: myohand_master::lss::Exchange,
        reply: LssReply,
    },
}

/// Where an LSS exchange's answer goes: the answer (or none), or why it was not queued.
type LssReply = oneshot::Sender<Result<Option<[u8; 8]>, GatewayError>>;

/// A handle on a running gateway (cheap to clone).
#[derive(Clone)]
pub struct Gateway {
    cmd: mpsc::Sender<Cmd>,
    events: broadcast::Sender<Arc<GwEvent>>,
}

/// How the gateway is set up.
pub struct Options {
    pub node_id: u8,
    pub heartbeat_ms: u16,
    /// Nodes whose PDOs decode by the hand's dictionary.
    pub hands: Vec<u8>,
    pub eds: Vec<(u8, myohand_master::eds::Eds)>,
    pub sdo_timeout_ms: u64,
    /// A node silent this long is down.
    pub node_timeout_ms: u64,
    /// Nodes with an approved configuration, held in pre-operational at each boot until it
    /// is verified (`config::spawn`): known from the first frame, so no boot is started
    /// unverified before the configuration manager is up.
    pub verify: Vec<u8>,
    /// The bus core thread's real-time priority (SCHED_FIFO), if any ([`Gateway::spawn`]).
    pub rt_priority: Option<u8>,
    /// The bus's bit rate, and the share of it the clients' frames may take
    /// ([`myohand_master::budget::Budget`]).
    pub bitrate: u32,
    pub client_bus_share: f64,
    /// The core's timers on tokio's clock (millisecond resolution) instead of the real one
    /// (timer.rs, exact to the microsecond): for a runtime whose clock is paused.
    pub paused_clock: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            node_id: 1,
            heartbeat_ms: 100,
            hands: vec![16],
            eds: vec![],
            sdo_timeout_ms: 1000,
            node_timeout_ms: 3000,
            verify: vec![],
            rt_priority: None,
            bitrate: 1_000_000,
            client_bus_share: 0.5,
            paused_clock: false,
        }
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1-99).
#[allow(unsafe_code)] // nix does not wrap sched_setscheduler
pub fn set_realtime(priority: u8) -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: priority as libc::c_int };
    // SAFETY: `param` is a valid sched_param for the call's duration; pid 0 is this thread.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn emcy_row(at_us: u64, e: &myohand_master::emcy::Emcy) -> EmcyRow {
    EmcyRow {
        at_ms: at_us / 1000,
        node: e.node,
        code: format!("0x{:04X}", e.code),
        register: e.register,
        info: e.info.iter().map(|b| format!("{b:02X}")).collect(),
        meaning: e.meaning(),
    }
}

impl Gateway {
    /// Starts the gateway's bus core on a thread of its own (`myohand-bus`, with its own
    /// one-thread runtime): `open` gives the bus (called again to reconnect), on that thread.
    /// The master's heartbeat, the bus I/O, the NMT, SDO and PDO services and the node table
    /// live there; the clients (309-3, HTTP, SSE and its JSON, the configuration manager)
    /// reach it only through the bounded request channel and the broadcast of events, so a
    /// flood of them, or a client's handler that blocks its thread, never delays a frame the
    /// hands watch (`benches/flood.rs` measures it; `tests/daemon.rs` blocks the clients'
    /// thread and watches the heartbeat).
    pub fn spawn<B, F>(opts: Options, open: F) -> Gateway
    where
        B: AsyncCanBus + 'static,
        F: FnMut() -> Result<B, BusError> + Send + 'static,
    {
        let (gw, cmd_rx, events) = Gateway::channels();
        let started = std::thread::Builder::new().name("myohand-bus".into()).spawn(move || {
            if let Some(p) = opts.rt_priority {
                match set_realtime(p) {
                    Ok(()) => tracing::info!("bus core at real-time priority {p} (SCHED_FIFO)"),
                    Err(e) => tracing::warn!("bus core at the normal priority: SCHED_FIFO {p} refused ({e})"),
                }
            }
            match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                Ok(rt) => rt.block_on(core_task(opts, open, cmd_rx, events)),
                // Every request then fails with `Stopped`, which says so.
                Err(e) => tracing::error!("cannot start the bus core's runtime: {e}"),
            }
        });
        if let Err(e) = started {
            tracing::error!("cannot start the bus core's thread: {e}");
        }
        gw
    }

    /// The same bus core as a task on the caller's runtime, sharing its thread with whatever
    /// else runs there: what the gateway did before the core had a thread of its own, kept
    /// as the flood benchmark's control and for a caller that wants one thread in all.
    pub fn spawn_shared<B, F>(opts: Options, open: F) -> Gateway
    where
        B: AsyncCanBus + 'static,
        F: FnMut() -> Result<B, BusError> + Send + 'static,
    {
        let (gw, cmd_rx, events) = Gateway::channels();
        tokio::spawn(core_task(opts, open, cmd_rx, events));
        gw
    }

    /// The bounded channels between the clients and the core: requests (1,024 waiting at
    /// most; a sender waits for room) and events (a ring of 4,096: a subscriber that falls
    /// behind is told it lagged, the core never waits for it).
    fn channels() -> (Gateway, mpsc::Receiver<Cmd>, broadcast::Sender<Arc<GwEvent>>) {
        let (cmd, cmd_rx) = mpsc::channel(1024);
        let (events, _) = broadcast::channel(4096);
        (Gateway { cmd, events: events.clone() }, cmd_rx, events)
    }

    async fn ask<T>(&self, make: impl FnOnce(oneshot::Sender<T>) -> Cmd) -> Result<T, GatewayError> {
        let (tx, rx) = oneshot::channel();
        self.cmd.send(make(tx)).await.map_err(|_| GatewayError::Stopped)?;
        rx.await.map_err(|_| GatewayError::Stopped)
    }

    pub async fn sdo(&self, node: u8, req: SdoRequest, timeout_ms: Option<u64>) -> Result<Vec<u8>, GatewayError> {
        self.ask(|reply| Cmd::Sdo { node, req, timeout_ms, reply }).await?
    }

    pub async fn upload(&self, node: u8, index: u16, sub: u8) -> Result<Vec<u8>, GatewayError> {
        self.sdo(node, SdoRequest::Upload { index, sub }, None).await
    }

    pub async fn download(&self, node: u8, index: u16, sub: u8, data: Vec<u8>) -> Result<(), GatewayError> {
        self.sdo(node, SdoRequest::Download { index, sub, data }, None).await.map(|_| ())
    }

    /// The same from a thread outside the runtime (the configuration manager's jobs).
    pub fn blocking_sdo(&self, node: u8, req: SdoRequest) -> Result<Vec<u8>, GatewayError> {
        let (tx, rx) = oneshot::channel();
        self.cmd
            .blocking_send(Cmd::Sdo { node, req, timeout_ms: None, reply: tx })
            .map_err(|_| GatewayError::Stopped)?;
        rx.blocking_recv().map_err(|_| GatewayError::Stopped)?
    }

    /// An NMT command; a start of a node held in pre-operational is refused ([`Self::override_hold`]).
    pub async fn nmt(&self, cs: u8, node: u8) -> Result<(), GatewayError> {
        Ok(self.ask(|reply| Cmd::Nmt { cs, node, reply }).await??)
    }

    /// An operator's override: starts a node held in pre-operational whatever its check
    /// says; logged, and an event.
    pub async fn override_hold(&self, node: u8) -> Result<(), GatewayError> {
        let was = self.ask(|reply| Cmd::Override { node, reply }).await?.ok_or(GatewayError::NotHeld(node))?;
        tracing::warn!(node, "operator override: node started while {was}");
        Ok(())
    }

    /// Registers the configuration manager: the checks it has to run arrive on the returned
    /// channel, a node and its boot, each boot of a node with an approved configuration
    /// (those that booted before are kept for it); `nodes` are the nodes that have one.
    /// Returns once the core has taken them: a boot it processes after is held.
    pub async fn verifier(&self, nodes: &[u8]) -> Result<mpsc::UnboundedReceiver<(u8, u32)>, GatewayError> {
        let (tx, rx) = mpsc::unbounded_channel();
        let nodes = nodes.to_vec();
        self.ask(|reply| Cmd::Verifier { tx, nodes, reply }).await?;
        Ok(rx)
    }

    /// Whether `node` has an approved configuration (verified at each boot); taking it away
    /// releases a hold on it.
    pub async fn require_verification(&self, node: u8, on: bool) -> Result<(), GatewayError> {
        self.cmd.send(Cmd::RequireVerification { node, on }).await.map_err(|_| GatewayError::Stopped)
    }

    /// A check's outcome (from the configuration manager's thread): passed, the node is
    /// started; failed, it stays held with the reason.
    pub fn blocking_verified(&self, node: u8, boot: u32, result: Result<(), String>) -> Result<(), GatewayError> {
        self.cmd.blocking_send(Cmd::Verified { node, boot, result }).map_err(|_| GatewayError::Stopped)
    }

    pub async fn send_raw(&self, frame: CanFrame) -> Result<(), GatewayError> {
        self.cmd.send(Cmd::Raw(frame)).await.map_err(|_| GatewayError::Stopped)
    }

    pub async fn set_sdo_timeout(&self, ms: u64) -> Result<(), GatewayError> {
        self.cmd.send(Cmd::SdoTimeout(ms)).await.map_err(|_| GatewayError::Stopped)
    }

    pub async fn nodes(&self) -> Result<Vec<NodeRow>, GatewayError> {
        self.ask(Cmd::Nodes).await
    }

    pub async fn emcy_log(&self) -> Result<Vec<EmcyRow>, GatewayError> {
        self.ask(Cmd::Emcy).await
    }

    pub async fn stats(&self) -> Result<GwStats, GatewayError> {
        self.ask(Cmd::Stats).await
    }

    /// One LSS exchange: the answer, or `None`; refused when the LSS channel's queue is full.
    pub async fn lss(&self, ex: myohand_master::lss::Exchange) -> Result<Option<[u8; 8]>, GatewayError> {
        self.ask(|reply| Cmd::Lss { ex, reply }).await?
    }

    /// Fastscan: finds an unconfigured node's LSS address and leaves it in configuration.
    pub async fn lss_fastscan(
        &self,
        timeout_ms: u64,
    ) -> Result<Result<myohand_master::lss::LssAddress, myohand_master::lss::ScanError>, GatewayError> {
        let mut scan = myohand_master::lss::Fastscan::new(timeout_ms * 1000);
        loop {
            match scan.next_exchange() {
                Ok(Some(ex)) => {
                    let a = self.lss(ex).await?;
                    scan.answer(a.is_some());
                }
                Ok(None) => return Ok(Ok(scan.address())),
                Err(e) => return Ok(Err(e)),
            }
        }
    }

    /// LSS configure node-id / store / switch global, each checked; `Err(text)` says which
    /// step the node refused or did not answer.
    pub async fn lss_command(
        &self,
        request: [u8; 8],
        answered: bool,
    ) -> Result<Result<Option<[u8; 8]>, String>, GatewayError> {
        let ex = myohand_master::lss::Exchange { request, answered, timeout_us: 100_000 };
        let a = self.lss(ex).await?;
        Ok(match (answered, a) {
            (false, _) => Ok(None),
            (true, None) => Err("no LSS answer (is a node in LSS configuration state?)".into()),
            (true, Some(f)) if matches!(f[0], 0x11 | 0x13 | 0x17) && f[1] != 0 => {
                Err(format!("the node refused (LSS error {} {})", f[1], f[2]))
            }
            (true, Some(f)) => Ok(Some(f)),
        })
    }

    /// Discovery: reads 0x1000 and the identity (0x1018:1-4) of every node id 1-127 (the
    /// master's own excepted), all nodes in parallel (each has its own SDO channel), with a
    /// short timeout; the nodes that answer.
    pub async fn scan(&self, timeout_ms: u64) -> Result<Vec<ScanRow>, GatewayError> {
        let probes = (1..=127u8).map(|node| {
            let gw = self.clone();
            async move {
                let read = |sub: u8, index: u16| {
                    let gw = gw.clone();
                    async move {
                        gw.sdo(node, SdoRequest::Upload { index, sub }, Some(timeout_ms))
                            .await
                            .ok()
                            .map(|b| myohand_master::od_client::le_u32(&b))
                    }
                };
                let device_type = read(0, 0x1000).await?;
                Some(ScanRow {
                    node,
                    device_type,
                    vendor_id: read(1, 0x1018).await,
                    product_code: read(2, 0x1018).await,
                    revision: read(3, 0x1018).await,
                    serial: read(4, 0x1018).await,
                })
            }
        });
        let rows = futures_util::future::join_all(probes).await;
        Ok(rows.into_iter().flatten().collect())
    }

    /// Events from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<GwEvent>> {
        self.events.subscribe()
    }

    /// Puts an event of another part of the gateway (the configuration manager) on the stream.
    pub fn publish(&self, e: GwEvent) {
        let _ = self.cmd.try_send(Cmd::Publish(e));
    }
}

/// A blocking [`myohand_master::od_client::Sdo`] on one node through the gateway.
pub struct BlockingSdo {
    pub gw: Gateway,
    pub node: u8,
}

impl myohand_master::od_client::Sdo for BlockingSdo {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        flatten(self.gw.blocking_sdo(self.node, SdoRequest::Upload { index, sub }))
    }
    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        flatten(self.gw.blocking_sdo(self.node, SdoRequest::Download { index, sub, data: data.to_vec() })).map(|_| ())
    }
}

fn flatten(r: Result<Vec<u8>, GatewayError>) -> Result<Vec<u8>, SdoError> {
    r.map_err(|e| match e {
        GatewayError::Sdo(s) => s,
        GatewayError::Submit(_) => SdoError::Protocol("the gateway's queue for this node is full"),
        GatewayError::Stopped => SdoError::Protocol("the gateway stopped"),
        GatewayError::Held(_) | GatewayError::NotHeld(_) => SdoError::Protocol("an NMT answer to an SDO request"),
    })
}

/// Sends what the core task could not send at once (the interface's queue was full), in
/// order; `backlog` counts the frames it holds so the core task queues behind them.
async fn writer_task<B: AsyncCanBus + 'static>(
    mut rx: mpsc::Receiver<CanFrame>,
    bus: watch::Receiver<Option<Arc<B>>>,
    backlog: Arc<std::sync::atomic::AtomicUsize>,
) {
    while let Some(f) = rx.recv().await {
        let current = bus.borrow().clone();
        if let Some(b) = current {
            // A frame the bus refuses (down, bus-off, full for 10 ms) is lost; SDO timeouts
            // and heartbeat monitoring report what it costs.
            let _ = b.send(f).await;
        }
        backlog.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
    }
}

/// One event from the bus into the core.
fn process(
    core: &mut Core,
    stats: &mut GwStats,
    r: myohand_bus::canbus::Received,
    now_us: u64,
    publish: &dyn Fn(GwEvent),
) {
    match r.event {
        BusEvent::Frame(f) => core.handle_frame(now_us, &f),
        BusEvent::Error(kind) => {
            stats.bus_errors += 1;
            publish(GwEvent::Bus { condition: kind.to_string() });
        }
    }
}

/// Everything already waiting on the bus (at most `max`); returns how many.
fn drain<B: AsyncCanBus>(
    core: &mut Core,
    stats: &mut GwStats,
    bus: Option<&B>,
    max: usize,
    now_us: &dyn Fn() -> u64,
    publish: &dyn Fn(GwEvent),
) -> usize {
    let Some(bus) = bus else { return 0 };
    let mut n = 0;
    while n < max {
        let Some(r) = bus.try_recv() else { break };
        process(core, stats, r, now_us(), publish);
        n += 1;
    }
    n
}

/// The interval the core reads the bus at under load (4 frames or more per millisecond),
/// instead of waking per frame (on the exact timer while a client waits for an answer, on
/// tokio's otherwise): the CPU it saves is measured in `benches/load.rs`, the latency it adds
/// to an answer (up to the interval) in `tests/benches/floor.rs` and `benches/flood.rs`.
const COALESCE: Duration = Duration::from_millis(1);
/// Frames per millisecond from which the core coalesces its reads (4,000 frames/s: half of
/// a bus of 8-byte frames at 1 Mbit/s).
const LOADED_PER_MS: u32 = 4;

/// Whether `frames` read over a window of `span` are load enough to coalesce the reads: a
/// rate, whatever the window's length.
fn loaded(frames: usize, span: Duration) -> bool {
    frames as u128 * 1000 >= LOADED_PER_MS as u128 * span.as_micros()
}

/// Arms the next coalesced read: on the exact deadline while a client waits for an answer.
/// Returns whether it armed the exact one.
fn arm_poll(exact: &mut Deadline, coarse: &mut Deadline, awaiting: bool) -> bool {
    let at = tokio::time::Instant::now() + COALESCE;
    if awaiting {
        exact.set(at, true)
    } else {
        coarse.set(at, true)
    }
    awaiting
}

/// Whichever of two deadlines fires first (the other, armed before, fires early: one more
/// read of the bus).
async fn either(a: &mut Deadline, b: &mut Deadline) {
    tokio::select! {
        _ = a.fired() => {}
        _ = b.fired() => {}
    }
}

async fn core_task<B, F>(
    opts: Options,
    mut open: F,
    mut cmd_rx: mpsc::Receiver<Cmd>,
    events: broadcast::Sender<Arc<GwEvent>>,
) where
    B: AsyncCanBus + 'static,
    F: FnMut() -> Result<B, BusError> + Send + 'static,
{
    // The core's clock is tokio's, the one its timers run on: the same as the system's in a
    // running gateway, and paused with them in a test or fuzz target (where a clock of its
    // own would leave each timer firing, early, until the real time caught up).
    let start = tokio::time::Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    let mut core = Core::new(opts.node_id);
    core.nmt.heartbeat_ms = opts.heartbeat_ms;
    core.nmt.timeout_ms = opts.node_timeout_ms;
    core.sdo_timeout_ms = opts.sdo_timeout_ms;
    core.budget = myohand_master::budget::Budget::new(opts.bitrate, opts.client_bus_share);
    for &h in &opts.hands {
        core.pdo.add_hand(h);
    }
    for &n in &opts.verify {
        core.nmt.require_verification(n, true);
    }
    for (node, eds) in &opts.eds {
        core.pdo.add_eds(*node, eds);
    }
    let mut stats = GwStats::default();
    let (bus_tx, bus_rx) = watch::channel::<Option<Arc<B>>>(None);
    let (frames_tx, frames_rx) = mpsc::channel::<CanFrame>(1024);
    let backlog = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    tokio::spawn(writer_task(frames_rx, bus_rx, backlog.clone()));
    let mut bus: Option<Arc<B>> = None;
    let mut next_open = tokio::time::Instant::now();
    let mut opened_before = false;
    // The core's deadlines exact to the microsecond (timer.rs): tokio's own round up to the
    // millisecond. The coalesced reads' too while a client waits for an answer (the 1-2 ms
    // tokio's adds is then the client's: the core's SDO read under the flood moved by 1.6-1.8
    // ms at p99 against 0.5-0.9 ms exact, benches/flood.rs), and on tokio's otherwise
    // (re-arming a timerfd at every read cost 1.2 % of a core more at 8,000 PDO frames/s,
    // benches/load.rs).
    let exact = || if opts.paused_clock { Deadline::on_tokio_clock() } else { Deadline::new() };
    let mut timer = exact();
    let (mut poll_exact, mut poll_coarse) = (exact(), Deadline::on_tokio_clock());
    let (mut polling, mut poll_is_exact) = (false, false);
    let mut burst = 0usize;
    let mut window = tokio::time::Instant::now();
    let mut pending: HashMap<RequestId, oneshot::Sender<Result<Vec<u8>, GatewayError>>> = HashMap::new();
    let mut lss_pending: HashMap<RequestId, LssReply> = HashMap::new();
    let mut verifier: Option<mpsc::UnboundedSender<(u8, u32)>> = None;
    let publish = |e: GwEvent| {
        tracing::debug!(target: "myohand_gateway::events", event = ?e);
        let _ = events.send(Arc::new(e));
    };
    loop {
        if bus.is_none() && tokio::time::Instant::now() >= next_open {
            match open() {
                Ok(b) => {
                    let b = Arc::new(b);
                    if opened_before {
                        stats.reconnects += 1;
                    }
                    opened_before = true;
                    stats.up = true;
                    bus_tx.send_replace(Some(b.clone()));
                    bus = Some(b);
                    tracing::info!("bus up");
                    publish(GwEvent::Bus { condition: "up".into() });
                }
                Err(e) => {
                    next_open = tokio::time::Instant::now() + Duration::from_millis(200);
                    tracing::debug!("bus not available: {e}");
                }
            }
        }
        // Nothing due (u64::MAX) is an hour away: re-armed on the next frame or command.
        let deadline = start + Duration::from_micros(core.poll_timeout().min(now_us() + 3_600_000_000));
        let retry = if bus.is_none() { next_open } else { tokio::time::Instant::now() + Duration::from_secs(3600) };
        let wake = deadline.min(retry);
        // Moved earlier, or fired: re-armed. Moved later (a node's heartbeat deadline after each
        // of its frames, a transfer done): left to fire early, which costs one empty timeout
        // here; re-arming it would cost tokio a self-wake (an eventfd write and an extra
        // epoll round) on most frames.
        timer.set(wake, false);
        tokio::select! {
            r = async { bus.as_ref().expect("guarded").recv().await }, if bus.is_some() && !polling => match r {
                Ok(first) => {
                    // The frame that woke us and the rest of its burst, in one go.
                    process(&mut core, &mut stats, first, now_us(), &publish);
                    let n = 1 + drain(&mut core, &mut stats, bus.as_deref(), 255, &now_us, &publish);
                    // Under load, poll every COALESCE instead of waking per frame (as a NIC's
                    // interrupt coalescing does): the socket buffers the interval.
                    // The rate over the window since it was last read (a window spans from
                    // the first frame to the one that ends it, however long the gap: counting
                    // frames alone took a few frames spread over seconds for load).
                    burst += n;
                    let span = window.elapsed();
                    if span >= Duration::from_millis(1) {
                        if loaded(burst, span) {
                            polling = true;
                            poll_is_exact = arm_poll(&mut poll_exact, &mut poll_coarse, core.awaiting_answers());
                        }
                        burst = 0;
                        window = tokio::time::Instant::now();
                    }
                }
                Err(BusError::BusOff) => {
                    // Our controller is off the bus: wait for it to restart.
                    stats.bus_errors += 1;
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                Err(e) => {
                    tracing::warn!("bus lost: {e}");
                    publish(GwEvent::Bus { condition: format!("down: {e}") });
                    stats.up = false;
                    bus = None;
                    bus_tx.send_replace(None);
                    next_open = tokio::time::Instant::now() + Duration::from_millis(200);
                }
            },
            c = cmd_rx.recv() => match c {
                None => break,
                Some(Cmd::Sdo { node, req, timeout_ms, reply }) => {
                    let t = timeout_ms.unwrap_or(core.sdo_timeout_ms);
                    match core.submit_with_timeout(now_us(), node, req, t) {
                        Ok(id) => { pending.insert(id, reply); }
                        Err(e) => { let _ = reply.send(Err(e.into())); }
                    }
                }
                Some(Cmd::Nmt { cs, node, reply }) => { let _ = reply.send(core.nmt_command(cs, node)); }
                Some(Cmd::Verifier { tx, nodes, reply }) => {
                    for n in nodes {
                        core.nmt.require_verification(n, true);
                    }
                    verifier = Some(tx);
                    let _ = reply.send(());
                }
                Some(Cmd::RequireVerification { node, on }) => core.nmt.require_verification(node, on),
                Some(Cmd::Verified { node, boot, result }) => match result {
                    Ok(()) => { core.nmt.verified(node, boot); }
                    Err(reason) => core.nmt.verification_failed(node, boot, reason),
                },
                Some(Cmd::Override { node, reply }) => {
                    let was = core.nmt.override_hold(node).map(|h| h.to_string());
                    if let Some(w) = &was {
                        publish(GwEvent::Override { node, overridden: w.clone() });
                    }
                    let _ = reply.send(was);
                }
                Some(Cmd::Raw(f)) => core.send_raw(f),
                Some(Cmd::SdoTimeout(ms)) => core.sdo_timeout_ms = ms,
                Some(Cmd::Publish(e)) => publish(e),
                Some(Cmd::Lss { ex, reply }) => match core.submit_lss(now_us(), ex) {
                    Ok(id) => {
                        lss_pending.insert(id, reply);
                    }
                    Err(e) => {
                        let _ = reply.send(Err(GatewayError::Submit(e)));
                    }
                },
                Some(Cmd::Nodes(r)) => {
                    let now = now_us();
                    let rows = core.nmt.nodes().iter().map(|(&node, n)| NodeRow {
                        node,
                        state: n.state.name(),
                        alive: n.alive,
                        boots: n.boots,
                        last_seen_ms: now.saturating_sub(n.last_seen_us) / 1000,
                        held: core.nmt.hold(node).map(|h| h.to_string()),
                    }).collect();
                    let _ = r.send(rows);
                }
                Some(Cmd::Emcy(r)) => { let _ = r.send(core.emcy_log().map(|(t, e)| emcy_row(*t, e)).collect()); }
                Some(Cmd::Stats(r)) => { let _ = r.send(GwStats { core: core.stats(), ..stats }); }
            },
            _ = timer.fired() => core.handle_timeout(now_us()),
            _ = either(&mut poll_exact, &mut poll_coarse), if polling => {
                let n = drain(&mut core, &mut stats, bus.as_deref(), 4096, &now_us, &publish);
                if n < 2 {
                    polling = false;
                } else {
                    poll_is_exact = arm_poll(&mut poll_exact, &mut poll_coarse, core.awaiting_answers());
                }
            }
        }
        // A client began to wait while the reads coalesce on tokio's timer: its answer is read
        // on the exact one (else it waited for tokio's tick, up to 2 ms: the floor bench's p99).
        if polling && !poll_is_exact && core.awaiting_answers() {
            poll_is_exact = arm_poll(&mut poll_exact, &mut poll_coarse, true);
        }
        while let Some(f) = core.poll_transmit() {
            // Straight onto the interface when it takes it and nothing waits before it; else
            // behind the writer's backlog.
            use std::sync::atomic::Ordering::AcqRel;
            if backlog.load(std::sync::atomic::Ordering::Acquire) == 0 {
                match bus.as_ref().map(|b| b.try_send(&f)) {
                    Some(Ok(())) => continue,
                    Some(Err(BusError::QueueFull)) | None => {}
                    Some(Err(_)) => continue, // down or bus-off: lost, as on a real controller
                }
            }
            backlog.fetch_add(1, AcqRel);
            if frames_tx.try_send(f).is_err() {
                backlog.fetch_sub(1, AcqRel);
                stats.tx_dropped += 1;
            }
        }
        if let Some(v) = &verifier {
            while let Some(r) = core.poll_verify_request() {
                let _ = v.send(r);
            }
        }
        while let Some(e) = core.poll_event() {
            match e {
                Event::SdoDone { id, result, .. } => {
                    if let Some(reply) = pending.remove(&id) {
                        let _ = reply.send(result.map_err(GatewayError::from));
                    }
                }
                Event::Nmt(m) => publish(m.into()),
                Event::Emcy { at_us, emcy } => publish(GwEvent::Emcy(emcy_row(at_us, &emcy))),
                Event::LssDone { id, answer } => {
                    if let Some(reply) = lss_pending.remove(&id) {
                        let _ = reply.send(Ok(answer));
                    }
                }
                Event::Pdo { at_us, node, pdo, signals } => {
                    // Only built when someone listens: decoding is cheap, JSON is not.
                    if events.receiver_count() > 0 {
                        publish(GwEvent::Pdo { at_ms: at_us as f64 / 1000.0, node, pdo, signals })
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Coalescing starts at a rate of 4 frames per millisecond, not at a count: a few frames
    /// spread over seconds (a heartbeat or two between reads) are no load, and their answers
    /// must not wait for a coalesced read.
    #[test]
    fn load_is_a_rate_not_a_count_of_frames() {
        let ms = Duration::from_millis;
        assert!(loaded(4, ms(1)), "4 frames in 1 ms");
        assert!(loaded(40, ms(10)), "4,000 frames/s");
        assert!(!loaded(3, ms(1)), "3 frames in 1 ms");
        assert!(!loaded(4, ms(2)), "4 frames over 2 ms");
        assert!(!loaded(6, Duration::from_secs(3)), "6 frames over 3 s");
    }
}
