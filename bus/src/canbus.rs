//! The bus as every shell sees it: the simulated hand's real-time loop, the gateway and the
//! CLI all talk to a [`CanBus`] (blocking) or an [`AsyncCanBus`] (tokio), whatever is behind:
//!
//! - [`SocketCan`] / [`AsyncSocketCan`]: a SocketCAN interface (vcan0, can0), with the
//!   kernel's error frames decoded into [`BusEvent::Error`] (bus-off, restarted, error
//!   passive, protocol violations, no ACK) and an interface going down reported as
//!   [`BusError::Down`] so the shell can reopen it;
//! - [`Hub`]: the in-process virtual bus ([`crate::virtual_bus::VirtualBus`]: arbitration, bit
//!   timing, load) in real time, any number of [`Port`]s, blocking and async at once;
//! - middleware over any of them, in the manner of smoltcp's `phy` wrappers:
//!   [`crate::fault::Faulty`] (drop, corrupt, duplicate, delay, bus-off of this endpoint;
//!   seeded) and [`crate::record::Recorded`] (a `candump -l` log of both directions).
//!
//! Frames are the stack's [`CanFrame`] (classic CAN, 11-bit ids: CANopen's), converted to and
//! from `socketcan` 4 frames through `embedded-can`.

use std::future::Future;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

pub use myohand_wire::CanFrame;

use crate::virtual_bus::{EndpointId, VirtualBus};

/// A controller or bus condition, as the kernel's error frames report it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusErrorKind {
    /// The controller left the bus (transmit error counter over 255).
    BusOff,
    /// The controller is back on the bus after a bus-off.
    Restarted,
    /// Error counters past the warning (96) or passive (128) level.
    ErrorPassive,
    /// A frame was received with a protocol violation (stuffing, CRC, form); it is lost.
    Protocol,
    /// A transmitted frame was not acknowledged (nobody else on the bus).
    NoAck,
    /// A receive or transmit buffer overflowed: frames were lost.
    Overflow,
    /// Anything else the controller reports.
    Other,
}

impl std::fmt::Display for BusErrorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BusErrorKind::BusOff => "bus-off",
            BusErrorKind::Restarted => "controller restarted",
            BusErrorKind::ErrorPassive => "error passive",
            BusErrorKind::Protocol => "protocol violation (frame lost)",
            BusErrorKind::NoAck => "no acknowledge",
            BusErrorKind::Overflow => "buffer overflow (frames lost)",
            BusErrorKind::Other => "controller error",
        })
    }
}

/// What arrives from the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusEvent {
    Frame(CanFrame),
    Error(BusErrorKind),
}

/// An event with its time (us since the bus was opened; a hub's own clock).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Received {
    pub at_us: u64,
    pub event: BusEvent,
}

impl Received {
    pub fn frame(&self) -> Option<&CanFrame> {
        match &self.event {
            BusEvent::Frame(f) => Some(f),
            BusEvent::Error(_) => None,
        }
    }
}

/// Why the bus cannot be used now.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("CAN interface {0} is down or gone (it is reopened when it comes back)")]
    Down(String),
    #[error("this controller is bus-off: it neither sends nor receives until it restarts")]
    BusOff,
    #[error("the transmit queue is full: the frame was not sent")]
    QueueFull,
    #[error("the bus was closed")]
    Closed,
    #[error("CAN I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// A blocking bus endpoint.
pub trait CanBus: Send {
    /// Queues one frame for transmission (never blocks for long: a full queue is an error).
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The next event, waiting at most `timeout`; `Ok(None)` when nothing came.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError>;
    /// This endpoint's clock (us), the one `Received::at_us` is on.
    fn now_us(&self) -> u64;
}

/// An async bus endpoint, shared (`&self`) by a reader task and any number of writers.
pub trait AsyncCanBus: Send + Sync {
    fn send(&self, frame: CanFrame) -> impl Future<Output = Result<(), BusError>> + Send;
    fn recv(&self) -> impl Future<Output = Result<Received, BusError>> + Send;
    /// An event already waiting, without waiting: a reader drains a burst in one wake-up.
    fn try_recv(&self) -> Option<Received> {
        None
    }
    /// Sends without waiting if the interface takes the frame now; `QueueFull` otherwise
    /// (then `send` waits for room).
    fn try_send(&self, _frame: &CanFrame) -> Result<(), BusError> {
        Err(BusError::QueueFull)
    }
    fn now_us(&self) -> u64;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        (**self).recv(timeout)
    }
    fn now_us(&self) -> u64 {
        (**self).now_us()
    }
}

