//! The simulated hand in real time, served over socketcand: the loop of `myohand-sim`, as a
//! library function so tests and tools can run it in a thread.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use myohand_device::NvmDevice;

use crate::hand::SimHand;
use crate::plant::{PlantParams, SUBSTEPS};
use crate::sim::Device;
use myohand_bus::canbus::{BusError, BusErrorKind, BusEvent, CanBus, Received, Reconnecting, SocketCan};
use myohand_bus::socketcand::{frame_text, Action, Session};
use myohand_bus::virtual_bus::{EndpointId, VirtualBus};

/// What to serve.
#[derive(Clone, Debug)]
pub struct Options {
    pub node_id: u8,
    pub serial: u32,
    pub bitrate: u32,
    pub plant: PlantParams,
    /// Fault injection: an NMT reset of the hand right after this many SDO downloads (a
    /// power glitch in the middle of a configuration), for tests of interrupted imports.
    pub reset_after_downloads: Option<u32>,
    /// A simulated patient on the EMG inputs, driven through this handle (the gateway's
    /// sim-only endpoint, `myohand-sim --emg`); none: the inputs read 0.
    pub patient: Option<crate::patient::Remote>,
    /// The hand's access key (0x2F00:3) from its start, instead of the factory key: a
    /// gateway's `--sim` hand gets a key of the run's own, never the published one.
    pub access_key: Option<u32>,
}

impl Options {
    /// A hand at 1 Mbit/s with the default plant and no injected glitch.
    pub fn hand(node_id: u8, serial: u32) -> Options {
        Options {
            node_id,
            serial,
            bitrate: 1_000_000,
            plant: PlantParams::default(),
            reset_after_downloads: None,
            patient: None,
            access_key: None,
        }
    }

    /// The simulated hand these options describe.
    fn build<D: NvmDevice>(&self, nvm: D) -> SimHand<D> {
        let mut hand = SimHand::new(self.node_id, nvm, self.plant, self.serial as u64);
        hand.node.set_serial(self.serial);
        if let Some(r) = &self.patient {
            hand.attach_patient(r.clone(), self.serial as u64);
        }
        if let Some(k) = self.access_key {
            // Stored, as a prosthetist's own key is: it outlives the hand's resets.
            hand.node.set_of::<0x2F00, 3>(k);
            if let Err(e) = hand.node.store_persistent().and_then(|()| hand.node.flush_storage(0)) {
                eprintln!("the simulated hand could not store its access key: {e:?}");
            }
        }
        hand
    }
}

/// The injected power glitch of `Options::reset_after_downloads`: counts the SDO download
/// requests to the hand and gives the NMT reset to deliver right after the N-th.
struct Glitch {
    node_id: u8,
    after: Option<u32>,
    downloads: u32,
}

impl Glitch {
    fn new(opts: &Options) -> Glitch {
        Glitch { node_id: opts.node_id, after: opts.reset_after_downloads, downloads: 0 }
    }

    fn after(&mut self, f: &myohand_device::CanFrame) -> Option<myohand_device::CanFrame> {
        use myohand_wire::sdo::SdoRequest;
        let download = f.id() == myohand_wire::cob::sdo_rx(self.node_id)
            && matches!(SdoRequest::decode(f.data()), Ok(SdoRequest::InitiateDownload { .. }));
        if !download || self.after.is_none() {
            return None;
        }
        self.downloads += 1;
        (self.after == Some(self.downloads)).then(|| {
            myohand_wire::nmt::NmtFrame::new(myohand_wire::nmt::NmtCommand::ResetNode, self.node_id).to_frame()
        })
    }
}

struct Client {
    stream: TcpStream,
    session: Session,
    ep: EndpointId,
}

/// Statistics at the end of a run.
#[derive(Clone, Copy, Debug, Default)]
pub struct Served {
    pub frames: u64,
    pub load: f64,
}

