//! The hand's bench tests, sans-I/O: closing time and grip force, measured from its own
//! status stream (TPDO1: state, aperture, force, current). A [`Procedure`] says which grip
//! command to stream now (a master repeats it every 100 ms: the hand's command watchdog)
//! and takes the samples with their time; the shells send and receive (`myohand test` on a
//! bus, the gateway's fitting page by SDO and its event stream).

use serde::Serialize;

/// The paper's closing time: under 0.4 s from open to contact.
pub const PAPER_CLOSING_S: f64 = 0.4;

/// One status sample (TPDO1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Sample {
    pub t_us: u64,
    pub state: u8,
    pub aperture_mm: f64,
    pub force_n: f64,
    pub current_a: f64,
}

/// One phase: a command streamed for a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phase {
    pub label: &'static str,
    /// The grip command code (`myohand_od::table::command`) and its target force (0.1 N).
    pub code: u8,
    pub force_dn: u16,
    pub ms: u64,
}

/// Which test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Test {
    ClosingTime,
    GripForce,
}

/// A test's run: its phases walked by time, the samples of each.
#[derive(Clone, Debug)]
pub struct Procedure {
    pub test: Test,
    phases: Vec<Phase>,
    at: usize,
    began_us: Option<u64>,
    /// When each phase began (the time its command was first due).
    starts: Vec<u64>,
    samples: Vec<Vec<Sample>>,
}

/// Why a test gives no result.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TestError {
    #[error("the test is not finished")]
    Unfinished,
    #[error("no status arrived from the hand during \"{0}\": is it operational, its TPDO1 on?")]
    NoSamples(&'static str),
    #[error("the hand did not open (aperture {0:.1} mm): is something in the way, or a fault active? (myohand info)")]
    DidNotOpen(f64),
    #[error("the hand did not close to contact within 1.2 s (remove any object between the fingers)")]
    DidNotClose,
}

/// The closing time's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClosingTime {
    pub closing_time_s: f64,
    pub from_aperture_mm: f64,
    pub paper_target_s: f64,
    pub meets_paper: bool,
    pub note: &'static str,
    /// The closing stroke: (time since the command, s; aperture, mm).
    pub stroke: Vec<(f64, f64)>,
}

/// The grip force's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GripForce {
    pub peak_force_n: f64,
    pub held_force_n: f64,
    pub peak_current_a: f64,
    pub final_state: &'static str,
    pub samples: usize,
    /// Along the stroke: (aperture, mm; force, N; current, A).
    pub stroke: Vec<(f64, f64, f64)>,
    /// Plot files written by the shell, if any.
    pub plots: Vec<String>,
}

impl std::fmt::Display for ClosingTime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "closing time {:.3} s from {:.0} mm to contact ({} the paper's < {} s; {})",
            self.closing_time_s,
            self.from_aperture_mm,
            if self.meets_paper { "meets" } else { "misses" },
            self.paper_target_s,
            self.note
        )
    }
}

impl std::fmt::Display for GripForce {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "peak force {:.1} N, held {:.1} N, peak current {:.2} A ({} samples)",
            self.peak_force_n, self.held_force_n, self.peak_current_a, self.samples
        )?;
        for p in &self.plots {
            write!(f, "\n  {p}")?;
        }
        Ok(())
    }
}

impl Procedure {
    fn new(test: Test, phases: Vec<Phase>) -> Procedure {
        let n = phases.len();
        Procedure { test, phases, at: 0, began_us: None, starts: vec![], samples: vec![vec![]; n] }
    }

    /// Opens fully (1.2 s of release), then closes at full speed (1.2 s).
    pub fn closing_time() -> Procedure {
        use myohand_od::table::command;
        Procedure::new(
            Test::ClosingTime,
            vec![
                Phase { label: "opening", code: command::RELEASE, force_dn: 0, ms: 1200 },
                Phase { label: "closing", code: command::CLOSE, force_dn: 0, ms: 1200 },
            ],
        )
    }

    /// Opens, then grips (a force gauge) at 150 N asked, the hand's limit applying, for 2 s.
    pub fn grip_force() -> Procedure {
        use myohand_od::table::command;
        Procedure::new(
            Test::GripForce,
            vec![
                Phase { label: "opening", code: command::RELEASE, force_dn: 0, ms: 1200 },
                Phase { label: "gripping", code: command::FORCE, force_dn: 1500, ms: 2000 },
            ],
        )
    }

    pub fn of(test: Test) -> Procedure {
        match test {
            Test::ClosingTime => Procedure::closing_time(),
            Test::GripForce => Procedure::grip_force(),
        }
    }

    /// The phase due at `now_us` (the procedure's clock starts at the first call); none once
    /// finished. A phase begins when it is first found due: the caller sends its command
    /// then, and the closing time counts from there.
    pub fn due(&mut self, now_us: u64) -> Option<Phase> {
        let began = *self.began_us.get_or_insert(now_us);
        if self.starts.is_empty() {
            self.starts.push(began);
        }
        while let Some(p) = self.phases.get(self.at) {
            if now_us < self.starts[self.at] + p.ms * 1000 {
                return Some(*p);
            }
            self.at += 1;
            self.starts.push(now_us);
        }
        None
    }

