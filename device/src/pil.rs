//! The processor-in-the-loop link: what a host that runs the plant and the firmware on an
//! emulated Cortex-M4F (`myohand-pil`, in `qemu-system-arm`) exchange over one UART, in
//! lock-step. Lines end in CR as in SLCAN, and CAN frames are SLCAN `t` lines
//! (`myohand_wire::slcan`); the rest use letters SLCAN does not.
//!
//! The host sends one request at a time; the target answers it with the frames its node
//! queued (`t` lines) and then one terminal line, or a BEL for a line it refuses (counted,
//! nothing else changes):
//!
//! | host                                   | target's terminal line                 |
//! |----------------------------------------|----------------------------------------|
//! | `@T`: the time is T us (hex); the node's timers run to it | `.N`: done, the node's next timeout N (hex) or `-` |
//! | `tIIILDD..`: a frame received at that time | `.N`                                |
//! | `kC,B,F,H,T,E,O,X`: a control tick at that time, with the sensors (ADC counts, the trip flag) | `d...`: the drive, the next timeout and the [`Status`] |
//! | `?`: the target's [`Figures`]          | `m...`                                 |
//! | `WK,N`: N runs of the budget workload K (host-comparable figures) | `wK,N,C`: C SysTick counts in all |
//! | `!h`, `!p`, `!f`: a hung loop, a panic, a HardFault (tests) | none: the handler's `s` line, then `b` after the watchdog's reset |
//!
//! Unprompted, the target sends `bC` when it boots (the reset cause) and `sK` when a crash
//! handler has put the outputs in their safe state (K: `p` panic, `f` HardFault, `w` the
//! watchdog's early warning).
//!
//! Time is the host's: the target reads no clock to decide anything, so a run is the same
//! whatever the host's load. Hand-written: the link is this project's own.

use crate::hand::{Drive, ResetCause, Sensors};
use crate::{CanFrame, Node, NvmDevice};
use myohand_wire::slcan;

/// The longest line either side sends (a `d` line with every field at its widest is 111).
pub const MAX_LINE: usize = 128;
pub const CR: u8 = b'\r';
/// A refused line's answer, as in SLCAN.
pub const BEL: u8 = 0x07;

/// What the host observes of the hand each tick, besides the bus: the status record and the
/// settings its force is judged against.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Status {
    /// 0x2001:1, :2, :3 (0.1 mm), :4 (0.1 N), :9.
    pub state: u32,
    pub grip_mode: u32,
    pub aperture: u32,
    pub force: u32,
    pub faults: u32,
    /// 0x2700:1.
    pub grip_cycles: u32,
    /// 0x2100:1 and :2, the opposed and lateral maxima (0.1 N).
    pub max_force: [u32; 2],
    /// 0x1014: the EMCY COB-ID.
    pub emcy_cob: u32,
}

impl Status {
    pub fn of<D: NvmDevice>(node: &Node<D>) -> Status {
        Status {
            state: node.of::<0x2001, 1>(),
            grip_mode: node.of::<0x2001, 2>(),
            aperture: node.of::<0x2001, 3>(),
            force: node.of::<0x2001, 4>(),
            faults: node.of::<0x2001, 9>(),
            grip_cycles: node.of::<0x2700, 1>(),
            max_force: [node.of::<0x2100, 1>(), node.of::<0x2100, 2>()],
            emcy_cob: node.of::<0x1014, 0>(),
        }
    }
}

/// A tick's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickReport {
    pub drive: Drive,
    pub next_timeout: Option<u64>,
    pub status: Status,
}

/// The budget workloads, as `myohand_device::budget` runs them on either machine.
pub use crate::budget::Workload;

/// The target's own figures since it booted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Figures {
    /// The SysTick's clock (Hz) the counts below are in.
    pub clock_hz: u32,
    /// Requests served, and the SysTick counts of the longest one.
    pub requests: u32,
    pub max_request_counts: u32,
    /// Lines refused (BEL).
    pub refused: u32,
    /// The stack's size; the most of it the boot used (painted at reset, read back once the
    /// node and the hand are built), and the most of it used since, serving (painted again
    /// then, read back now).
    pub stack_bytes: u32,
    pub boot_stack_used_bytes: u32,
    pub stack_used_bytes: u32,
    /// Watchdog resets since power-on.
    pub watchdog_resets: u32,
}