/// Binds the socketcand listener (port 0 picks a free one).
pub fn bind(addr: &str) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind(addr)?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// Runs the simulated hand on a real-time virtual bus until `stop`, serving socketcand
/// clients on `listener`.
pub fn run<D: NvmDevice + 'static>(
    opts: &Options,
    nvm: D,
    listener: TcpListener,
    stop: Arc<AtomicBool>,
) -> std::io::Result<Served> {
    let start = Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    let mut bus = VirtualBus::new(opts.bitrate);
    let hand_ep = bus.attach();
    let mut hand = opts.build(nvm);
    let mut clients: Vec<Client> = Vec::new();
    let mut buf = [0u8; 4096];
    let mut glitch = Glitch::new(opts);
    while !stop.load(Ordering::SeqCst) {
        let now = now_us();
        while let Ok((stream, _)) = listener.accept() {
            stream.set_nonblocking(true)?;
            stream.set_nodelay(true)?;
            let mut c = Client { stream, session: Session::new(), ep: bus.attach() };
            let _ = c.stream.write_all(Session::greeting().as_bytes());
            clients.push(c);
        }
        let mut gone = vec![];
        for (i, c) in clients.iter_mut().enumerate() {
            loop {
                match c.stream.read(&mut buf) {
                    Ok(0) => {
                        gone.push(i);
                        break;
                    }
                    Ok(n) => {
                        let mut actions = vec![];
                        c.session.receive(&buf[..n], &mut actions);
                        for a in actions {
                            match a {
                                Action::Reply(t) => {
                                    let _ = c.stream.write_all(t.as_bytes());
                                }
                                Action::Send(f) => {
                                    bus.send(c.ep, f);
                                    if let Some(reset) = glitch.after(&f) {
                                        bus.send(c.ep, reset);
                                    }
                                }
                            }
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(_) => {
                        gone.push(i);
                        break;
                    }
                }
            }
        }
        for i in gone.into_iter().rev() {
            let c = clients.remove(i);
            bus.set_bus_off(c.ep, true); // a vanished client leaves the bus
        }
        loop {
            while let Some(f) = hand.poll_transmit() {
                bus.send(hand_ep, f);
            }
            let delivered = bus.advance(now * 1000, true);
            while let Some((at_ns, f)) = bus.recv(hand_ep) {
                hand.handle_frame(at_ns / 1000, &f);
            }
            for c in clients.iter_mut() {
                while let Some((at_ns, f)) = bus.recv(c.ep) {
                    if c.session.raw() {
                        let _ = c.stream.write_all(frame_text(&f, at_ns / 1000).as_bytes());
                    }
                }
            }
            if !delivered {
                break;
            }
        }
        hand.handle_timeout(now);
        while let Some(f) = hand.poll_transmit() {
            bus.send(hand_ep, f);
        }
        // Sleep until a client writes or connects, the next frame on the virtual wire
        // arrives, or the hand's next tick: a ppoll exact to the microsecond, at most a
        // millisecond so that `stop` is seen.
        let now = now_us();
        let next = [hand.poll_timeout(), bus.next_event_ns().map(|ns| ns.div_ceil(1000))]
            .into_iter()
            .flatten()
            .min()
            .map_or(1000, |t| t.saturating_sub(now).min(1000));
        if next > 0 {
            use std::os::fd::AsFd;
            let mut fds = vec![listener.as_fd()];
            fds.extend(clients.iter().map(|c| c.stream.as_fd()));
            myohand_bus::canbus::wait_any(&fds, nix::poll::PollFlags::POLLIN, Duration::from_micros(next))?;
        }
    }
    Ok(Served { frames: bus.stats().frames, load: bus.load() })
}

/// Where a listener ended up (for port 0).
pub fn local_addr(l: &TcpListener) -> std::io::Result<SocketAddr> {
    l.local_addr()
}

/// Integration steps of the plant between two looks at the bus (of SUBSTEPS a tick): every
/// one (in the VM the look, a system call, costs less than a step of emulated floating point).
const PHYSICS_PART: u32 = 1;

/// A frame from the bus to the hand (and the injected glitch after it).
fn deliver<D: NvmDevice + 'static>(
    hand: &mut SimHand<D>,
    glitch: &mut Glitch,
    served: &mut Served,
    t: u64,
    f: &myohand_device::CanFrame,
) {
    served.frames += 1;
    hand.handle_frame(t, f);
    if let Some(reset) = glitch.after(f) {
        hand.handle_frame(t, &reset);
    }
}

/// Sends what the hand has to send, in order; a full transmit queue keeps the rest for the
/// next round (up to 256 frames, the oldest dropped past that, as a controller's queue).
fn flush<B: CanBus>(
    hand: &mut impl crate::sim::Device,
    bus: &mut B,
    pending: &mut std::collections::VecDeque<myohand_device::CanFrame>,
    served: &mut Served,
) -> Result<(), BusError> {
    while let Some(f) = hand.poll_transmit() {
        pending.push_back(f);
    }
    while let Some(f) = pending.front() {
        match bus.send(f) {
            Ok(()) => {
                served.frames += 1;
                pending.pop_front();
            }
            Err(BusError::QueueFull) => break,
            // Down or bus-off: the frame is lost, as a controller off the bus loses it.
            Err(BusError::Down(_)) | Err(BusError::BusOff) => {
                pending.pop_front();
            }
            Err(e) => return Err(e),
        }
    }
    if pending.len() > 256 {
        pending.drain(..pending.len() - 256);
    }
    Ok(())
}

/// Runs the simulated hand in real time directly on a SocketCAN interface (vcan0, can0)
/// until `stop`. The interface may go down and come back: the hand reopens it.
pub fn run_socketcan<D: NvmDevice + 'static>(
    opts: &Options,
    nvm: D,
    iface: &str,
    stop: Arc<AtomicBool>,
) -> Result<Served, BusError> {
    run_socketcan_scenario(opts, nvm, iface, stop, None).map(|(s, _)| s)
}