impl<B: AsyncCanBus> AsyncCanBus for Arc<B> {
    fn send(&self, frame: CanFrame) -> impl Future<Output = Result<(), BusError>> + Send {
        (**self).send(frame)
    }
    fn recv(&self) -> impl Future<Output = Result<Received, BusError>> + Send {
        (**self).recv()
    }
    fn try_recv(&self) -> Option<Received> {
        (**self).try_recv()
    }
    fn try_send(&self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).try_send(frame)
    }
    fn now_us(&self) -> u64 {
        (**self).now_us()
    }
}

// ---------------------------------------------------------------------------------------
// SocketCAN

/// Decodes a kernel error frame into the condition that matters most.
pub fn decode_error(e: &socketcan::CanError) -> BusErrorKind {
    use socketcan::errors::ControllerProblems as P;
    if e.is_bus_off() {
        BusErrorKind::BusOff
    } else if e.is_restarted() {
        BusErrorKind::Restarted
    } else if e.is_no_ack() {
        BusErrorKind::NoAck
    } else if let Some(p) = e.controller() {
        if p.intersects(P::RX_OVERFLOW | P::TX_OVERFLOW) {
            BusErrorKind::Overflow
        } else if p.intersects(P::RX_PASSIVE | P::TX_PASSIVE | P::RX_WARNING | P::TX_WARNING) {
            BusErrorKind::ErrorPassive
        } else {
            BusErrorKind::Other
        }
    } else if e.protocol().is_some() {
        BusErrorKind::Protocol
    } else {
        BusErrorKind::Other
    }
}

fn map_io(iface: &str, e: std::io::Error) -> BusError {
    match e.raw_os_error() {
        // The interface went down or was removed.
        Some(libc::ENETDOWN | libc::ENODEV | libc::ENXIO) => BusError::Down(iface.to_string()),
        // The interface's transmit queue is full.
        Some(libc::ENOBUFS) => BusError::QueueFull,
        _ if e.kind() == std::io::ErrorKind::WouldBlock => BusError::QueueFull,
        _ => BusError::Io(e),
    }
}

/// A receive buffer of some megabytes, as `candump -r` asks for: a burst at full bus load
/// must not overflow the socket while its reader is busy (SO_RCVBUFFORCE where permitted,
/// else SO_RCVBUF within the system's limit).
fn large_receive_buffer(sock: &impl socketcan::SocketOptions) {
    let size = 4 << 20;
    if sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, size).is_err() {
        let _ = sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUF, size);
    }
}

fn from_socketcan(f: socketcan::CanFrame) -> Option<BusEvent> {
    match f {
        socketcan::CanFrame::Error(e) => Some(BusEvent::Error(decode_error(&e.into_error()))),
        // Remote and extended frames are not this bus's CANopen traffic.
        f => CanFrame::from_frame(&f).map(BusEvent::Frame),
    }
}

/// A SocketCAN interface, blocking. Error frames are enabled and decoded.
///
/// The socket itself is non-blocking and waits go through `ppoll`, whose timeout is exact to
/// the microsecond: `SO_RCVTIMEO` is rounded up to whole jiffies (4 ms at HZ=250, 8 ms in
/// the test VM), which made every short wait a jiffy long and every answer late.
pub struct SocketCan {
    iface: String,
    sock: socketcan::CanSocket,
    start: Instant,
}

/// How long a send waits for room in a full transmit queue.
const SEND_WAIT: Duration = Duration::from_millis(10);

/// Waits until `fd` is ready for `events` or `timeout` has passed (µs-exact; no signal mask
/// change). `Ok(false)` on the timeout.
pub(crate) fn wait_ready(
    fd: std::os::fd::BorrowedFd<'_>,
    events: nix::poll::PollFlags,
    timeout: Duration,
) -> std::io::Result<bool> {
    poll_for(&mut [nix::poll::PollFd::new(fd, events)], timeout)
}