/// A fault to inject (tests of the crash handlers and the watchdog).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Inject {
    Hang,
    Panic,
    HardFault,
}

/// Which handler put the outputs in their safe state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafeBy {
    Panic,
    HardFault,
    Watchdog,
}

/// Host to target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    Time(u64),
    Frame(CanFrame),
    Tick(Sensors),
    Figures,
    Workload(Workload, u32),
    Inject(Inject),
}

/// Target to host.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Answer {
    Frame(CanFrame),
    Done { next_timeout: Option<u64> },
    Tick(TickReport),
    Figures(Figures),
    Workload { workload: Workload, runs: u32, counts: u64 },
    Boot(ResetCause),
    Safe(SafeBy),
    Refused,
}

impl Answer {
    /// Whether this ends the answer to a request.
    pub fn is_terminal(&self) -> bool {
        !matches!(self, Answer::Frame(_) | Answer::Boot(_) | Answer::Safe(_))
    }
}

/// Why a line is not a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkError {
    Empty,
    Unknown(u8),
    /// A field missing, extra, not hex, or out of its range.
    Field,
    Frame(slcan::FrameLineError),
    TooLong,
}

/// A line being written, bounded by [`MAX_LINE`] (CR not included).
pub struct Line {
    buf: [u8; MAX_LINE],
    len: usize,
}

impl Default for Line {
    fn default() -> Line {
        Line { buf: [0; MAX_LINE], len: 0 }
    }
}

const DIGITS: &[u8; 16] = b"0123456789ABCDEF";

impl Line {
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
    fn byte(&mut self, b: u8) {
        if self.len < MAX_LINE {
            self.buf[self.len] = b;
            self.len += 1;
        }
    }
    fn hex(&mut self, v: u64) {
        let digits = (64 - v.leading_zeros()).div_ceil(4).max(1);
        for i in (0..digits).rev() {
            self.byte(DIGITS[(v >> (4 * i)) as usize & 0xF]);
        }
    }
    fn fields(&mut self, letter: u8, values: &[u64]) {
        self.byte(letter);
        for (i, &v) in values.iter().enumerate() {
            if i > 0 {
                self.byte(b',');
            }
            self.hex(v);
        }
    }
    fn timeout(&mut self, t: Option<u64>) {
        match t {
            Some(t) => self.hex(t),
            None => self.byte(b'-'),
        }
    }
    fn frame(&mut self, f: &CanFrame) {
        let mut out = [0u8; slcan::MAX_FRAME_LINE];
        let n = slcan::write_line(f, None, &mut out);
        out[..n].iter().for_each(|&b| self.byte(b));
    }
}

/// The comma-separated hex fields of a line's body, exactly `N` of them.
fn fields<const N: usize>(body: &[u8]) -> Result<[u64; N], LinkError> {
    let mut out = [0u64; N];
    let mut parts = body.split(|&b| b == b',');
    for v in out.iter_mut() {
        let p = parts.next().ok_or(LinkError::Field)?;
        if p.is_empty() || p.len() > 16 {
            return Err(LinkError::Field);
        }
        *v = p.iter().try_fold(0u64, |acc, &b| {
            let d = (b as char).to_digit(16).ok_or(LinkError::Field)?;
            Ok(acc << 4 | d as u64)
        })?;
    }
    if parts.next().is_some() {
        return Err(LinkError::Field);
    }
    Ok(out)
}

fn narrow<T: TryFrom<u64>>(v: u64) -> Result<T, LinkError> {
    T::try_from(v).map_err(|_| LinkError::Field)
}

fn flag(v: u64) -> Result<bool, LinkError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(LinkError::Field),
    }
}

fn timeout(body: &[u8]) -> Result<Option<u64>, LinkError> {
    if body == b"-" {
        return Ok(None);
    }
    Ok(Some(fields::<1>(body)?[0]))
}

fn split(line: &[u8]) -> Result<(u8, &[u8]), LinkError> {
    if line.len() > MAX_LINE {
        return Err(LinkError::TooLong);
    }
    line.split_first().map(|(&c, rest)| (c, rest)).ok_or(LinkError::Empty)
}