/// The same with a scripted scenario: its master gets a socket of its own (frames from one
/// socket reach the others through the kernel's loopback), the plant follows its steps, and
/// the run ends after its duration with the summary.
pub fn run_socketcan_scenario<D: NvmDevice + 'static>(
    opts: &Options,
    nvm: D,
    iface: &str,
    stop: Arc<AtomicBool>,
    scenario: Option<&crate::scenario::Scenario>,
) -> Result<(Served, Option<crate::scenario::Summary>), BusError> {
    let bus = Reconnecting::open(iface)?;
    let master = match scenario {
        Some(s) => Some((SocketCan::open(iface)?, s)),
        None => None,
    };
    run_on_bus(opts, nvm, bus, master, stop)
}

/// The firmware's CANopen node alone (no plant, no hand application) on any bus backend,
/// until `stop`: the bare node the simulated hand's timing is compared with. Its loop waits
/// for a frame until its next deadline (1 ms at most), as the simulated hand's does.
pub fn run_bare_node<B: CanBus>(id: u8, serial: u32, mut bus: B, stop: &AtomicBool) {
    let mut node = myohand_device::Node::new(id, myohand_device::RamNvm::default(), bus.now_us());
    node.set_serial(serial);
    let mut hooks = ();
    while !stop.load(Ordering::Relaxed) {
        let wait = node.poll_timeout().map_or(1000, |t| t.saturating_sub(bus.now_us()).min(1000));
        if let Ok(Some(r)) = bus.recv(Duration::from_micros(wait)) {
            if let Some(f) = r.frame() {
                node.handle_frame(bus.now_us(), f, &mut hooks);
            }
        }
        node.handle_timeout(bus.now_us());
        while let Some(f) = node.poll_transmit() {
            let _ = bus.send(&f);
        }
    }
}