fn poll_for(fds: &mut [nix::poll::PollFd<'_>], timeout: Duration) -> std::io::Result<bool> {
    let ts = nix::sys::time::TimeSpec::from_duration(timeout);
    match nix::poll::ppoll(fds, Some(ts), None) {
        Ok(n) => Ok(n > 0),
        Err(nix::errno::Errno::EINTR) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

/// Waits until one of `fds` is ready for `events` (or hung up) or `timeout` has passed, with
/// `ppoll`: exact to the microsecond, where `SO_RCVTIMEO` and `poll`'s milliseconds are not.
/// `Ok(false)` on the timeout or a signal.
pub fn wait_any(
    fds: &[std::os::fd::BorrowedFd<'_>],
    events: nix::poll::PollFlags,
    timeout: Duration,
) -> std::io::Result<bool> {
    let mut polled: Vec<nix::poll::PollFd<'_>> = fds.iter().map(|fd| nix::poll::PollFd::new(*fd, events)).collect();
    poll_for(&mut polled, timeout)
}

impl SocketCan {
    pub fn open(iface: &str) -> Result<SocketCan, BusError> {
        use socketcan::{Socket, SocketOptions};
        let sock = socketcan::CanSocket::open(iface).map_err(|e| map_io(iface, e))?;
        sock.set_error_filter_accept_all()?;
        large_receive_buffer(&sock);
        sock.set_nonblocking(true)?;
        Ok(SocketCan { iface: iface.to_string(), sock, start: Instant::now() })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }
}

impl CanBus for SocketCan {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        use std::os::fd::AsFd;
        let f: socketcan::CanFrame = frame.to_frame().ok_or(BusError::Closed)?;
        let deadline = Instant::now() + SEND_WAIT;
        loop {
            match self.sock.write_frame(&f) {
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || !wait_ready(self.sock.as_fd(), nix::poll::PollFlags::POLLOUT, left)? {
                        return Err(BusError::QueueFull);
                    }
                }
                r => return r.map_err(|e| map_io(&self.iface, e)),
            }
        }
    }

    /// The next frame or error, waiting at most `timeout`; a zero timeout never sleeps.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        use socketcan::Socket;
        use std::os::fd::AsFd;
        let deadline = Instant::now() + timeout;
        loop {
            match self.sock.read_frame() {
                Ok(f) => match from_socketcan(f) {
                    Some(event) => return Ok(Some(Received { at_us: self.now_us(), event })),
                    None => continue,
                },
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || !wait_ready(self.sock.as_fd(), nix::poll::PollFlags::POLLIN, left)? {
                        return Ok(None);
                    }
                }
                Err(e) => return Err(map_io(&self.iface, e)),
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
}

/// A SocketCAN interface that survives the interface going down (or being deleted and
/// created again): it reports `Down` to the caller once, then tries to reopen every
/// `retry`; meanwhile `recv` waits and `send` fails with `Down`.
pub struct Reconnecting {
    iface: String,
    sock: Option<SocketCan>,
    start: Instant,
    next_try: Instant,
    pub retry: Duration,
    /// Times the interface was reopened.
    pub reconnects: u64,
}

impl Reconnecting {
    /// Opens the interface now (an error if it does not exist at start).
    pub fn open(iface: &str) -> Result<Reconnecting, BusError> {
        let sock = SocketCan::open(iface)?;
        Ok(Reconnecting {
            iface: iface.to_string(),
            sock: Some(sock),
            start: Instant::now(),
            next_try: Instant::now(),
            retry: Duration::from_millis(100),
            reconnects: 0,
        })
    }

    pub fn is_up(&self) -> bool {
        self.sock.is_some()
    }

    fn sock(&mut self) -> Option<&mut SocketCan> {
        if self.sock.is_none() && Instant::now() >= self.next_try {
            self.next_try = Instant::now() + self.retry;
            if let Ok(s) = SocketCan::open(&self.iface) {
                self.sock = Some(s);
                self.reconnects += 1;
            }
        }
        self.sock.as_mut()
    }

    fn lost<T>(&mut self, e: BusError) -> Result<T, BusError> {
        if matches!(e, BusError::Down(_)) {
            self.sock = None;
            self.next_try = Instant::now() + self.retry;
        }
        Err(e)
    }
}

impl CanBus for Reconnecting {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let iface = self.iface.clone();
        match self.sock() {
            Some(s) => match s.send(frame) {
                Ok(()) => Ok(()),
                Err(e) => self.lost(e),
            },
            None => Err(BusError::Down(iface)),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        match self.sock() {
            // On this endpoint's clock, which outlives the sockets it reopens.
            Some(s) => match s.recv(timeout) {
                Ok(r) => Ok(r.map(|r| Received { at_us: self.start.elapsed().as_micros() as u64, event: r.event })),
                Err(e) => self.lost(e),
            },
            None => {
                std::thread::sleep(timeout.min(self.retry));
                Ok(None)
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
}

/// A SocketCAN interface on tokio. The socket waits for readability *and* errors, so an
/// interface that is deleted (an adapter unplugged) or goes down is reported as `Down` at
/// once rather than leaving a reader waiting on a dead socket.
pub struct AsyncSocketCan {
    iface: String,
    sock: tokio::io::unix::AsyncFd<socketcan::CanSocket>,
    start: Instant,
    /// Frames read in a batch and not yet handed out.
    pending: Mutex<std::collections::VecDeque<Received>>,
}

/// Frames read per system call (`recvmmsg`).
const BATCH: usize = 32;

/// Reads up to `BATCH` frames in one `recvmmsg` without waiting, into `out`; the number of
/// messages read (0 is an empty queue: `WouldBlock`). A batch shorter than `BATCH` means the
/// queue was empty when the call returned: the caller clears the readiness (no empty read).
// The crate's one use of unsafe code, for a measured reason: socketcan reads one frame per
// system call, recvmmsg a batch (BENCHMARKS.md, the gateway's bus I/O under a flood).
#[allow(unsafe_code)]
fn read_batch(
    sock: &socketcan::CanSocket,
    at_us: u64,
    out: &mut std::collections::VecDeque<Received>,
) -> std::io::Result<usize> {
    use std::os::fd::AsRawFd;
    const SIZE: usize = std::mem::size_of::<libc::can_frame>();
    // SAFETY: plain C structs, valid when zeroed.
    let mut frames: [libc::can_frame; BATCH] = unsafe { std::mem::zeroed() };
    let mut iov: [libc::iovec; BATCH] = unsafe { std::mem::zeroed() };
    let mut msgs: [libc::mmsghdr; BATCH] = unsafe { std::mem::zeroed() };
    for i in 0..BATCH {
        iov[i] = libc::iovec { iov_base: (&mut frames[i] as *mut libc::can_frame).cast(), iov_len: SIZE };
        msgs[i].msg_hdr.msg_iov = &mut iov[i];
        msgs[i].msg_hdr.msg_iovlen = 1;
    }
    // SAFETY: every message points at one frame-sized buffer that outlives the call.
    let n = unsafe {
        libc::recvmmsg(sock.as_raw_fd(), msgs.as_mut_ptr(), BATCH as u32, libc::MSG_DONTWAIT, std::ptr::null_mut())
    };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let n = n as usize;
    for (m, f) in msgs.iter().zip(frames).take(n) {
        // A truncated message is not a classic frame (CAN FD is not enabled on the socket).
        if m.msg_len as usize == SIZE {
            if let Some(event) = from_socketcan(socketcan::CanFrame::from(f)) {
                out.push_back(Received { at_us, event });
            }
        }
    }
    if n == 0 {
        return Err(std::io::ErrorKind::WouldBlock.into());
    }
    Ok(n)
}

impl AsyncSocketCan {
    /// Opens the interface (inside a tokio runtime).
    #[allow(unsafe_code)] // AsyncFd's registration of a descriptor it does not own
    pub fn open(iface: &str) -> Result<AsyncSocketCan, BusError> {
        use socketcan::{Socket, SocketOptions};
        let sock = socketcan::CanSocket::open(iface).map_err(|e| map_io(iface, e))?;
        sock.set_error_filter_accept_all()?;
        large_receive_buffer(&sock);
        sock.set_nonblocking(true)?;
        let interest = tokio::io::Interest::READABLE | tokio::io::Interest::WRITABLE | tokio::io::Interest::ERROR;
        // SAFETY: the socket owns its descriptor, which stays open and the same until the
        // AsyncFd (which owns the socket) is dropped.
        let sock = unsafe { tokio::io::unix::AsyncFd::register_with_interest(sock, interest) }
            .map_err(|e| BusError::Io(std::io::Error::other(e.to_string())))?;
        Ok(AsyncSocketCan { iface: iface.to_string(), sock, start: Instant::now(), pending: Mutex::default() })
    }

    fn pop(&self) -> Option<Received> {
        self.pending.lock().expect("not poisoned").pop_front()
    }
}

impl AsyncCanBus for AsyncSocketCan {
    async fn send(&self, frame: CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        let f: socketcan::CanFrame = frame.to_frame().ok_or(BusError::Closed)?;
        // A full queue waits for room a little, then gives up (the caller's timeouts speak).
        let write = self.sock.async_io(tokio::io::Interest::WRITABLE, |s| s.write_frame(&f));
        match tokio::time::timeout(Duration::from_millis(10), write).await {
            Ok(r) => r.map_err(|e| map_io(&self.iface, e)),
            Err(_) => Err(BusError::QueueFull),
        }
    }

    async fn recv(&self) -> Result<Received, BusError> {
        loop {
            if let Some(r) = self.pop() {
                return Ok(r);
            }
            let mut ready = self
                .sock
                .ready(tokio::io::Interest::READABLE | tokio::io::Interest::ERROR)
                .await
                .map_err(|e| map_io(&self.iface, e))?;
            let got = read_batch(ready.get_inner(), self.now_us(), &mut self.pending.lock().expect("not poisoned"));
            match got {
                Ok(n) if n == BATCH => {}
                // Drained (a short batch or none): wait for the next frame without an empty read.
                Ok(_) => ready.clear_ready(),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => ready.clear_ready(),
                Err(e) => return Err(map_io(&self.iface, e)),
            }
        }
    }

    fn try_send(&self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        let f: socketcan::CanFrame = frame.to_frame().ok_or(BusError::Closed)?;
        self.sock.try_io(tokio::io::Interest::WRITABLE, |s| s.write_frame(&f)).map_err(|e| map_io(&self.iface, e))
    }

    fn try_recv(&self) -> Option<Received> {
        loop {
            if let Some(r) = self.pop() {
                return Some(r);
            }
            // Through the reactor's readiness: no system call when the socket is known to be
            // empty; a short batch clears the readiness (reported as `WouldBlock`, its frames
            // kept), so neither this nor `recv` reads an empty queue. An error ends the burst;
            // the next `recv` reports it.
            let at_us = self.now_us();
            let full = self.sock.try_io(tokio::io::Interest::READABLE, |s| {
                let n = read_batch(s, at_us, &mut self.pending.lock().expect("not poisoned"))?;
                if n < BATCH {
                    return Err(std::io::ErrorKind::WouldBlock.into());
                }
                Ok(())
            });
            if full.is_err() {
                return self.pop();
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
}

// ---------------------------------------------------------------------------------------
// The in-process virtual bus in real time

struct HubInner {
    bus: Mutex<VirtualBus>,
    arrived: Condvar,
    notify: tokio::sync::Notify,
    start: Instant,
}

impl HubInner {
    fn wall_ns(&self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }

    /// Runs the bus to now. Frames are delivered as soon as they are queued (their wire
    /// time is accounted, so order, arbitration and load are the bus's): a real-time shell
    /// cannot sleep for the 50-130 us a frame takes, and needs not.
    fn settle(&self, bus: &mut VirtualBus) {
        let now = self.wall_ns();
        bus.advance(now.max(bus.now_ns()), false);
        while let Some(t) = bus.next_event_ns() {
            bus.advance(t, false);
        }
    }

    fn now_us(&self) -> u64 {
        let bus = self.bus.lock().expect("hub lock");
        self.wall_ns().max(bus.now_ns()) / 1000
    }
}

/// The virtual bus in real time, shared by threads and tasks: each [`Port`] is an endpoint.
#[derive(Clone)]
pub struct Hub {
    inner: Arc<HubInner>,
}

impl Hub {
    pub fn new(bitrate: u32) -> Hub {
        Hub {
            inner: Arc::new(HubInner {
                bus: Mutex::new(VirtualBus::new(bitrate)),
                arrived: Condvar::new(),
                notify: tokio::sync::Notify::new(),
                start: Instant::now(),
            }),
        }
    }

    /// A new endpoint on the bus.
    pub fn port(&self) -> Port {
        let ep = self.inner.bus.lock().expect("hub lock").attach();
        Port { hub: self.clone(), ep }
    }

    /// A new endpoint for tokio tasks.
    pub fn async_port(&self) -> AsyncPort {
        AsyncPort(self.port())
    }

    /// Bus statistics and load so far.
    pub fn stats(&self) -> (crate::virtual_bus::BusStats, f64) {
        let mut bus = self.inner.bus.lock().expect("hub lock");
        self.inner.settle(&mut bus);
        (bus.stats(), bus.load())
    }
}

/// One endpoint of a [`Hub`], blocking ([`CanBus`]).
pub struct Port {
    hub: Hub,
    ep: EndpointId,
}

impl Port {
    /// Takes this endpoint off the bus (bus-off) or back on.
    pub fn set_bus_off(&self, off: bool) {
        self.hub.inner.bus.lock().expect("hub lock").set_bus_off(self.ep, off);
    }

    fn try_recv(&self) -> Result<Option<Received>, BusError> {
        let mut bus = self.hub.inner.bus.lock().expect("hub lock");
        if bus.is_bus_off(self.ep) {
            return Err(BusError::BusOff);
        }
        self.hub.inner.settle(&mut bus);
        Ok(bus.recv(self.ep).map(|(t, f)| Received { at_us: t / 1000, event: BusEvent::Frame(f) }))
    }

    fn push(&self, frame: &CanFrame) -> Result<(), BusError> {
        {
            let mut bus = self.hub.inner.bus.lock().expect("hub lock");
            if bus.is_bus_off(self.ep) {
                return Err(BusError::BusOff);
            }
            self.hub.inner.settle(&mut bus);
            bus.send(self.ep, *frame);
            self.hub.inner.settle(&mut bus);
        }
        self.hub.inner.arrived.notify_all();
        self.hub.inner.notify.notify_waiters();
        Ok(())
    }
}

impl Drop for Port {
    fn drop(&mut self) {
        // A closed endpoint leaves the bus: nobody queues frames for it any more.
        if let Ok(mut bus) = self.hub.inner.bus.lock() {
            bus.set_bus_off(self.ep, true);
        }
    }
}

impl CanBus for Port {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.push(frame)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        let deadline = Instant::now() + timeout;
        let inner = &self.hub.inner;
        let mut bus = inner.bus.lock().expect("hub lock");
        loop {
            if bus.is_bus_off(self.ep) {
                return Err(BusError::BusOff);
            }
            inner.settle(&mut bus);
            if let Some((t, f)) = bus.recv(self.ep) {
                return Ok(Some(Received { at_us: t / 1000, event: BusEvent::Frame(f) }));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            bus = inner.arrived.wait_timeout(bus, deadline - now).expect("hub lock").0;
        }
    }

    fn now_us(&self) -> u64 {
        self.hub.inner.now_us()
    }
}

/// One endpoint of a [`Hub`] for tokio ([`AsyncCanBus`]).
pub struct AsyncPort(Port);

impl AsyncPort {
    pub fn set_bus_off(&self, off: bool) {
        self.0.set_bus_off(off)
    }
}

impl AsyncCanBus for AsyncPort {
    async fn send(&self, frame: CanFrame) -> Result<(), BusError> {
        self.0.push(&frame)
    }

    async fn recv(&self) -> Result<Received, BusError> {
        loop {
            let notified = self.0.hub.inner.notify.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            if let Some(r) = self.0.try_recv()? {
                return Ok(r);
            }
            notified.await;
        }
    }

    fn try_recv(&self) -> Option<Received> {
        self.0.try_recv().ok().flatten()
    }

    fn try_send(&self, frame: &CanFrame) -> Result<(), BusError> {
        self.0.push(frame)
    }

    fn now_us(&self) -> u64 {
        self.0.hub.inner.now_us()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16, b: u8) -> CanFrame {
        CanFrame::new(id, &[b]).unwrap()
    }

    #[test]
    fn kernel_error_frames_decode_into_the_condition_that_matters() {
        // Linux can/error.h: class bits in the id, details in the data.
        let frame = |class: u32, data: &[u8]| socketcan::CanErrorFrame::new_error(class, data).unwrap();
        let kind = |f: socketcan::CanErrorFrame| from_socketcan(socketcan::CanFrame::Error(f));
        assert_eq!(kind(frame(0x40, &[])), Some(BusEvent::Error(BusErrorKind::BusOff)));
        assert_eq!(kind(frame(0x100, &[])), Some(BusEvent::Error(BusErrorKind::Restarted)));
        assert_eq!(kind(frame(0x20, &[])), Some(BusEvent::Error(BusErrorKind::NoAck)));
        assert_eq!(kind(frame(0x04, &[0, 0x01])), Some(BusEvent::Error(BusErrorKind::Overflow)));
        assert_eq!(kind(frame(0x04, &[0, 0x10])), Some(BusEvent::Error(BusErrorKind::ErrorPassive)));
        assert_eq!(kind(frame(0x08, &[0, 0, 0x04, 0x08])), Some(BusEvent::Error(BusErrorKind::Protocol)));
        // A data frame stays a frame; an extended one is not this bus's traffic.
        let f = CanFrame::new(0x190, &[1, 2]).unwrap();
        assert_eq!(from_socketcan(f.to_frame().unwrap()), Some(BusEvent::Frame(f)));
        let ext =
            <socketcan::CanFrame as embedded_can::Frame>::new(socketcan::ExtendedId::new(0x1234_5678).unwrap(), &[1])
                .unwrap();
        assert_eq!(from_socketcan(ext), None);
    }

    #[test]
    fn a_hub_broadcasts_to_every_other_port_in_order() {
        let hub = Hub::new(1_000_000);
        let (mut a, mut b, mut c) = (hub.port(), hub.port(), hub.port());
        for i in 0..10 {
            a.send(&f(0x200, i)).unwrap();
        }
        for p in [&mut b, &mut c] {
            let got: Vec<u8> =
                std::iter::from_fn(|| p.recv(Duration::ZERO).unwrap()).map(|r| r.frame().unwrap().data()[0]).collect();
            assert_eq!(got, (0..10).collect::<Vec<_>>());
        }
        assert!(a.recv(Duration::ZERO).unwrap().is_none(), "no echo to the sender");
        let (stats, load) = hub.stats();
        assert_eq!(stats.frames, 10);
        assert!(load > 0.0);
    }

    #[test]
    fn a_blocking_receiver_wakes_when_a_frame_is_sent_from_another_thread() {
        let hub = Hub::new(1_000_000);
        let mut rx = hub.port();
        let mut tx = hub.port();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(&f(0x181, 7)).unwrap();
        });
        let r = rx.recv(Duration::from_secs(5)).unwrap().expect("a frame");
        assert_eq!(r.frame().unwrap().id(), 0x181);
        t.join().unwrap();
        assert!(rx.recv(Duration::from_millis(5)).unwrap().is_none());
    }

    #[test]
    fn an_async_receiver_wakes_too_and_bus_off_is_an_error() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async {
            let hub = Hub::new(1_000_000);
            let rx = Arc::new(hub.async_port());
            let tx = hub.async_port();
            let r2 = rx.clone();
            let task = tokio::spawn(async move { r2.recv().await });
            tokio::time::sleep(Duration::from_millis(5)).await;
            tx.send(f(0x701, 5)).await.unwrap();
            let r = task.await.unwrap().unwrap();
            assert_eq!(r.frame().unwrap().id(), 0x701);
            tx.set_bus_off(true);
            assert!(matches!(tx.send(f(0x1, 1)).await, Err(BusError::BusOff)));
        });
    }
}