fn reset_cause_code(c: ResetCause) -> u8 {
    match c {
        ResetCause::PowerOn => b'o',
        ResetCause::Watchdog => b'w',
        ResetCause::Software => b's',
        ResetCause::BrownOut => b'v',
        ResetCause::ResetPin => b'r',
    }
}

impl Request {
    pub fn encode(&self) -> Line {
        let mut l = Line::default();
        match self {
            Request::Time(t) => l.fields(b'@', &[*t]),
            Request::Frame(f) => l.frame(f),
            Request::Tick(s) => l.fields(
                b'k',
                &[
                    s.current_counts as u64,
                    s.battery_counts as u64,
                    s.finger_counts as u64,
                    s.thumb_counts as u64,
                    s.temperature_counts as u64,
                    s.emg_close as u64,
                    s.emg_open as u64,
                    s.tripped as u64,
                ],
            ),
            Request::Figures => l.byte(b'?'),
            Request::Workload(w, n) => l.fields(b'W', &[*w as u64, *n as u64]),
            Request::Inject(i) => {
                l.byte(b'!');
                l.byte(match i {
                    Inject::Hang => b'h',
                    Inject::Panic => b'p',
                    Inject::HardFault => b'f',
                });
            }
        }
        l
    }

    pub fn parse(line: &[u8]) -> Result<Request, LinkError> {
        let (c, body) = split(line)?;
        match c {
            b'@' => Ok(Request::Time(fields::<1>(body)?[0])),
            b't' => slcan::parse_body(body).map(|(f, _)| Request::Frame(f)).map_err(LinkError::Frame),
            b'k' => {
                let v = fields::<8>(body)?;
                let c = |i: usize| narrow::<u16>(v[i]);
                Ok(Request::Tick(Sensors {
                    current_counts: c(0)?,
                    battery_counts: c(1)?,
                    finger_counts: c(2)?,
                    thumb_counts: c(3)?,
                    temperature_counts: c(4)?,
                    emg_close: c(5)?,
                    emg_open: c(6)?,
                    tripped: flag(v[7])?,
                }))
            }
            b'?' if body.is_empty() => Ok(Request::Figures),
            b'W' => {
                let [w, n] = fields::<2>(body)?;
                Ok(Request::Workload(Workload::from_code(w).ok_or(LinkError::Field)?, narrow(n)?))
            }
            b'!' => match body {
                b"h" => Ok(Request::Inject(Inject::Hang)),
                b"p" => Ok(Request::Inject(Inject::Panic)),
                b"f" => Ok(Request::Inject(Inject::HardFault)),
                _ => Err(LinkError::Field),
            },
            b'?' => Err(LinkError::Field),
            other => Err(LinkError::Unknown(other)),
        }
    }
}

impl Answer {
    /// The line (no CR); a refusal is the single BEL byte, with no CR after it.
    pub fn encode(&self) -> Line {
        let mut l = Line::default();
        match self {
            Answer::Frame(f) => l.frame(f),
            Answer::Done { next_timeout } => {
                l.byte(b'.');
                l.timeout(*next_timeout);
            }
            Answer::Tick(r) => {
                let s = &r.status;
                l.fields(
                    b'd',
                    &[
                        r.drive.duty_permille as u16 as u64,
                        r.drive.brake as u64,
                        r.drive.trip_ma as u64,
                        s.state as u64,
                        s.grip_mode as u64,
                        s.aperture as u64,
                        s.force as u64,
                        s.faults as u64,
                        s.grip_cycles as u64,
                        s.max_force[0] as u64,
                        s.max_force[1] as u64,
                        s.emcy_cob as u64,
                    ],
                );
                l.byte(b',');
                l.timeout(r.next_timeout);
            }
            Answer::Figures(f) => l.fields(
                b'm',
                &[
                    f.clock_hz as u64,
                    f.requests as u64,
                    f.max_request_counts as u64,
                    f.refused as u64,
                    f.stack_bytes as u64,
                    f.boot_stack_used_bytes as u64,
                    f.stack_used_bytes as u64,
                    f.watchdog_resets as u64,
                ],
            ),
            Answer::Workload { workload, runs, counts } => l.fields(b'w', &[*workload as u64, *runs as u64, *counts]),
            Answer::Boot(c) => {
                l.byte(b'b');
                l.byte(reset_cause_code(*c));
            }
            Answer::Safe(by) => {
                l.byte(b's');
                l.byte(match by {
                    SafeBy::Panic => b'p',
                    SafeBy::HardFault => b'f',
                    SafeBy::Watchdog => b'w',
                });
            }
            Answer::Refused => l.byte(BEL),
        }
        l
    }