/// The simulated hand in real time on any bus backend (SocketCAN, a [`myohand_bus::canbus::Hub`]
/// port, middleware over either), with an optional scripted master on a second endpoint.
/// Bus errors are counted and bus-off and restarts reported on stderr; a full transmit queue
/// holds frames back until there is room, as a controller does.
pub fn run_on_bus<D: NvmDevice + 'static, B: CanBus, M: CanBus>(
    opts: &Options,
    nvm: D,
    mut bus: B,
    mut master: Option<(M, &crate::scenario::Scenario)>,
    stop: Arc<AtomicBool>,
) -> Result<(Served, Option<crate::scenario::Summary>), BusError> {
    let mut next_ms = 0u64;
    let mut hand = opts.build(nvm);
    hand.defer_physics = true;
    if master.is_some() {
        hand.observed = Some(Default::default());
    }
    let mut pending: std::collections::VecDeque<myohand_device::CanFrame> = Default::default();
    let mut served = Served::default();
    let mut errors = 0u64;
    let mut down = false;
    let mut glitch = Glitch::new(opts);
    let t0 = bus.now_us();
    while !stop.load(Ordering::SeqCst) {
        let now = bus.now_us() - t0;
        if let Some((m, scn)) = master.as_mut() {
            while next_ms * 1000 <= now {
                let mut frames = scn.frames_at(next_ms, opts.node_id);
                if next_ms % 100 == 0 {
                    frames.insert(0, myohand_device::CanFrame::new(0x701, &[0x05]).expect("heartbeat"));
                }
                for f in frames {
                    let _ = m.send(&f);
                }
                hand.advance_physics(SUBSTEPS); // the plant changes between ticks
                scn.apply_plant(next_ms, &mut hand.plant);
                next_ms += 1;
            }
            if next_ms > scn.duration_ms {
                break;
            }
            // The scripted master hears the bus too; it has nothing to do with it.
            while let Ok(Some(_)) = m.recv(Duration::ZERO) {}
        }
        // Wait for a frame until the next control tick (1 ms at most).
        let mut wait = Duration::from_micros(hand.poll_timeout().map_or(1000, |t| t.saturating_sub(now).min(1000)));
        loop {
            match bus.recv(wait) {
                Ok(Some(Received { event: BusEvent::Frame(f), at_us })) => {
                    if std::mem::take(&mut down) {
                        eprintln!("myohand-sim: the bus is back");
                    }
                    deliver(&mut hand, &mut glitch, &mut served, at_us.saturating_sub(t0), &f);
                }
                Ok(Some(Received { event: BusEvent::Error(kind), .. })) => {
                    errors += 1;
                    if matches!(kind, BusErrorKind::BusOff | BusErrorKind::Restarted) {
                        eprintln!("myohand-sim: {kind}");
                    }
                }
                Ok(None) => break,
                Err(BusError::Down(i)) => {
                    if !std::mem::replace(&mut down, true) {
                        eprintln!("myohand-sim: {i} is down; waiting for it to come back");
                    }
                    break;
                }
                Err(BusError::BusOff) => break,
                Err(e) => return Err(e),
            }
            wait = Duration::ZERO;
        }
        // The answers to what arrived go out first, then the tick (which runs the plant) and
        // what it sends: an SDO answer never waits for the physics.
        flush(&mut hand, &mut bus, &mut pending, &mut served)?;
        let now = bus.now_us() - t0;
        hand.handle_timeout(now);
        flush(&mut hand, &mut bus, &mut pending, &mut served)?;
        // The tick's physics in parts, answering what arrived meanwhile between them (a
        // microcontroller's receive interrupt does not wait for its control loop either).
        while hand.advance_physics(PHYSICS_PART) {
            match bus.recv(Duration::ZERO) {
                Ok(Some(Received { event: BusEvent::Frame(f), at_us })) => {
                    deliver(&mut hand, &mut glitch, &mut served, at_us.saturating_sub(t0), &f);
                    flush(&mut hand, &mut bus, &mut pending, &mut served)?;
                }
                Ok(Some(Received { event: BusEvent::Error(_), .. })) => errors += 1,
                // Down, bus-off or nothing: the main loop's wait deals with them.
                _ => {}
            }
        }
    }
    hand.advance_physics(SUBSTEPS);
    if errors > 0 {
        eprintln!("myohand-sim: {errors} error frames");
    }
    let summary = master.map(|_| crate::scenario::Summary::of(&hand.node, hand.observed.take().unwrap_or_default()));
    Ok((served, summary))
}

