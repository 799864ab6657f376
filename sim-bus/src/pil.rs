//! Processor-in-the-loop: the firmware on an emulated Cortex-M4F (`myohand-pil` in
//! `qemu-system-arm -M mps2-an386`), the plant here, in lock-step over the emulated board's
//! UART (`myohand_device::pil`, the link's lines).
//!
//! [`PilHand`] is a bus [`Device`] as [`crate::hand::SimHand`] is, on the same plant: each
//! frame the bus delivers goes to the target at its time, and each control tick sends the
//! plant's sensor readings and takes back the target's drive, its frames and its status. The
//! target decides nothing by its own clock, so a run is the same whatever the host's load:
//! the same scenarios run in process and on the target, and their summaries compare.
//!
//! QEMU runs with `-icount shift=0` (one instruction per virtual ns): the target's SysTick
//! figures are instruction counts, repeatable run to run.

use std::collections::VecDeque;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

use myohand_device::hand::{Drive, ResetCause, Sensors};
use myohand_device::pil::{
    Answer, Figures, Inject, Lines, LinkError, Request, SafeBy, Status, TickReport, Workload, CR,
};
use myohand_device::CanFrame;

use crate::hand::{observe, Physics, Stepped, TracePoint, TICK_US};
use crate::plant::{Plant, PlantParams};
use crate::scenario::{Observed, ScenarioHand, Summary};
use crate::sim::Device;

/// How long the host waits for an answer (real time) before it calls the target dead. The
/// longest wait is a watchdog reset: two expiries of 2 ms of virtual time, a few hundred ms
/// of real time under TCG on a loaded machine.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(30);

/// Why the target cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum PilError {
    #[error("cannot start {qemu}: {source} (tools/setup --tests installs qemu-system-arm)")]
    Spawn { qemu: String, source: std::io::Error },
    #[error("the PIL image {0} is missing: cargo build --release --target thumbv7em-none-eabihf -p myohand-pil")]
    NoImage(PathBuf),
    #[error("the link to the target: {0}")]
    Io(#[from] std::io::Error),
    #[error("the target sent no answer within {0:?} (it or QEMU is dead)")]
    Silent(Duration),
    #[error("the target refused the host's own request {0:?}")]
    Refused(Request),
    #[error("the target sent a line that is not the link's ({0:?})")]
    Garbled(LinkError),
    #[error("the target sent {got:?} where {want} was due")]
    Unexpected { got: Answer, want: &'static str },
}

/// The default place of the PIL image, built by `tools/test-all` (and the error says how).
pub fn default_image() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    std::env::var_os("MYOHAND_PIL_IMAGE")
        .map(PathBuf::from)
        .unwrap_or_else(|| target.join("thumbv7em-none-eabihf/release/myohand-pil"))
}

/// The emulator and its board's UART: requests out, answers in (a reader thread splits the
/// lines, so that a dead emulator is a timeout, never a hang).
pub struct Target {
    child: Child,
    stdin: ChildStdin,
    answers: Receiver<Result<Answer, LinkError>>,
    /// Every line sent, for tests that look at the link itself.
    pub sent_lines: u64,
}

impl Target {
    /// Boots `image` in `qemu-system-arm`; the boot's answers follow on [`Target::next_answer`].
    pub fn start(image: &Path) -> Result<Target, PilError> {
        if !image.is_file() {
            return Err(PilError::NoImage(image.to_path_buf()));
        }
        let qemu = std::env::var("MYOHAND_QEMU_ARM").unwrap_or_else(|_| "qemu-system-arm".into());
        let mut child = Command::new(&qemu)
            .args(["-M", "mps2-an386", "-icount", "shift=0", "-display", "none", "-monitor", "none"])
            .args(["-serial", "stdio", "-kernel"])
            .arg(image)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|source| PilError::Spawn { qemu, source })?;
        let stdin = child.stdin.take().expect("piped");
        let stdout = child.stdout.take().expect("piped");
        let (tx, answers) = mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = Lines::default();
            for b in BufReader::new(stdout).bytes() {
                let Ok(b) = b else { break };
                if let Some(line) = lines.push(b) {
                    // The CR a crash handler sends first ends a partial line: an empty line.
                    if matches!(line, Ok([])) {
                        continue;
                    }
                    if tx.send(line.and_then(Answer::parse)).is_err() {
                        break;
                    }
                }
            }
        });
        Ok(Target { child, stdin, answers, sent_lines: 0 })
    }

    /// Sends raw bytes (tests of malformed lines).
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), PilError> {
        self.stdin.write_all(bytes)?;
        self.stdin.flush()?;
        Ok(())
    }

    pub fn send(&mut self, requests: &[Request]) -> Result<(), PilError> {
        let mut bytes = Vec::new();
        for r in requests {
            bytes.extend_from_slice(r.encode().as_bytes());
            bytes.push(CR);
        }
        self.sent_lines += requests.len() as u64;
        self.send_raw(&bytes)
    }

    /// The next answer, or the link's error.
    pub fn next_answer(&mut self) -> Result<Result<Answer, LinkError>, PilError> {
        match self.answers.recv_timeout(ANSWER_TIMEOUT) {
            Ok(a) => Ok(a),
            Err(RecvTimeoutError::Timeout) => Err(PilError::Silent(ANSWER_TIMEOUT)),
            Err(RecvTimeoutError::Disconnected) => Err(PilError::Silent(Duration::ZERO)),
        }
    }
}