    pub fn parse(line: &[u8]) -> Result<Answer, LinkError> {
        let (c, body) = split(line)?;
        match c {
            BEL if body.is_empty() => Ok(Answer::Refused),
            b't' => slcan::parse_body(body).map(|(f, _)| Answer::Frame(f)).map_err(LinkError::Frame),
            b'.' => Ok(Answer::Done { next_timeout: timeout(body)? }),
            b'd' => {
                let comma = body.iter().rposition(|&b| b == b',').ok_or(LinkError::Field)?;
                let v = fields::<12>(&body[..comma])?;
                let u = |i: usize| narrow::<u32>(v[i]);
                Ok(Answer::Tick(TickReport {
                    drive: Drive {
                        duty_permille: narrow::<u16>(v[0])? as i16,
                        brake: flag(v[1])?,
                        trip_ma: narrow(v[2])?,
                    },
                    next_timeout: timeout(&body[comma + 1..])?,
                    status: Status {
                        state: u(3)?,
                        grip_mode: u(4)?,
                        aperture: u(5)?,
                        force: u(6)?,
                        faults: u(7)?,
                        grip_cycles: u(8)?,
                        max_force: [u(9)?, u(10)?],
                        emcy_cob: u(11)?,
                    },
                }))
            }
            b'm' => {
                let v = fields::<8>(body)?;
                let u = |i: usize| narrow::<u32>(v[i]);
                Ok(Answer::Figures(Figures {
                    clock_hz: u(0)?,
                    requests: u(1)?,
                    max_request_counts: u(2)?,
                    refused: u(3)?,
                    stack_bytes: u(4)?,
                    boot_stack_used_bytes: u(5)?,
                    stack_used_bytes: u(6)?,
                    watchdog_resets: u(7)?,
                }))
            }
            b'w' => {
                let [w, n, counts] = fields::<3>(body)?;
                Ok(Answer::Workload {
                    workload: Workload::from_code(w).ok_or(LinkError::Field)?,
                    runs: narrow(n)?,
                    counts,
                })
            }
            b'b' => match body {
                b"o" => Ok(Answer::Boot(ResetCause::PowerOn)),
                b"w" => Ok(Answer::Boot(ResetCause::Watchdog)),
                b"s" => Ok(Answer::Boot(ResetCause::Software)),
                b"v" => Ok(Answer::Boot(ResetCause::BrownOut)),
                b"r" => Ok(Answer::Boot(ResetCause::ResetPin)),
                _ => Err(LinkError::Field),
            },
            b's' => match body {
                b"p" => Ok(Answer::Safe(SafeBy::Panic)),
                b"f" => Ok(Answer::Safe(SafeBy::HardFault)),
                b"w" => Ok(Answer::Safe(SafeBy::Watchdog)),
                _ => Err(LinkError::Field),
            },
            other => Err(LinkError::Unknown(other)),
        }
    }
}

/// Splits a byte stream into lines at CR (LF ignored); a BEL is a line of its own. A line
/// past [`MAX_LINE`] is dropped to its end and given as [`LinkError::TooLong`] once.
#[derive(Default)]
pub struct Lines {
    buf: Line,
    overflowed: bool,
}

impl Lines {
    /// Feeds one byte; a complete line when this byte ends one.
    pub fn push(&mut self, b: u8) -> Option<Result<&[u8], LinkError>> {
        match b {
            CR => {
                let overflowed = core::mem::take(&mut self.overflowed);
                let len = core::mem::take(&mut self.buf.len);
                if overflowed {
                    return Some(Err(LinkError::TooLong));
                }
                Some(Ok(&self.buf.buf[..len]))
            }
            BEL if self.buf.len == 0 && !self.overflowed => {
                self.buf.buf[0] = BEL;
                Some(Ok(&self.buf.buf[..1]))
            }
            b'\n' => None,
            _ if self.overflowed => None,
            _ if self.buf.len == MAX_LINE => {
                self.overflowed = true;
                self.buf.len = 0;
                None
            }
            _ => {
                self.buf.byte(b);
                None
            }
        }
    }
}

