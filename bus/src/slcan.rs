//! SLCAN (the Lawicel ASCII protocol): what USB-CAN adapters (CANable, USBtin, CANUSB) speak
//! over a serial line, and python-can's `slcan` interface. Sans-I/O: [`Adapter`] is the
//! adapter's side (what `myohand-sim --slcan` plays for a host), [`Host`] the host's side (a
//! tool talking to an adapter); [`SlcanBus`] is the host side over a serial device, a pty or
//! any byte stream, as a [`crate::canbus::CanBus`].
//!
//! Lines end in CR; an adapter answers a command with CR (done), `z`/`Z` + CR for a sent
//! frame, or BEL (refused). Frames: `tIIILDD..` (11-bit identifier, length, data in hex),
//! optionally a 4-digit hex timestamp (ms, modulo 60,000) when switched on with `Z1`.
//! CANopen uses 11-bit identifiers only: an extended (`T`) or remote (`r`, `R`) frame is
//! refused (BEL) and counted, never guessed at.
//!
//! Hand-written: the crates published for it (slcan 0.1, mini-slcan 0.1, serial-can 0.1)
//! are single releases nobody keeps, and the protocol is a dozen one-letter commands.

use myohand_wire::CanFrame;

/// The longest line a peer may send before it is discarded (a `T` frame with a timestamp
/// is 30 characters).
pub const MAX_LINE: usize = 64;
const CR: u8 = b'\r';
const BEL: u8 = 0x07;

/// The bit rates of `S0`-`S8`, bit/s.
pub const BITRATES: [u32; 9] = [10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000];

/// The status flags an adapter answers `F` with (Lawicel's `Fxx`, read and cleared): bit 0
/// the receive queue full, 1 the transmit queue full, 2 error warning, 3 data overrun, 5 error
/// passive, 6 arbitration lost, 7 a bus error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StatusFlags(pub u8);

impl StatusFlags {
    pub const RX_FULL: u8 = 1 << 0;
    pub const TX_FULL: u8 = 1 << 1;
    pub const ERROR_WARNING: u8 = 1 << 2;
    pub const DATA_OVERRUN: u8 = 1 << 3;
    pub const ERROR_PASSIVE: u8 = 1 << 5;
    pub const ARBITRATION_LOST: u8 = 1 << 6;
    pub const BUS_ERROR: u8 = 1 << 7;

    /// What the flags say happened, as the bus's error kinds (arbitration lost is normal
    /// CAN traffic, not an error): frames lost, the error counters past the warning or the
    /// passive level, a protocol error on the bus.
    pub fn kinds(self) -> Vec<crate::canbus::BusErrorKind> {
        use crate::canbus::BusErrorKind;
        let mut k = vec![];
        if self.0 & (Self::RX_FULL | Self::TX_FULL | Self::DATA_OVERRUN) != 0 {
            k.push(BusErrorKind::Overflow);
        }
        if self.0 & (Self::ERROR_WARNING | Self::ERROR_PASSIVE) != 0 {
            k.push(BusErrorKind::ErrorPassive);
        }
        if self.0 & Self::BUS_ERROR != 0 {
            k.push(BusErrorKind::Protocol);
        }
        k
    }
}

/// Why a line is refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("an empty command")]
    Empty,
    #[error("unknown command `{0}`")]
    Unknown(char),
    #[error("`{0}`: not hexadecimal")]
    Hex(String),
    #[error("identifier {0:#X} is beyond 11 bits")]
    Identifier(u32),
    #[error("a length of {0} bytes (0-8)")]
    Length(u8),
    #[error("the frame's data has {got} hex digits, its length says {want}")]
    Data { got: usize, want: usize },
    #[error("extended (29-bit) and remote frames are not used by CANopen here")]
    Unsupported,
    #[error("bit rate code `{0}`: S0-S8")]
    Bitrate(String),
    #[error("a line longer than {MAX_LINE} characters")]
    TooLong,
    #[error("the channel is not open (`O` first), or it is and the rate cannot change")]
    Closed,
    /// A BEL: an adapter's refusal of the last command.
    #[error("refused (BEL)")]
    Bel,
}

/// A host's command to an adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Open,
    ListenOnly,
    Close,
    /// `Sn`: a standard bit rate, bit/s.
    Bitrate(u32),
    /// `sxxyy`: the BTR0/BTR1 registers of an SJA1000.
    Btr(u8, u8),
    Frame(CanFrame),
    /// `Zn`: timestamps on the received frames, or off.
    Timestamps(bool),
    /// `F`, `V`, `v`, `N`: status flags, versions, serial number.
    Status,
    Version,
    SerialNumber,
}

fn hex(s: &str) -> Result<u32, LineError> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(LineError::Hex(s.into()));
    }
    u32::from_str_radix(s, 16).map_err(|_| LineError::Hex(s.into()))
}

/// A frame line's body after its letter: `IIILDD..[TTTT]`; the frame and its timestamp
/// (`myohand_wire::slcan`, which the firmware's PIL link shares).
fn frame_body(body: &str) -> Result<(CanFrame, Option<u16>), LineError> {
    use myohand_wire::slcan::{parse_body, FrameLineError};
    parse_body(body.as_bytes()).map_err(|e| match e {
        FrameLineError::Hex { from, to } => LineError::Hex(body.get(from..to).unwrap_or(body).into()),
        FrameLineError::Identifier(id) => LineError::Identifier(id),
        FrameLineError::Length(n) => LineError::Length(n),
        FrameLineError::Data { got, want } => LineError::Data { got, want },
    })
}