    /// The index of the phase running.
    pub fn phase(&self) -> usize {
        self.at
    }

    /// The phase running (and its progress, ms of all).
    pub fn progress(&self) -> (Option<&'static str>, u64, u64) {
        let all: u64 = self.phases.iter().map(|p| p.ms).sum();
        let done: u64 = self.phases[..self.at.min(self.phases.len())].iter().map(|p| p.ms).sum();
        (self.phases.get(self.at).map(|p| p.label), done, all)
    }

    pub fn is_done(&self) -> bool {
        self.at >= self.phases.len()
    }

    /// A sample, into the phase it falls in by its time.
    pub fn sample(&mut self, s: Sample) {
        let i = (0..self.starts.len()).rev().find(|&i| s.t_us >= self.starts[i]);
        if let Some(i) = i.filter(|&i| i < self.phases.len()) {
            self.samples[i].push(s);
        }
    }

    /// A phase's samples.
    pub fn samples(&self, phase: usize) -> &[Sample] {
        self.samples.get(phase).map_or(&[], |v| v.as_slice())
    }

    pub fn closing_time_result(&self) -> Result<ClosingTime, TestError> {
        if !self.is_done() {
            return Err(TestError::Unfinished);
        }
        let opened = self.samples(0);
        let open_mm = opened.last().ok_or(TestError::NoSamples("opening"))?.aperture_mm;
        if open_mm < 90.0 {
            return Err(TestError::DidNotOpen(open_mm));
        }
        let t0 = self.starts[1];
        let closing = self.samples(1);
        let contact = closing.iter().find(|s| s.aperture_mm < 1.0).ok_or(TestError::DidNotClose)?;
        let t = (contact.t_us - t0) as f64 / 1e6;
        Ok(ClosingTime {
            closing_time_s: t,
            from_aperture_mm: open_mm,
            paper_target_s: PAPER_CLOSING_S,
            meets_paper: t < PAPER_CLOSING_S,
            note: "from the command to contact: the motor's acceleration (a bus command reaches full speed within 100 ms; grip.accel shapes EMG commands only) and the end-stop zone",
            stroke: closing.iter().map(|s| ((s.t_us.saturating_sub(t0)) as f64 / 1e6, s.aperture_mm)).collect(),
        })
    }

    pub fn grip_force_result(&self) -> Result<GripForce, TestError> {
        if !self.is_done() {
            return Err(TestError::Unfinished);
        }
        let samples = self.samples(1);
        let last = samples.last().ok_or(TestError::NoSamples("gripping"))?;
        Ok(GripForce {
            peak_force_n: samples.iter().map(|s| s.force_n).fold(0.0, f64::max),
            held_force_n: last.force_n,
            peak_current_a: samples.iter().map(|s| s.current_a.abs()).fold(0.0, f64::max),
            final_state: myohand_od::table::state::name(last.state),
            samples: samples.len(),
            stroke: samples.iter().map(|s| (s.aperture_mm, s.force_n, s.current_a)).collect(),
            plots: vec![],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t_ms: u64, aperture_mm: f64) -> Sample {
        Sample { t_us: t_ms * 1000, aperture_mm, ..Sample::default() }
    }

    #[test]
    fn the_phases_follow_by_time_and_the_closing_time_counts_from_the_close_command() {
        let mut p = Procedure::closing_time();
        assert_eq!(p.due(5_000_000).map(|ph| ph.label), Some("opening"));
        p.sample(s(5_100, 60.0));
        p.sample(s(6_150, 100.0));
        assert_eq!(p.due(6_200_000).map(|ph| ph.label), Some("closing"));
        // Contact 330 ms after the close command (due at 6.2 s).
        for (t, a) in [(6_250, 90.0), (6_400, 40.0), (6_530, 0.5), (6_600, 0.0)] {
            p.sample(s(t, a));
        }
        assert_eq!(p.closing_time_result(), Err(TestError::Unfinished));
        assert_eq!(p.due(7_400_000), None);
        let r = p.closing_time_result().unwrap();
        assert!((r.closing_time_s - 0.33).abs() < 1e-9 && r.meets_paper && r.from_aperture_mm == 100.0, "{r:?}");
        assert_eq!(r.stroke.len(), 4);
    }

    /// Walks a procedure to its end (each phase begins when found due).
    fn finish(p: &mut Procedure, from_ms: u64) {
        let mut t = from_ms * 1000;
        while p.due(t).is_some() {
            t += 100_000;
        }
    }

    #[test]
    fn a_hand_that_does_not_open_or_close_is_said_so() {
        let mut p = Procedure::closing_time();
        p.due(0);
        p.sample(s(1000, 50.0));
        finish(&mut p, 1200);
        assert_eq!(p.closing_time_result(), Err(TestError::DidNotOpen(50.0)));
        let mut p = Procedure::closing_time();
        p.due(0);
        p.sample(s(1000, 100.0));
        p.due(1_300_000);
        p.sample(s(2000, 30.0));
        finish(&mut p, 2000);
        assert_eq!(p.closing_time_result(), Err(TestError::DidNotClose));
        let mut p = Procedure::grip_force();
        finish(&mut p, 0);
        assert_eq!(p.grip_force_result(), Err(TestError::NoSamples("gripping")));
    }
}