/// What the board does after a request, beyond the answers [`Target::serve`] gave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    None,
    /// A tick whose drive kept the rules: feed the watchdog.
    Feed,
    /// A tick whose drive broke them (answered with the safe drive): the watchdog unfed.
    Unsafe,
    /// Answer with the board's [`Figures`].
    Figures,
    /// Run a budget workload, measured, and answer with its counts.
    Workload(Workload, u32),
    Inject(Inject),
}

/// The target's side of the link: the node and the hand application, served one request
/// at a time. The board (`myohand-pil`) reads the lines, measures, feeds the watchdog and
/// writes the answers; this is the part a host test can run without the emulator. It
/// borrows the node and the hand: the board keeps them in static RAM, built in place.
pub struct Target<'a, D: NvmDevice> {
    pub node: &'a mut Node<D>,
    pub hand: &'a mut crate::hand::Hand,
    hooks: crate::hand::HandHooks,
    now_us: u64,
    /// Lines refused (each answered with a BEL).
    pub refused: u32,
}

impl<'a, D: NvmDevice> Target<'a, D> {
    /// The hand after a reset for `cause` (reported as the firmware does: an EMCY after a
    /// watchdog reset), and the answers of its boot: the cause, its frames, done. `hand` is
    /// the application as `Hand::new` made it for this node.
    pub fn boot(
        node: &'a mut Node<D>,
        hand: &'a mut crate::hand::Hand,
        cause: ResetCause,
        out: &mut impl FnMut(Answer),
    ) -> Target<'a, D> {
        hand.report_boot(cause, node);
        let mut t = Target { node, hand, hooks: crate::hand::HandHooks, now_us: 0, refused: 0 };
        out(Answer::Boot(cause));
        t.finish(out);
        t
    }

    fn pump_events(&mut self) {
        while let Some(e) = self.node.poll_event() {
            self.hand.on_event(self.now_us, &e, self.node);
        }
    }

    fn frames(&mut self, out: &mut impl FnMut(Answer)) {
        while let Some(f) = self.node.poll_transmit() {
            out(Answer::Frame(f));
        }
    }

    fn finish(&mut self, out: &mut impl FnMut(Answer)) {
        self.frames(out);
        out(Answer::Done { next_timeout: self.node.poll_timeout() });
    }

    /// Serves one line (or the error the line splitter gave for it).
    pub fn serve(&mut self, line: Result<&[u8], LinkError>, out: &mut impl FnMut(Answer)) -> Action {
        let Ok(req) = line.and_then(Request::parse) else {
            self.refused = self.refused.saturating_add(1);
            out(Answer::Refused);
            return Action::None;
        };
        match req {
            Request::Time(t) if t < self.now_us => {
                // Time runs forward only: a step back is the host's mistake, refused.
                self.refused = self.refused.saturating_add(1);
                out(Answer::Refused);
                Action::None
            }
            Request::Time(t) => {
                self.now_us = t;
                self.node.handle_timeout(t);
                self.pump_events();
                self.finish(out);
                Action::None
            }
            Request::Frame(f) => {
                self.node.handle_frame(self.now_us, &f, &mut self.hooks);
                self.pump_events();
                self.finish(out);
                Action::None
            }
            Request::Tick(s) => {
                self.node.handle_timeout(self.now_us);
                self.pump_events();
                let mut drive = self.hand.tick(self.now_us, &s, self.node);
                let safe = self.hand.drive_is_safe(&drive);
                if !safe {
                    // The board's outputs in their safe state, and no feeding: the watchdog
                    // resets the hand unless the next ticks are right again.
                    drive = Drive::default();
                }
                self.frames(out);
                let status = Status::of(self.node);
                out(Answer::Tick(TickReport { drive, next_timeout: self.node.poll_timeout(), status }));
                if safe {
                    Action::Feed
                } else {
                    Action::Unsafe
                }
            }
            Request::Figures => Action::Figures,
            Request::Workload(w, n) => Action::Workload(w, n),
            Request::Inject(i) => Action::Inject(i),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sensors() -> impl Strategy<Value = Sensors> {
        (proptest::array::uniform7(any::<u16>()), any::<bool>()).prop_map(|(c, tripped)| Sensors {
            current_counts: c[0],
            battery_counts: c[1],
            finger_counts: c[2],
            thumb_counts: c[3],
            temperature_counts: c[4],
            emg_close: c[5],
            emg_open: c[6],
            tripped,
        })
    }

    fn frame() -> impl Strategy<Value = CanFrame> {
        (0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)).prop_map(|(id, d)| CanFrame::new(id, &d).unwrap())
    }

    fn request() -> impl Strategy<Value = Request> {
        prop_oneof![
            any::<u64>().prop_map(Request::Time),
            frame().prop_map(Request::Frame),
            sensors().prop_map(Request::Tick),
            Just(Request::Figures),
            (0u64..3, any::<u32>()).prop_map(|(w, n)| Request::Workload(Workload::from_code(w).unwrap(), n)),
            prop_oneof![Just(Inject::Hang), Just(Inject::Panic), Just(Inject::HardFault)].prop_map(Request::Inject),
        ]
    }

    fn answer() -> impl Strategy<Value = Answer> {
        let status = proptest::array::uniform9(any::<u32>()).prop_map(|v| Status {
            state: v[0],
            grip_mode: v[1],
            aperture: v[2],
            force: v[3],
            faults: v[4],
            grip_cycles: v[5],
            max_force: [v[6], v[7]],
            emcy_cob: v[8],
        });
        let tick = (any::<i16>(), any::<bool>(), any::<u16>(), proptest::option::of(any::<u64>()), status).prop_map(
            |(duty_permille, brake, trip_ma, next_timeout, status)| {
                Answer::Tick(TickReport { drive: Drive { duty_permille, brake, trip_ma }, next_timeout, status })
            },
        );
        prop_oneof![
            frame().prop_map(Answer::Frame),
            proptest::option::of(any::<u64>()).prop_map(|next_timeout| Answer::Done { next_timeout }),
            tick,
            proptest::array::uniform8(any::<u32>()).prop_map(|v| Answer::Figures(Figures {
                clock_hz: v[0],
                requests: v[1],
                max_request_counts: v[2],
                refused: v[3],
                stack_bytes: v[4],
                boot_stack_used_bytes: v[5],
                stack_used_bytes: v[6],
                watchdog_resets: v[7],
            })),
            (0u64..3, any::<u32>(), any::<u64>()).prop_map(|(w, runs, counts)| Answer::Workload {
                workload: Workload::from_code(w).unwrap(),
                runs,
                counts
            }),
            prop_oneof![
                Just(ResetCause::PowerOn),
                Just(ResetCause::Watchdog),
                Just(ResetCause::Software),
                Just(ResetCause::BrownOut),
                Just(ResetCause::ResetPin)
            ]
            .prop_map(Answer::Boot),
            prop_oneof![Just(SafeBy::Panic), Just(SafeBy::HardFault), Just(SafeBy::Watchdog)].prop_map(Answer::Safe),
            Just(Answer::Refused),
        ]
    }

    /// Feeds `bytes` through [`Lines`], collecting what it gives.
    fn lines(bytes: &[u8]) -> std::vec::Vec<Result<std::vec::Vec<u8>, LinkError>> {
        let mut l = Lines::default();
        bytes.iter().filter_map(|&b| l.push(b).map(|r| r.map(|s| s.to_vec()))).collect()
    }

    proptest! {
        #[test]
        fn every_request_round_trips_through_a_line(r in request()) {
            let line = r.encode();
            prop_assert!(line.as_bytes().len() < MAX_LINE);
            prop_assert_eq!(Request::parse(line.as_bytes()), Ok(r));
        }

        #[test]
        fn every_answer_round_trips_through_a_line(a in answer()) {
            let line = a.encode();
            prop_assert!(line.as_bytes().len() < MAX_LINE);
            prop_assert_eq!(Answer::parse(line.as_bytes()), Ok(a));
            let mut bytes = line.as_bytes().to_vec();
            if a != Answer::Refused {
                bytes.push(CR);
            }
            prop_assert_eq!(lines(&bytes), vec![Ok(line.as_bytes().to_vec())]);
        }

        #[test]
        fn any_bytes_give_messages_or_errors_and_the_stream_recovers(noise in proptest::collection::vec(any::<u8>(), 0..300)) {
            for l in lines(&noise).into_iter().flatten() {
                let _ = Request::parse(&l);
                let _ = Answer::parse(&l);
            }
            // Whatever came before, a CR ends it, and the next line is read whole.
            let mut bytes = noise.clone();
            bytes.push(CR);
            bytes.extend_from_slice(b"@3E8\r");
            let got = lines(&bytes);
            prop_assert_eq!(got.last().cloned(), Some(Ok(b"@3E8".to_vec())));
        }
    }

    #[test]
    fn the_target_serves_each_request_with_its_frames_then_one_terminal_line() {
        use crate::hand::Hand;
        let mut node = Node::new(16, crate::RamNvm::default(), 0);
        let mut hand = Hand::new(&node);
        let mut out = std::vec::Vec::new();
        let mut t = Target::boot(&mut node, &mut hand, ResetCause::PowerOn, &mut |a| out.push(a));
        // The boot: its cause, the boot-up frame, done with the first heartbeat's time.
        assert_eq!(out[0], Answer::Boot(ResetCause::PowerOn));
        assert_eq!(out[1], Answer::Frame(CanFrame::full_len(0x710, [0])));
        assert!(matches!(out.last(), Some(Answer::Done { next_timeout: Some(_) })));
        let serve = |t: &mut Target<'_, crate::RamNvm>, line: &[u8]| {
            let mut out = std::vec::Vec::new();
            let action = t.serve(Ok(line), &mut |a| out.push(a));
            (action, out)
        };
        // An SDO read at 1 ms: its answer, then done.
        assert_eq!(serve(&mut t, b"@3E8").0, Action::None);
        let (action, out) = serve(&mut t, b"t61084001100000000000");
        assert_eq!(action, Action::None);
        assert!(matches!(out[0], Answer::Frame(f) if f.id() == 0x590), "{out:?}");
        assert!(matches!(out[1], Answer::Done { .. }));
        // A tick on plausible sensors: the drive (at rest: off) and the watchdog fed.
        let (action, out) = serve(&mut t, b"k5,352,320,32,2B,0,0,0");
        assert_eq!(action, Action::Feed);
        let Some(Answer::Tick(r)) = out.last() else { panic!("{out:?}") };
        assert_eq!(r.drive.duty_permille, 0);
        assert_eq!(r.status, Status::of(t.node));
        // Time going back, and a bad line: refused, counted, nothing served.
        assert_eq!(serve(&mut t, b"@0"), (Action::None, vec![Answer::Refused]));
        assert_eq!(serve(&mut t, b"zz"), (Action::None, vec![Answer::Refused]));
        assert_eq!(t.refused, 2);
        // The board's own requests come back as actions, unanswered here.
        assert_eq!(serve(&mut t, b"?"), (Action::Figures, vec![]));
        assert_eq!(serve(&mut t, b"W2,64"), (Action::Workload(Workload::Control, 100), vec![]));
        assert_eq!(serve(&mut t, b"!h"), (Action::Inject(Inject::Hang), vec![]));
    }

    #[test]
    fn refused_lines_name_their_fault() {
        assert_eq!(Request::parse(b""), Err(LinkError::Empty));
        assert_eq!(Request::parse(b"x"), Err(LinkError::Unknown(b'x')));
        assert_eq!(Request::parse(b"@"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"@1,2"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"@G"), Err(LinkError::Field));
        // A sensor reading past 16 bits, a trip flag of 2, a field short.
        assert_eq!(Request::parse(b"k10000,0,0,0,0,0,0,0"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"k0,0,0,0,0,0,0,2"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"k0,0,0,0,0,0,0"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"t8000"), Err(LinkError::Frame(slcan::FrameLineError::Identifier(0x800))));
        assert_eq!(Request::parse(b"!x"), Err(LinkError::Field));
        assert_eq!(Request::parse(b"W7,1"), Err(LinkError::Field));
        assert_eq!(Request::parse(&[b'@'; MAX_LINE + 1]), Err(LinkError::TooLong));
        let long: std::vec::Vec<u8> = core::iter::repeat_n(b'1', MAX_LINE + 5).chain([CR, b'?', CR]).collect();
        assert_eq!(lines(&long), vec![Err(LinkError::TooLong), Ok(b"?".to_vec())]);
    }
}