/// Parses one command line (without its CR).
pub fn parse(line: &str) -> Result<Command, LineError> {
    let mut chars = line.chars();
    let c = chars.next().ok_or(LineError::Empty)?;
    let rest = chars.as_str();
    match c {
        'O' => Ok(Command::Open),
        'L' => Ok(Command::ListenOnly),
        'C' => Ok(Command::Close),
        'S' => match rest.parse::<usize>().ok().and_then(|n| BITRATES.get(n)) {
            Some(&b) if rest.len() == 1 => Ok(Command::Bitrate(b)),
            _ => Err(LineError::Bitrate(rest.into())),
        },
        's' if rest.len() == 4 => Ok(Command::Btr(hex(&rest[..2])? as u8, hex(&rest[2..])? as u8)),
        's' => Err(LineError::Hex(rest.into())),
        't' => frame_body(rest).map(|(f, _)| Command::Frame(f)),
        'T' | 'r' | 'R' => Err(LineError::Unsupported),
        'Z' => match rest {
            "0" => Ok(Command::Timestamps(false)),
            "1" => Ok(Command::Timestamps(true)),
            _ => Err(LineError::Hex(rest.into())),
        },
        'F' => Ok(Command::Status),
        'V' | 'v' => Ok(Command::Version),
        'N' => Ok(Command::SerialNumber),
        other => Err(LineError::Unknown(other)),
    }
}

/// A frame as a line: `tIIILDD..` (and the timestamp, ms modulo 60,000), CR.
pub fn frame_line(f: &CanFrame, stamp_ms: Option<u64>) -> String {
    let mut out = [0u8; myohand_wire::slcan::MAX_FRAME_LINE];
    let n = myohand_wire::slcan::write_line(f, stamp_ms, &mut out);
    let mut s: String = out[..n].iter().map(|&b| b as char).collect();
    s.push('\r');
    s
}

/// Splits a byte stream into lines at CR (LF ignored), bounded: a line past [`MAX_LINE`]
/// is discarded up to its end and reported once.
#[derive(Debug, Default)]
struct Lines {
    buf: Vec<u8>,
    overflowed: bool,
}

impl Lines {
    fn push(&mut self, bytes: &[u8], mut line: impl FnMut(Result<&str, LineError>)) {
        for &b in bytes {
            match b {
                CR => {
                    if std::mem::take(&mut self.overflowed) {
                        line(Err(LineError::TooLong));
                    } else {
                        match std::str::from_utf8(&self.buf) {
                            Ok(s) => line(Ok(s)),
                            Err(_) => line(Err(LineError::Hex(String::from_utf8_lossy(&self.buf).into()))),
                        }
                    }
                    self.buf.clear();
                }
                b'\n' => {}
                // A BEL alone: an adapter's refusal, as a line of its own.
                BEL if self.buf.is_empty() => line(Err(LineError::Bel)),
                _ if self.buf.len() >= MAX_LINE => self.overflowed = true,
                _ => self.buf.push(b),
            }
        }
    }
}

/// What the adapter's side asks its shell to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AdapterAction {
    /// Write these bytes to the host.
    Reply(Vec<u8>),
    /// Put this frame on the bus.
    Send(CanFrame),
}

/// An adapter's side of the link: the host's commands in, its replies and the frames to
/// send out; the bus's frames to the host once the channel is open.
#[derive(Debug)]
pub struct Adapter {
    lines: Lines,
    pub open: bool,
    pub listen_only: bool,
    pub timestamps: bool,
    pub bitrate: u32,
    /// Lines refused (BEL answered), for the shell's log.
    pub refused: u64,
    pub last_error: Option<LineError>,
    /// The status flags since the host last read them (`F`), which clears them.
    pub flags: StatusFlags,
}

impl Default for Adapter {
    fn default() -> Self {
        Adapter::new()
    }
}

impl Adapter {
    pub fn new() -> Adapter {
        Adapter {
            lines: Lines::default(),
            open: false,
            listen_only: false,
            timestamps: false,
            bitrate: 1_000_000,
            refused: 0,
            last_error: None,
            flags: StatusFlags::default(),
        }
    }