impl Drop for Target {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The simulated plant driven by the firmware on the emulated target.
pub struct PilHand {
    pub target: Target,
    pub plant: Plant,
    pub drive: Drive,
    /// The hand's status as of its last tick.
    pub status: Status,
    pub observed: Option<Observed>,
    pub trace: Option<Vec<TracePoint>>,
    /// Every boot of the target and its cause (the first is the power-on).
    pub boots: Vec<ResetCause>,
    /// Every safe-state report of a crash handler, with the host's time.
    pub safe_states: Vec<(u64, SafeBy)>,
    /// The first failure of the link; the hand stops (its drive safe) from then on.
    pub failure: Option<String>,
    tx: VecDeque<CanFrame>,
    next_timeout: Option<u64>,
    next_tick_us: u64,
    /// The time the target was last told.
    target_now_us: u64,
    physics: Physics,
}

impl PilHand {
    /// Boots the target on `image` beside a plant of `params`.
    pub fn start(image: &Path, params: PlantParams, seed: u64) -> Result<PilHand, PilError> {
        let target = Target::start(image)?;
        // The mechanism the plant is built with: the hand's own default (0x2600:11), as the
        // in-process hand reads it from its node.
        let mechanism = myohand_device::values::Values::defaults(16).of::<0x2600, 11>() as u8;
        let mut hand = PilHand {
            target,
            plant: Plant::new(params, mechanism, seed),
            drive: Drive::default(),
            status: Status::default(),
            observed: None,
            trace: None,
            boots: Vec::new(),
            safe_states: Vec::new(),
            failure: None,
            tx: VecDeque::new(),
            next_timeout: None,
            next_tick_us: 0,
            target_now_us: 0,
            physics: Physics::default(),
        };
        hand.await_boot()?;
        Ok(hand)
    }

    /// The target's boot: its cause, its frames, done.
    fn await_boot(&mut self) -> Result<(), PilError> {
        loop {
            match self.answer()? {
                Answer::Boot(c) => {
                    self.boots.push(c);
                    self.target_now_us = 0;
                }
                Answer::Done { next_timeout } if !self.boots.is_empty() => {
                    self.next_timeout = next_timeout;
                    return Ok(());
                }
                other => return Err(PilError::Unexpected { got: other, want: "the boot" }),
            }
        }
    }

    /// The next answer that is not a frame or a crash handler's report (those are taken in).
    fn answer(&mut self) -> Result<Answer, PilError> {
        loop {
            match self.target.next_answer()?.map_err(PilError::Garbled)? {
                Answer::Frame(f) => {
                    if let Some(o) = self.observed.as_mut() {
                        o.frame(&f, self.status.emcy_cob);
                    }
                    self.tx.push_back(f);
                }
                Answer::Safe(by) => {
                    self.safe_states.push((self.next_tick_us, by));
                    // The board's outputs: braked, no drive.
                    self.drive = Drive::default();
                    self.physics = Physics::default();
                }
                a => return Ok(a),
            }
        }
    }

    /// Sends `requests` at once and takes their answers; the last one's terminal answer.
    fn exchange(&mut self, requests: &[Request]) -> Result<Answer, PilError> {
        self.target.send(requests)?;
        let mut last = None;
        for r in requests {
            let a = self.answer()?;
            match a {
                Answer::Refused => return Err(PilError::Refused(*r)),
                Answer::Done { next_timeout } | Answer::Tick(TickReport { next_timeout, .. }) => {
                    self.next_timeout = next_timeout;
                }
                Answer::Boot(c) => {
                    // An unprompted reset (the watchdog): the request was lost with it.
                    self.boots.push(c);
                    self.target_now_us = 0;
                    return Err(PilError::Unexpected { got: a, want: "an answer" });
                }
                _ => {}
            }
            last = Some(a);
        }
        Ok(last.expect("at least one request"))
    }