/// A simulated hand served in real time on a thread of its own until dropped (or
/// [`Background::stop`]ped): the one way tests, benches and `myohand-gateway --sim` run a
/// hand beside their code, on a bus port or behind socketcand.
pub struct Background {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<Served, String>>>,
}

impl Background {
    /// On a bus port (a `Hub`'s, a SocketCAN interface, a fault injector around either),
    /// with a RAM parameter memory.
    pub fn on_bus<B: CanBus + Send + 'static>(opts: Options, port: B) -> Background {
        Background::spawn(move |stop| {
            run_on_bus::<_, _, B>(&opts, myohand_device::RamNvm::default(), port, None, stop)
                .map(|(served, _)| served)
                .map_err(|e| e.to_string())
        })
    }

    /// On a real-time virtual bus of its own, served to socketcand clients on `listener`
    /// (from [`bind`]).
    pub fn on_socketcand(opts: Options, listener: TcpListener) -> Background {
        Background::spawn(move |stop| {
            run(&opts, myohand_device::RamNvm::default(), listener, stop).map_err(|e| e.to_string())
        })
    }

    fn spawn(f: impl FnOnce(Arc<AtomicBool>) -> Result<Served, String> + Send + 'static) -> Background {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        Background { stop, thread: Some(std::thread::spawn(move || f(s))) }
    }

    /// Stops the hand; what it served, or why it ended early.
    pub fn stop(mut self) -> Result<Served, String> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(served)) => served,
            Some(Err(_)) => Err("the simulated hand's thread panicked".into()),
            None => Err("already stopped".into()),
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The hand on the emulated target ([`crate::pil::PilHand`]) bridged to a bus backend (an
/// SLCAN adapter's pty, SocketCAN) until `stop`: python-canopen and `myohand` talk to the
/// firmware on the target through it. The hand's time is the lock-step's, one control tick
/// after another as fast as the emulator serves them and never ahead of real time (under
/// TCG a tick takes a few ms of real time: the hand's clock runs slower than the wall's,
/// which the bus's peers see as a slow hand, never as a wrong one). Frames from the bus
/// reach the target at the hand's time of their arrival.
pub fn run_pil<B: CanBus>(
    hand: &mut crate::pil::PilHand,
    mut bus: B,
    stop: Arc<AtomicBool>,
) -> Result<Served, BusError> {
    let start = Instant::now();
    let mut now = 0u64;
    let mut served = Served::default();
    let mut pending: std::collections::VecDeque<myohand_device::CanFrame> = Default::default();
    while !stop.load(Ordering::SeqCst) && hand.failure.is_none() {
        let ahead = now.saturating_sub(start.elapsed().as_micros() as u64);
        let mut wait = Duration::from_micros(ahead);
        loop {
            match bus.recv(wait) {
                Ok(Some(Received { event: BusEvent::Frame(f), .. })) => {
                    served.frames += 1;
                    hand.handle_frame(now, &f);
                }
                Ok(Some(Received { event: BusEvent::Error(_), .. })) => {}
                Ok(None) | Err(BusError::Down(_)) | Err(BusError::BusOff) => break,
                Err(e) => return Err(e),
            }
            wait = Duration::ZERO;
        }
        hand.handle_timeout(now);
        flush(hand, &mut bus, &mut pending, &mut served)?;
        now += crate::hand::TICK_US;
    }
    if let Some(f) = &hand.failure {
        eprintln!("myohand-sim: the target failed: {f}");
    }
    Ok(served)
}