    /// Bytes from the host.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<AdapterAction>) {
        let mut lines = std::mem::take(&mut self.lines);
        lines.push(bytes, |l| {
            let reply = match l.and_then(|l| if l.is_empty() { Err(LineError::Empty) } else { parse(l) }) {
                Ok(c) => self.command(c, out),
                // An empty line is what hosts send to flush: answered CR, not an error.
                Err(LineError::Empty) => Ok(vec![CR]),
                Err(e) => Err(e),
            };
            match reply {
                Ok(r) => out.push(AdapterAction::Reply(r)),
                Err(e) => {
                    self.refused += 1;
                    self.last_error = Some(e);
                    out.push(AdapterAction::Reply(vec![BEL]));
                }
            }
        });
        self.lines = lines;
    }

    fn command(&mut self, c: Command, out: &mut Vec<AdapterAction>) -> Result<Vec<u8>, LineError> {
        match c {
            Command::Open | Command::ListenOnly => {
                self.open = true;
                self.listen_only = c == Command::ListenOnly;
            }
            Command::Close => self.open = false,
            Command::Bitrate(b) if !self.open => self.bitrate = b,
            Command::Btr(..) if !self.open => {}
            Command::Bitrate(_) | Command::Btr(..) => return Err(LineError::Closed),
            Command::Timestamps(on) => self.timestamps = on,
            Command::Frame(f) if self.open && !self.listen_only => {
                out.push(AdapterAction::Send(f));
                return Ok(b"z\r".to_vec());
            }
            Command::Frame(_) => return Err(LineError::Closed),
            Command::Status => {
                let f = std::mem::take(&mut self.flags);
                return Ok(format!("F{:02X}\r", f.0).into_bytes());
            }
            Command::Version => return Ok(b"V1013\r".to_vec()),
            Command::SerialNumber => return Ok(b"NMYO1\r".to_vec()),
        }
        Ok(vec![CR])
    }

    /// A frame from the bus, as the line to write to the host (none while closed).
    pub fn from_bus(&self, f: &CanFrame, at_us: u64) -> Option<String> {
        self.open.then(|| frame_line(f, self.timestamps.then_some(at_us / 1000)))
    }
}

/// What the host's side hears from its adapter.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HostEvent {
    Frame(CanFrame),
    /// A command done (CR, or `z`/`Z` for a frame sent).
    Done,
    /// A command refused (BEL).
    Refused,
    /// The adapter's status flags (the answer to `F`).
    Status(StatusFlags),
    /// A line that is no answer and no frame (the adapter's or the line's fault).
    Bad(LineError),
}

/// The host's side: the adapter's bytes in, frames and answers out.
#[derive(Debug, Default)]
pub struct Host {
    lines: Lines,
}

impl Host {
    /// The commands that open an adapter at a bit rate: close (it may be open from before),
    /// the rate, timestamps off, open.
    pub fn opening(bitrate: u32) -> Result<String, LineError> {
        let code = BITRATES.iter().position(|&b| b == bitrate).ok_or(LineError::Bitrate(bitrate.to_string()))?;
        Ok(format!("C\rS{code}\rZ0\rO\r"))
    }

    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<HostEvent>) {
        self.lines.push(bytes, |l| {
            out.push(match l {
                Ok("") | Ok("z") | Ok("Z") => HostEvent::Done,
                Ok(l) if l.starts_with('t') => match frame_body(&l[1..]) {
                    Ok((f, _)) => HostEvent::Frame(f),
                    Err(e) => HostEvent::Bad(e),
                },
                Ok(l) if l.starts_with('F') => match hex(&l[1..]) {
                    Ok(f) if l.len() == 3 => HostEvent::Status(StatusFlags(f as u8)),
                    _ => HostEvent::Bad(LineError::Hex(l[1..].into())),
                },
                // Version and serial answers.
                Ok(l) if l.starts_with(['V', 'v', 'N']) => HostEvent::Done,
                Ok(l) if l.starts_with(['T', 'r', 'R']) => HostEvent::Bad(LineError::Unsupported),
                Ok(l) => HostEvent::Bad(LineError::Unknown(l.chars().next().unwrap_or('?'))),
                Err(LineError::Bel) => HostEvent::Refused,
                Err(e) => HostEvent::Bad(e),
            })
        });
    }
}

/// Where an adapter is: a serial device (or a pty's slave side) at a baud rate, or a TCP
/// stream (`tcp:HOST:PORT`, as serial-over-network servers and python-can's `socket://`
/// give).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Port {
    Serial { path: String, baud: u32 },
    Tcp(String),
}

impl Port {
    /// `tcp:HOST:PORT`, or a device path (`/dev/ttyACM0`, `/dev/pts/3`) at `baud`.
    pub fn parse(spec: &str, baud: u32) -> Port {
        match spec.strip_prefix("tcp:") {
            Some(addr) => Port::Tcp(addr.into()),
            None => Port::Serial { path: spec.into(), baud },
        }
    }

    fn name(&self) -> String {
        match self {
            Port::Serial { path, .. } => path.clone(),
            Port::Tcp(a) => format!("tcp:{a}"),
        }
    }
}

/// The byte stream under a [`SlcanBus`].
enum Stream {
    Serial(std::fs::File),
    Tcp(std::net::TcpStream),
}

impl Stream {
    fn open(port: &Port) -> std::io::Result<Stream> {
        match port {
            Port::Tcp(addr) => {
                let s = std::net::TcpStream::connect(addr)?;
                s.set_nodelay(true)?;
                s.set_nonblocking(true)?;
                Ok(Stream::Tcp(s))
            }
            Port::Serial { path, baud } => {
                use std::os::unix::fs::OpenOptionsExt;
                let f = std::fs::OpenOptions::new()
                    .read(true)
                    .write(true)
                    .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
                    .open(path)?;
                raw_mode(&f, *baud)?;
                Ok(Stream::Serial(f))
            }
        }
    }

    fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        use std::os::fd::AsFd;
        match self {
            Stream::Serial(f) => f.as_fd(),
            Stream::Tcp(s) => s.as_fd(),
        }
    }

    fn write_all(&mut self, b: &[u8]) -> std::io::Result<()> {
        use std::io::Write;
        let end = std::time::Instant::now() + std::time::Duration::from_millis(100);
        let mut left = b;
        while !left.is_empty() {
            let r = match self {
                Stream::Serial(f) => f.write(left),
                Stream::Tcp(s) => s.write(left),
            };
            match r {
                Ok(0) => return Err(std::io::ErrorKind::WriteZero.into()),
                Ok(n) => left = &left[n..],
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock && std::time::Instant::now() < end => {
                    crate::canbus::wait_any(
                        &[self.fd()],
                        nix::poll::PollFlags::POLLOUT,
                        std::time::Duration::from_millis(10),
                    )?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        use std::io::Read;
        match self {
            Stream::Serial(f) => f.read(buf),
            Stream::Tcp(s) => s.read(buf),
        }
    }
}

/// A serial line in raw mode (no echo, no line editing, 8N1) at `baud` (a USB CDC adapter
/// ignores it; a UART adapter needs it).
pub fn raw_mode(fd: &impl std::os::fd::AsFd, baud: u32) -> std::io::Result<()> {
    use nix::sys::termios::{self, BaudRate, SetArg};
    let Ok(mut t) = termios::tcgetattr(fd) else {
        return Ok(()); // not a terminal (a pipe or a socket file): nothing to set
    };
    termios::cfmakeraw(&mut t);
    let rate = match baud {
        9600 => BaudRate::B9600,
        19200 => BaudRate::B19200,
        38400 => BaudRate::B38400,
        57600 => BaudRate::B57600,
        230400 => BaudRate::B230400,
        460800 => BaudRate::B460800,
        921600 => BaudRate::B921600,
        1000000 => BaudRate::B1000000,
        2000000 => BaudRate::B2000000,
        3000000 => BaudRate::B3000000,
        _ => BaudRate::B115200,
    };
    termios::cfsetspeed(&mut t, rate).map_err(std::io::Error::from)?;
    termios::tcsetattr(fd, SetArg::TCSANOW, &t).map_err(std::io::Error::from)
}

/// An SLCAN adapter as a bus ([`crate::canbus::CanBus`]): opened at a bit rate, frames in and
/// out; an adapter that goes away (unplugged, its server gone) is reopened at the next call,
/// `BusError::Down` meanwhile. A refused command or a line that is no frame is an error event
/// ([`BusErrorKind::Protocol`](crate::canbus::BusErrorKind)); nothing else is lost.
pub struct SlcanBus {
    port: Port,
    bitrate: u32,
    stream: Option<Stream>,
    host: Host,
    pending: std::collections::VecDeque<crate::canbus::Received>,
    t0: std::time::Instant,
    /// Refusals and bad lines from the adapter.
    pub errors: u64,
    /// The status flags' last poll (`F`, every [`STATUS_POLL`]), whether its answer is still
    /// due, and whether the adapter answers it at all (one that refuses it is not asked again).
    polled: std::time::Instant,
    status_due: bool,
    status_supported: bool,
}

/// How often [`SlcanBus`] asks its adapter for the status flags.
pub const STATUS_POLL: std::time::Duration = std::time::Duration::from_millis(250);

impl SlcanBus {
    pub fn open(port: Port, bitrate: u32) -> Result<SlcanBus, crate::canbus::BusError> {
        Host::opening(bitrate).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
        let mut b = SlcanBus {
            port,
            bitrate,
            stream: None,
            host: Host::default(),
            pending: Default::default(),
            t0: std::time::Instant::now(),
            errors: 0,
            polled: std::time::Instant::now(),
            status_due: false,
            status_supported: true,
        };
        b.connect().map_err(crate::canbus::BusError::Io)?;
        Ok(b)
    }

    fn connect(&mut self) -> std::io::Result<()> {
        let mut s = Stream::open(&self.port)?;
        s.write_all(Host::opening(self.bitrate).expect("checked at open").as_bytes())?;
        self.stream = Some(s);
        self.host = Host::default();
        self.status_due = false;
        Ok(())
    }

    /// Asks for the status flags when a poll is due (their answer comes as any line does).
    fn poll_status(&mut self) -> Result<(), crate::canbus::BusError> {
        // An answer lost on the line is asked for again after a few polls' time.
        let waited = self.polled.elapsed();
        if !self.status_supported || waited < STATUS_POLL || (self.status_due && waited < 4 * STATUS_POLL) {
            return Ok(());
        }
        self.polled = std::time::Instant::now();
        self.status_due = true;
        let r = self.stream()?.write_all(b"F\r");
        r.map_err(|_| self.lost())
    }

    fn stream(&mut self) -> Result<&mut Stream, crate::canbus::BusError> {
        if self.stream.is_none() && self.connect().is_err() {
            return Err(crate::canbus::BusError::Down(self.port.name()));
        }
        Ok(self.stream.as_mut().expect("connected"))
    }

    fn lost(&mut self) -> crate::canbus::BusError {
        self.stream = None;
        crate::canbus::BusError::Down(self.port.name())
    }

    /// Reads what the adapter has, into `pending`; whether anything was read.
    fn pump(&mut self, wait: std::time::Duration) -> Result<bool, crate::canbus::BusError> {
        use crate::canbus::{BusErrorKind, BusEvent, Received};
        let s = self.stream()?;
        if !crate::canbus::wait_any(&[s.fd()], nix::poll::PollFlags::POLLIN, wait)? {
            return Ok(false);
        }
        let mut buf = [0u8; 1024];
        let n = match s.read(&mut buf) {
            Ok(0) => return Err(self.lost()),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(false),
            Err(_) => return Err(self.lost()),
        };
        let at_us = self.t0.elapsed().as_micros() as u64;
        let mut events = vec![];
        self.host.receive(&buf[..n], &mut events);
        for e in events {
            let event = match e {
                HostEvent::Frame(f) => BusEvent::Frame(f),
                HostEvent::Done => continue,
                HostEvent::Status(flags) => {
                    self.status_due = false;
                    for kind in flags.kinds() {
                        self.pending.push_back(Received { at_us, event: BusEvent::Error(kind) });
                    }
                    continue;
                }
                // A refusal while the flags are asked for: an adapter without `F`.
                HostEvent::Refused if std::mem::take(&mut self.status_due) => {
                    self.status_supported = false;
                    continue;
                }
                HostEvent::Refused | HostEvent::Bad(_) => {
                    self.errors += 1;
                    BusEvent::Error(BusErrorKind::Protocol)
                }
            };
            self.pending.push_back(Received { at_us, event });
        }
        Ok(true)
    }
}

impl crate::canbus::CanBus for SlcanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), crate::canbus::BusError> {
        let line = frame_line(frame, None);
        let r = self.stream()?.write_all(line.as_bytes());
        r.map_err(|_| self.lost())
    }

    fn recv(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Option<crate::canbus::Received>, crate::canbus::BusError> {
        let end = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.pending.pop_front() {
                return Ok(Some(r));
            }
            self.poll_status()?;
            let left = end.saturating_duration_since(std::time::Instant::now()).min(STATUS_POLL);
            if !self.pump(left)? && std::time::Instant::now() >= end {
                return Ok(None);
            }
            if std::time::Instant::now() >= end && self.pending.is_empty() {
                return Ok(None);
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.t0.elapsed().as_micros() as u64
    }
}

/// An SLCAN adapter as an async bus ([`crate::canbus::AsyncCanBus`], for the gateway): the
/// blocking [`SlcanBus`] on a thread of its own, bridged by bounded channels (a serial line
/// has no readiness a runtime can share well across a reopen). The thread ends when the bus
/// is dropped.
pub struct AsyncSlcan {
    to_line: std::sync::mpsc::SyncSender<CanFrame>,
    from_line:
        tokio::sync::Mutex<tokio::sync::mpsc::Receiver<Result<crate::canbus::Received, crate::canbus::BusError>>>,
    t0: std::time::Instant,
}

impl AsyncSlcan {
    pub fn open(port: Port, bitrate: u32) -> Result<AsyncSlcan, crate::canbus::BusError> {
        use crate::canbus::CanBus;
        let mut bus = SlcanBus::open(port, bitrate)?;
        let t0 = bus.t0;
        let (to_line, outgoing) = std::sync::mpsc::sync_channel::<CanFrame>(256);
        let (incoming, from_line) = tokio::sync::mpsc::channel(1024);
        std::thread::Builder::new().name("myohand-slcan".into()).spawn(move || loop {
            loop {
                match outgoing.try_recv() {
                    Ok(f) => {
                        if let Err(e) = bus.send(&f) {
                            if incoming.blocking_send(Err(e)).is_err() {
                                return;
                            }
                        }
                    }
                    Err(std::sync::mpsc::TryRecvError::Empty) => break,
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => return,
                }
            }
            let got = match bus.recv(std::time::Duration::from_millis(1)) {
                Ok(Some(r)) => Ok(r),
                Ok(None) => continue,
                Err(e) => {
                    std::thread::sleep(std::time::Duration::from_millis(100)); // reopened at the next call
                    Err(e)
                }
            };
            if incoming.blocking_send(got).is_err() {
                return;
            }
        })?;
        Ok(AsyncSlcan { to_line, from_line: tokio::sync::Mutex::new(from_line), t0 })
    }
}

impl crate::canbus::AsyncCanBus for AsyncSlcan {
    async fn send(&self, frame: CanFrame) -> Result<(), crate::canbus::BusError> {
        self.try_send(&frame)
    }

    async fn recv(&self) -> Result<crate::canbus::Received, crate::canbus::BusError> {
        self.from_line.lock().await.recv().await.unwrap_or(Err(crate::canbus::BusError::Closed))
    }

    fn try_send(&self, frame: &CanFrame) -> Result<(), crate::canbus::BusError> {
        self.to_line.try_send(*frame).map_err(|e| match e {
            std::sync::mpsc::TrySendError::Full(_) => crate::canbus::BusError::QueueFull,
            std::sync::mpsc::TrySendError::Disconnected(_) => crate::canbus::BusError::Closed,
        })
    }

    fn now_us(&self) -> u64 {
        self.t0.elapsed().as_micros() as u64
    }
}

/// The adapter's side as a bus ([`crate::canbus::CanBus`]), for a device that plays the
/// adapter (`myohand-sim --slcan`): the host's frames arrive as received frames, the
/// device's frames go to the host as lines once it opened the channel, and every command is
/// answered as an adapter does. The host is at the other end of a pty (its slave side, which
/// python-can or `myohand --slcan` opens) or of a serial device.
pub struct AdapterBus {
    /// Our end: the pty's master, or the serial device.
    io: std::fs::File,
    /// The pty's slave, kept open so that the master reads no EIO while no host is there.
    _slave: Option<std::os::fd::OwnedFd>,
    pub slave_path: Option<String>,
    adapter: Adapter,
    pending: std::collections::VecDeque<crate::canbus::Received>,
    t0: std::time::Instant,
}

impl AdapterBus {
    /// A new pty pair; the host opens [`AdapterBus::slave_path`].
    pub fn pty() -> std::io::Result<AdapterBus> {
        let pty = nix::pty::openpty(None, None).map_err(std::io::Error::from)?;
        // Raw: no echo of our own lines back to us, no CR to LF, before any host opens it.
        raw_mode(&pty.slave, 115_200)?;
        let path = nix::unistd::ttyname(&pty.slave).map_err(std::io::Error::from)?;
        let io = std::fs::File::from(pty.master);
        set_nonblocking(&io)?;
        Ok(AdapterBus {
            io,
            _slave: Some(pty.slave),
            slave_path: Some(path.display().to_string()),
            adapter: Adapter::new(),
            pending: Default::default(),
            t0: std::time::Instant::now(),
        })
    }

    /// A serial device (a null-modem cable to the host).
    pub fn serial(path: &str, baud: u32) -> std::io::Result<AdapterBus> {
        use std::os::unix::fs::OpenOptionsExt;
        let io = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
            .open(path)?;
        raw_mode(&io, baud)?;
        Ok(AdapterBus {
            io,
            _slave: None,
            slave_path: None,
            adapter: Adapter::new(),
            pending: Default::default(),
            t0: std::time::Instant::now(),
        })
    }

    /// Lines refused so far (and the last reason), for the shell's log.
    pub fn refused(&self) -> (u64, Option<&LineError>) {
        (self.adapter.refused, self.adapter.last_error.as_ref())
    }

    fn write(&mut self, b: &[u8]) {
        use std::io::Write;
        // A host that does not read (or is not there) loses the line, as a real adapter's
        // full USB buffer does, and the status flags say so; the bus side never blocks on it.
        if self.io.write_all(b).is_err() {
            self.adapter.flags.0 |= StatusFlags::RX_FULL | StatusFlags::DATA_OVERRUN;
        }
    }

    /// Raises status flags, for the host's next `F` (a shell that saw its controller's
    /// error counters rise, a test).
    pub fn raise(&mut self, flags: u8) {
        self.adapter.flags.0 |= flags;
    }
}

fn set_nonblocking(f: &std::fs::File) -> std::io::Result<()> {
    use nix::fcntl::{fcntl, FcntlArg, OFlag};
    let flags = OFlag::from_bits_truncate(fcntl(f, FcntlArg::F_GETFL).map_err(std::io::Error::from)?);
    fcntl(f, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK)).map_err(std::io::Error::from)?;
    Ok(())
}

impl crate::canbus::CanBus for AdapterBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), crate::canbus::BusError> {
        if let Some(line) = self.adapter.from_bus(frame, self.now_us()) {
            self.write(line.as_bytes());
        }
        Ok(())
    }

    fn recv(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Option<crate::canbus::Received>, crate::canbus::BusError> {
        use crate::canbus::{BusEvent, Received};
        use std::io::Read;
        use std::os::fd::AsFd;
        if let Some(r) = self.pending.pop_front() {
            return Ok(Some(r));
        }
        if !crate::canbus::wait_any(&[self.io.as_fd()], nix::poll::PollFlags::POLLIN, timeout)? {
            return Ok(None);
        }
        let mut buf = [0u8; 1024];
        let n = match self.io.read(&mut buf) {
            Ok(n) => n,
            // No host on the pty (EIO), or nothing after all: wait out the time asked.
            Err(_) => {
                std::thread::sleep(timeout.min(std::time::Duration::from_millis(1)));
                return Ok(None);
            }
        };
        let mut actions = vec![];
        self.adapter.receive(&buf[..n], &mut actions);
        let at_us = self.now_us();
        for a in actions {
            match a {
                AdapterAction::Reply(r) => self.write(&r),
                AdapterAction::Send(f) => self.pending.push_back(Received { at_us, event: BusEvent::Frame(f) }),
            }
        }
        Ok(self.pending.pop_front())
    }

    fn now_us(&self) -> u64 {
        self.t0.elapsed().as_micros() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16, d: &[u8]) -> CanFrame {
        CanFrame::new(id, d).unwrap()
    }

    #[test]
    fn commands_and_frames_parse_and_print_as_lawicel_says() {
        assert_eq!(parse("O"), Ok(Command::Open));
        assert_eq!(parse("S8"), Ok(Command::Bitrate(1_000_000)));
        assert_eq!(parse("S4"), Ok(Command::Bitrate(125_000)));
        assert_eq!(parse("s031C"), Ok(Command::Btr(0x03, 0x1C)));
        assert_eq!(parse("t6102"), Err(LineError::Data { got: 0, want: 4 }));
        assert_eq!(parse("t61084017100200000000"), Ok(Command::Frame(f(0x610, &[0x40, 0x17, 0x10, 0x02, 0, 0, 0, 0]))));
        assert_eq!(parse("t0000"), Ok(Command::Frame(f(0, &[]))));
        assert_eq!(frame_line(&f(0x590, &[0x4B, 0x17, 0x10, 0, 0xE8, 3]), None), "t59064B171000E803\r");
        assert_eq!(frame_line(&f(0x710, &[5]), Some(61_000)), "t71010503E8\r");
        let (back, stamp) = frame_body("71010503E8").unwrap();
        assert_eq!((back, stamp), (f(0x710, &[5]), Some(1000)));
    }

    #[test]
    fn bad_lines_are_refused_in_words() {
        for (line, want) in [
            ("", LineError::Empty),
            ("Q", LineError::Unknown('Q')),
            ("S9", LineError::Bitrate("9".into())),
            ("S", LineError::Bitrate("".into())),
            ("t8001", LineError::Identifier(0x800)),
            ("t1009", LineError::Length(9)),
            ("t10010", LineError::Data { got: 1, want: 2 }),
            ("t1001GG", LineError::Hex("GG".into())),
            ("t12", LineError::Hex("12".into())),
            ("T123456780", LineError::Unsupported),
            ("r1230", LineError::Unsupported),
            ("té000", LineError::Hex("é000".into())),
            ("Z2", LineError::Hex("2".into())),
        ] {
            assert_eq!(parse(line), Err(want), "{line:?}");
        }
    }

    #[test]
    fn an_adapter_opens_sends_answers_and_refuses_with_bel_losing_nothing_else() {
        let mut a = Adapter::new();
        let mut out = vec![];
        // A frame before `O` is refused; the rate is set while closed, not once open.
        a.receive(b"t1000\rS4\rO\rt61021122\rS8\r", &mut out);
        assert_eq!(
            out,
            vec![
                AdapterAction::Reply(vec![BEL]),
                AdapterAction::Reply(vec![CR]),
                AdapterAction::Reply(vec![CR]),
                AdapterAction::Send(f(0x610, &[0x11, 0x22])),
                AdapterAction::Reply(b"z\r".to_vec()),
                AdapterAction::Reply(vec![BEL]),
            ]
        );
        assert_eq!((a.bitrate, a.refused), (125_000, 2));
        // A line split across reads, garbage, an overlong line: each refused once, and the
        // good frame after them still goes out.
        out.clear();
        a.receive(b"t61", &mut out);
        a.receive(b"0100\r\x01\x02\r", &mut out);
        a.receive(&[b'x'; 200], &mut out);
        a.receive(b"\rt7001AA\r", &mut out);
        let sent: Vec<_> =
            out.iter().filter_map(|x| if let AdapterAction::Send(f) = x { Some(*f) } else { None }).collect();
        assert_eq!(sent, vec![f(0x610, &[0]), f(0x700, &[0xAA])]);
        assert_eq!(a.refused, 4);
        assert_eq!(a.from_bus(&f(0x710, &[5]), 2_000_000), Some("t710105\r".into()));
        a.receive(b"Z1\r", &mut out);
        assert_eq!(a.from_bus(&f(0x710, &[5]), 2_000_000), Some("t71010507D0\r".into()));
        a.receive(b"C\r", &mut out);
        assert_eq!(a.from_bus(&f(0x710, &[5]), 0), None, "closed: nothing to the host");
    }

    #[test]
    fn a_host_hears_frames_answers_and_refusals() {
        let mut h = Host::default();
        let mut out = vec![];
        h.receive(b"\rz\r\x07t71010507D0\rV1013\rT1234567800\rtXYZ\rF24\rFG\r", &mut out);
        assert_eq!(
            out,
            vec![
                HostEvent::Done,
                HostEvent::Done,
                HostEvent::Refused,
                HostEvent::Frame(f(0x710, &[5])),
                HostEvent::Done,
                HostEvent::Bad(LineError::Unsupported),
                HostEvent::Bad(LineError::Hex("XYZ".into())),
                HostEvent::Status(StatusFlags(0x24)),
                HostEvent::Bad(LineError::Hex("G".into())),
            ]
        );
        assert_eq!(Host::opening(1_000_000).unwrap(), "C\rS8\rZ0\rO\r");
        assert!(Host::opening(33_333).is_err());
    }

    #[test]
    fn a_host_and_an_adapter_talk_over_a_pty_pair() {
        use crate::canbus::CanBus;
        use std::time::Duration;
        let mut adapter = AdapterBus::pty().unwrap();
        let path = adapter.slave_path.clone().unwrap();
        let mut host = SlcanBus::open(Port::parse(&path, 115_200), 1_000_000).unwrap();
        // The host's opening commands reach the adapter, which opens its channel.
        let end = std::time::Instant::now() + Duration::from_secs(2);
        while !adapter.adapter.open {
            assert!(std::time::Instant::now() < end, "the adapter was never opened");
            adapter.recv(Duration::from_millis(10)).unwrap();
        }
        assert_eq!(adapter.adapter.bitrate, 1_000_000);
        host.send(&f(0x610, &[0x40, 0x18, 0x10, 4, 0, 0, 0, 0])).unwrap();
        let got = (0..100).find_map(|_| adapter.recv(Duration::from_millis(10)).unwrap());
        assert_eq!(got.and_then(|r| r.frame().copied()), Some(f(0x610, &[0x40, 0x18, 0x10, 4, 0, 0, 0, 0])));
        adapter.send(&f(0x590, &[0x43, 0x18, 0x10, 4, 7, 0, 0, 0])).unwrap();
        let got = (0..100).find_map(|_| host.recv(Duration::from_millis(10)).unwrap().and_then(|r| r.frame().copied()));
        assert_eq!(got, Some(f(0x590, &[0x43, 0x18, 0x10, 4, 7, 0, 0, 0])));
        assert_eq!(host.errors, 0);
    }

    #[test]
    fn status_flags_are_read_cleared_and_heard_as_the_bus_errors_they_are() {
        use crate::canbus::{BusErrorKind, BusEvent, CanBus};
        use std::time::Duration;
        // The adapter's answer: its flags, cleared by the reading.
        let mut a = Adapter::new();
        a.flags = StatusFlags(StatusFlags::ERROR_PASSIVE | StatusFlags::DATA_OVERRUN);
        let mut out = vec![];
        a.receive(b"F\rF\r", &mut out);
        assert_eq!(out, vec![AdapterAction::Reply(b"F28\r".to_vec()), AdapterAction::Reply(b"F00\r".to_vec())]);
        assert_eq!(StatusFlags(StatusFlags::ARBITRATION_LOST).kinds(), vec![], "arbitration lost is no error");
        assert_eq!(StatusFlags(StatusFlags::BUS_ERROR).kinds(), vec![BusErrorKind::Protocol]);
        // Over a pty: the host polls the flags, and hears error passive once, when raised.
        let mut adapter = AdapterBus::pty().unwrap();
        let path = adapter.slave_path.clone().unwrap();
        let mut host = SlcanBus::open(Port::parse(&path, 115_200), 1_000_000).unwrap();
        let mut heard = vec![];
        let listen = |adapter: &mut AdapterBus, host: &mut SlcanBus, ms: u64| {
            let end = std::time::Instant::now() + Duration::from_millis(ms);
            let mut kinds = vec![];
            while std::time::Instant::now() < end {
                adapter.recv(Duration::from_millis(5)).unwrap();
                if let Some(r) = host.recv(Duration::from_millis(5)).unwrap() {
                    if let BusEvent::Error(k) = r.event {
                        kinds.push(k);
                    }
                }
            }
            kinds
        };
        heard.extend(listen(&mut adapter, &mut host, 700));
        assert_eq!(heard, vec![], "no flags, no errors");
        adapter.raise(StatusFlags::ERROR_PASSIVE);
        let heard = listen(&mut adapter, &mut host, 1200);
        assert_eq!(heard, vec![BusErrorKind::ErrorPassive], "heard once: reading cleared it");
        assert_eq!(host.errors, 0);
    }

    #[test]
    fn a_host_stops_asking_an_adapter_that_refuses_the_status_command() {
        use crate::canbus::CanBus;
        use std::io::{Read, Write};
        use std::time::Duration;
        // An adapter without `F`: every other command done (CR), `F` refused (BEL).
        let pty = nix::pty::openpty(None, None).unwrap();
        raw_mode(&pty.slave, 115_200).unwrap();
        let path = nix::unistd::ttyname(&pty.slave).unwrap().display().to_string();
        let mut io = std::fs::File::from(pty.master);
        set_nonblocking(&io).unwrap();
        let mut host = SlcanBus::open(Port::parse(&path, 115_200), 1_000_000).unwrap();
        let mut asked = 0;
        let end = std::time::Instant::now() + Duration::from_millis(1500);
        while std::time::Instant::now() < end {
            let mut buf = [0u8; 256];
            if let Ok(n) = io.read(&mut buf) {
                for line in buf[..n].split(|&b| b == b'\r').filter(|l| !l.is_empty()) {
                    if line == b"F" {
                        asked += 1;
                        io.write_all(&[BEL]).unwrap();
                    } else {
                        io.write_all(b"\r").unwrap();
                    }
                }
            }
            assert!(host.recv(Duration::from_millis(5)).unwrap().is_none(), "nothing heard");
        }
        assert_eq!(asked, 1, "asked once, then never again");
        assert_eq!(host.errors, 0, "the refusal is no bus error");
        drop(pty.slave);
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(
            std::env::var("MYOHAND_FUZZ").map_or(256, |_| 20_000),
        ))]
        /// Any frame survives a line and back; any bytes at an adapter never panic, and each
        /// line gets exactly one answer.
        #[test]
        fn frames_round_trip_and_any_bytes_are_answered(id in 0u16..0x800, data in proptest::collection::vec(0u8..=255, 0..=8), noise in proptest::collection::vec(0u8..=255, 0..300)) {
            let fr = f(id, &data);
            let line = frame_line(&fr, None);
            proptest::prop_assert_eq!(parse(line.trim_end_matches('\r')), Ok(Command::Frame(fr)));
            let mut a = Adapter::new();
            let mut out = vec![];
            a.receive(&noise, &mut out);
            let crs = noise.iter().filter(|&&b| b == CR).count();
            let replies = out.iter().filter(|x| matches!(x, AdapterAction::Reply(_))).count();
            proptest::prop_assert!(replies >= crs, "{} replies for {} lines", replies, crs);
            // The host's side, fed the same bytes: an event per line, never a panic.
            let mut h = Host::default();
            let mut events = vec![];
            h.receive(&noise, &mut events);
            proptest::prop_assert!(events.len() >= crs);
        }
    }
}