    fn at(&self, now_us: u64) -> Option<Request> {
        (now_us != self.target_now_us).then_some(Request::Time(now_us))
    }

    fn fail(&mut self, e: PilError) {
        if self.failure.is_none() {
            self.failure = Some(e.to_string());
        }
        self.drive = Drive::default();
    }

    /// Injects a crash and waits for the target to come back: the safe-state reports, then
    /// the boot after the watchdog's reset.
    pub fn crash(&mut self, fault: Inject) -> Result<(), PilError> {
        self.target.send(&[Request::Inject(fault)])?;
        self.await_boot()
    }

    /// The target's own figures.
    pub fn figures(&mut self) -> Result<Figures, PilError> {
        match self.exchange(&[Request::Figures])? {
            Answer::Figures(f) => Ok(f),
            got => Err(PilError::Unexpected { got, want: "the figures" }),
        }
    }

    /// `runs` runs of a budget workload on the target: its SysTick counts in all.
    pub fn workload(&mut self, w: Workload, runs: u32) -> Result<u64, PilError> {
        match self.exchange(&[Request::Workload(w, runs)])? {
            Answer::Workload { counts, .. } => Ok(counts),
            got => Err(PilError::Unexpected { got, want: "the workload's counts" }),
        }
    }

    /// Sends raw bytes and takes the answers up to `terminals` terminal lines (tests of
    /// malformed lines): the answers, frames included.
    pub fn raw(&mut self, bytes: &[u8], terminals: usize) -> Result<Vec<Answer>, PilError> {
        self.target.send_raw(bytes)?;
        let mut out = Vec::new();
        while out.iter().filter(|a: &&Answer| a.is_terminal()).count() < terminals {
            out.push(self.target.next_answer()?.map_err(PilError::Garbled)?);
        }
        Ok(out)
    }

    fn tick(&mut self, t: u64, s: Sensors) -> Result<TickReport, PilError> {
        let mut reqs: Vec<Request> = self.at(t).into_iter().collect();
        reqs.push(Request::Tick(s));
        match self.exchange(&reqs)? {
            Answer::Tick(r) => {
                self.target_now_us = t;
                Ok(r)
            }
            got => Err(PilError::Unexpected { got, want: "the tick's drive" }),
        }
    }

    fn advance_physics(&mut self) {
        if let Stepped::Done(t) = self.physics.advance(&mut self.plant, crate::plant::SUBSTEPS) {
            observe(&mut self.plant, &mut self.observed, &mut self.trace, &self.drive, &self.status, t);
        }
    }
}

impl Device for PilHand {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        if self.failure.is_some() {
            return;
        }
        let mut reqs: Vec<Request> = self.at(now_us).into_iter().collect();
        reqs.push(Request::Frame(*frame));
        match self.exchange(&reqs) {
            Ok(_) => self.target_now_us = now_us,
            Err(e) => self.fail(e),
        }
    }

    fn handle_timeout(&mut self, now_us: u64) {
        while self.next_tick_us <= now_us {
            self.advance_physics();
            let t = self.next_tick_us;
            self.next_tick_us += TICK_US;
            if self.failure.is_some() {
                continue;
            }
            let s = self.plant.sensors();
            match self.tick(t, s) {
                Ok(r) => {
                    self.drive = r.drive;
                    self.status = r.status;
                    self.physics.start(&mut self.plant, t, &self.drive);
                    self.advance_physics();
                }
                Err(e) => self.fail(e),
            }
        }
        if self.failure.is_none() && self.next_timeout.is_some_and(|t| t <= now_us) {
            if let Some(r) = self.at(now_us) {
                match self.exchange(&[r]) {
                    Ok(_) => self.target_now_us = now_us,
                    Err(e) => self.fail(e),
                }
            }
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    fn poll_timeout(&self) -> Option<u64> {
        Some(self.next_timeout.map_or(self.next_tick_us, |t| t.min(self.next_tick_us)))
    }
}

impl ScenarioHand for PilHand {
    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }
    fn observe(&mut self, observed: Observed, traced: bool) {
        self.observed = Some(observed);
        self.trace = traced.then(Vec::new);
    }
    fn finish(&mut self) -> (Summary, Vec<TracePoint>) {
        (
            Summary::from_status(&self.status, self.observed.take().unwrap_or_default()),
            self.trace.take().unwrap_or_default(),
        )
    }
}
