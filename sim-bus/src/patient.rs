//! The simulated patient (issue 16, item 3): two muscle sites whose surface EMG the hand's
//! front end reads as envelope counts (0..1023), so that a whole fitting can be done and
//! tested without a patient.
//!
//! Each site has an activation, a fraction of its maximal voluntary contraction (MVC), that
//! follows its target over a ramp; the envelope is the resting noise floor, plus the
//! activation times the site's MVC level, plus the other site's crosstalk, plus noise in
//! proportion to the signal (EMG's amplitude noise grows with effort). Fatigue lowers what a
//! sustained contraction gives, and recovers at rest. An electrode off the skin (lift-off)
//! saturates its channel, as a front end does with its input open.

use std::sync::{Arc, Mutex};

/// What the patient is asked to do: contract the sites to these fractions of their maximal
/// contraction (0 to 1), reached linearly over `ramp_ms` (0: at once). The one form a
/// scenario's `emg` step, `myohand-sim --emg`, the gateway's sim-only endpoint and a tool's
/// simulated patient all take.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Effort {
    pub close: f64,
    pub open: f64,
    #[serde(default)]
    pub ramp_ms: u64,
}

/// An effort out of its range.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EffortError {
    #[error("emg close and open are fractions of a maximal contraction, 0 to 1 (not {0})")]
    Fraction(f64),
    #[error("an emg ramp of {0} ms is longer than a minute")]
    Ramp(u64),
}

impl Effort {
    pub const REST: Effort = Effort { close: 0.0, open: 0.0, ramp_ms: 0 };

    /// The effort if it is one a patient can give.
    pub fn check(self) -> Result<Effort, EffortError> {
        if let Some(x) = [self.close, self.open].into_iter().find(|x| !(0.0..=1.0).contains(x)) {
            return Err(EffortError::Fraction(x));
        }
        if self.ramp_ms > 60_000 {
            return Err(EffortError::Ramp(self.ramp_ms));
        }
        Ok(self)
    }

    /// Parses `CLOSE,OPEN[,RAMP_MS]` (the command line's form, e.g. `0.6,0,200`).
    pub fn parse(text: &str) -> Result<Effort, String> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        let frac = |s: &str| {
            s.parse::<f64>().map_err(|_| format!("\"{s}\" is not a number (CLOSE,OPEN[,RAMP_MS], e.g. 0.6,0,200)"))
        };
        let e = match parts.as_slice() {
            [c, o] => Effort { close: frac(c)?, open: frac(o)?, ramp_ms: 0 },
            [c, o, r] => Effort {
                close: frac(c)?,
                open: frac(o)?,
                ramp_ms: r.trim_end_matches("ms").parse().map_err(|_| format!("\"{r}\" is not a ramp in ms"))?,
            },
            _ => return Err(format!("\"{text}\": give CLOSE,OPEN[,RAMP_MS], e.g. 0.6,0,200")),
        };
        e.check().map_err(|e| e.to_string())
    }
}

/// A line of `myohand-sim --emg-stdin`: an effort (`0.6,0,200`), `rest`, or electrodes off
/// the skin (`lift-off close`, `lift-off open`, `lift-off both`, `lift-off none`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    Contract(Effort),
    LiftOff { close: bool, open: bool },
}

impl Command {
    pub fn parse(line: &str) -> Result<Command, String> {
        let line = line.trim();
        if line == "rest" {
            return Ok(Command::Contract(Effort::REST));
        }
        if let Some(which) = line.strip_prefix("lift-off") {
            return match which.trim() {
                "close" => Ok(Command::LiftOff { close: true, open: false }),
                "open" => Ok(Command::LiftOff { close: false, open: true }),
                "both" => Ok(Command::LiftOff { close: true, open: true }),
                "none" => Ok(Command::LiftOff { close: false, open: false }),
                other => Err(format!("lift-off \"{other}\": close, open, both or none")),
            };
        }
        Effort::parse(line).map(Command::Contract)
    }
}

/// The patient as seen from another thread: efforts and lift-offs to apply at the
/// simulation's next step, and what the patient did at its last one. Cheap to clone (one
/// shared state); the simulation applies it, the gateway's endpoint or a tool drives it.
#[derive(Clone, Debug, Default)]
pub struct Remote(Arc<Mutex<RemoteState>>);

#[derive(Clone, Copy, Debug, Default)]
struct RemoteState {
    effort: Option<Effort>,
    lift_off: Option<(bool, bool)>,
    /// An object put between the fingers, or taken away (size mm, stiffness N/mm).
    object: Option<Option<(f64, f64)>>,
    now: Observed,
}

/// What the patient does now.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Observed {
    /// The sites' activations (fractions of MVC, fatigue aside).
    pub close: f64,
    pub open: f64,
    /// The electrodes off the skin.
    pub close_lifted_off: bool,
    pub open_lifted_off: bool,
    /// The sites' properties (what a level in counts asks of them: [`Site::share_for`]).
    pub close_site: Site,
    pub open_site: Site,
}

impl Remote {
    fn state(&self) -> std::sync::MutexGuard<'_, RemoteState> {
        // A panic elsewhere while holding the lock leaves plain data: go on with it.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Asks for an effort (checked).
    pub fn contract(&self, e: Effort) -> Result<(), EffortError> {
        self.state().effort = Some(e.check()?);
        Ok(())
    }

    /// Takes an electrode off the skin, or puts it back.
    pub fn lift_off(&self, close: bool, open: bool) {
        self.state().lift_off = Some((close, open));
    }

    /// The prosthetist holds a soft object between the fingers (a force gauge: its size, mm,
    /// and stiffness, N/mm), or takes it away (none).
    pub fn hold_object(&self, object: Option<(f64, f64)>) {
        self.state().object = Some(object);
    }

    /// The simulation's side: the object change asked since the last call, if any.
    pub fn take_object(&self) -> Option<Option<(f64, f64)>> {
        self.state().object.take()
    }

    /// Carries out a command.
    pub fn send(&self, c: Command) -> Result<(), EffortError> {
        match c {
            Command::Contract(e) => self.contract(e),
            Command::LiftOff { close, open } => {
                self.lift_off(close, open);
                Ok(())
            }
        }
    }

    /// What the patient did at the simulation's last step.
    pub fn observed(&self) -> Observed {
        self.state().now
    }

    /// The simulation's side: applies what was asked to `patient` and records what it does.
    pub fn apply(&self, patient: &mut Patient) {
        let mut s = self.state();
        if let Some(e) = s.effort.take() {
            patient.contract(e.close, e.open, e.ramp_ms);
        }
        if let Some((c, o)) = s.lift_off.take() {
            patient.lift_off(c, o);
        }
        let (close, open) = patient.activation();
        s.now = Observed {
            close,
            open,
            close_lifted_off: patient.close.lifted_off,
            open_lifted_off: patient.open.lifted_off,
            close_site: patient.p.close,
            open_site: patient.p.open,
        };
    }
}

/// One site's properties.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Site {
    /// The envelope at rest (counts): the noise floor a dead zone must clear.
    pub rest_counts: f64,
    /// The envelope at a maximal contraction, fatigue aside (counts).
    pub mvc_counts: f64,
}

impl Site {
    /// The share of a maximal contraction that gives `counts` (fatigue and crosstalk aside),
    /// 0 to 1.
    pub fn share_for(&self, counts: f64) -> f64 {
        ((counts - self.rest_counts) / self.mvc_counts.max(1.0)).clamp(0.0, 1.0)
    }
}

/// The patient's properties.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatientParams {
    pub close: Site,
    pub open: Site,
    /// The share of each site's signal the other electrode picks up.
    pub crosstalk: f64,
    /// Noise, as a share of the signal (and of the floor at rest).
    pub noise: f64,
    /// How fast a contraction tires the muscle (per second at full activation) and how fast
    /// it recovers at rest (per second).
    pub fatigue_per_s: f64,
    pub recovery_per_s: f64,
}

impl Default for PatientParams {
    /// A typical transradial user: a floor near 25 counts, contractions to 700-800 counts,
    /// 8 % crosstalk, 5 % noise, 1 % of strength lost a second of maximal effort.
    fn default() -> Self {
        PatientParams {
            close: Site { rest_counts: 25.0, mvc_counts: 800.0 },
            open: Site { rest_counts: 20.0, mvc_counts: 700.0 },
            crosstalk: 0.08,
            noise: 0.05,
            fatigue_per_s: 0.01,
            recovery_per_s: 0.02,
        }
    }
}

/// One muscle's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Muscle {
    activation: f64,
    target: f64,
    /// The change per second towards the target (0: at once).
    rate_per_s: f64,
    /// What fatigue leaves of the muscle's strength (1: rested).
    strength: f64,
    lifted_off: bool,
}

impl Muscle {
    fn rested() -> Muscle {
        Muscle { strength: 1.0, ..Muscle::default() }
    }

    fn step(&mut self, dt_s: f64, p: &PatientParams) {
        let gap = self.target - self.activation;
        let step = if self.rate_per_s > 0.0 { self.rate_per_s * dt_s } else { f64::INFINITY };
        self.activation += gap.clamp(-step, step);
        self.strength = (self.strength - p.fatigue_per_s * self.activation * dt_s
            + p.recovery_per_s * (1.0 - self.activation) * dt_s)
            .clamp(0.2, 1.0);
    }
}

/// The patient: the two sites' muscles, and a seeded noise source (reproducible runs).
#[derive(Clone, Debug)]
pub struct Patient {
    pub p: PatientParams,
    close: Muscle,
    open: Muscle,
    rng: fastrand::Rng,
}

impl Patient {
    pub fn new(p: PatientParams, seed: u64) -> Patient {
        Patient { p, close: Muscle::rested(), open: Muscle::rested(), rng: fastrand::Rng::with_seed(seed) }
    }

    /// Contract the sites to these fractions of MVC (0..1), reached linearly over `ramp_ms`
    /// (0: at once).
    pub fn contract(&mut self, close: f64, open: f64, ramp_ms: u64) {
        for (m, target) in [(&mut self.close, close), (&mut self.open, open)] {
            let target = target.clamp(0.0, 1.0);
            let gap = (target - m.activation).abs();
            m.rate_per_s = if ramp_ms == 0 { 0.0 } else { gap / (ramp_ms as f64 / 1000.0) };
            m.target = target;
        }
    }

    /// An electrode off the skin, or back on.
    pub fn lift_off(&mut self, close: bool, open: bool) {
        self.close.lifted_off = close;
        self.open.lifted_off = open;
    }

    /// Advances the muscles by `dt_s`.
    pub fn step(&mut self, dt_s: f64) {
        let p = self.p;
        self.close.step(dt_s, &p);
        self.open.step(dt_s, &p);
    }

    /// The activations now (fractions of MVC, fatigue aside).
    pub fn activation(&self) -> (f64, f64) {
        (self.close.activation, self.open.activation)
    }

    /// The envelopes the front end reads now (close, open), counts.
    pub fn envelopes(&mut self) -> (u16, u16) {
        let signal = |m: &Muscle, s: &Site| m.activation * m.strength * s.mvc_counts;
        let (c, o) = (signal(&self.close, &self.p.close), signal(&self.open, &self.p.open));
        let close = self.p.close.rest_counts + c + self.p.crosstalk * o;
        let open = self.p.open.rest_counts + o + self.p.crosstalk * c;
        let noisy = |x: f64, rng: &mut fastrand::Rng, noise: f64| x * (1.0 + noise * (2.0 * rng.f64() - 1.0));
        let close = noisy(close, &mut self.rng, self.p.noise);
        let open = noisy(open, &mut self.rng, self.p.noise);
        let counts = |x: f64, off: bool| if off { 1023 } else { x.round().clamp(0.0, 1023.0) as u16 };
        (counts(close, self.close.lifted_off), counts(open, self.open.lifted_off))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> PatientParams {
        PatientParams { noise: 0.0, fatigue_per_s: 0.0, recovery_per_s: 0.0, ..PatientParams::default() }
    }

    fn run(p: &mut Patient, ms: u64) {
        for _ in 0..ms {
            p.step(0.001);
        }
    }

    #[test]
    fn at_rest_each_channel_reads_its_noise_floor() {
        let mut p = Patient::new(PatientParams::default(), 1);
        for _ in 0..1000 {
            let (c, o) = p.envelopes();
            assert!((23..=27).contains(&c) && (19..=21).contains(&o), "{c} {o}");
        }
    }

    #[test]
    fn a_contraction_ramps_to_its_level_with_the_other_sites_crosstalk() {
        let mut p = Patient::new(quiet(), 1);
        p.contract(0.6, 0.0, 200);
        run(&mut p, 100);
        let half = p.activation().0;
        assert!((half - 0.3).abs() < 0.01, "half way up the 200 ms ramp: {half}");
        run(&mut p, 150);
        // Close: 25 + 0.6 x 800 = 505; open: 20 + 8 % of 480 = 58.4.
        assert_eq!(p.envelopes(), (505, 58));
        p.contract(0.0, 0.0, 0);
        run(&mut p, 1);
        assert_eq!(p.envelopes(), (25, 20), "a release at once");
    }

    #[test]
    fn a_sustained_contraction_tires_and_rest_restores_it() {
        let mut p = Patient::new(PatientParams { noise: 0.0, ..PatientParams::default() }, 1);
        p.contract(1.0, 0.0, 0);
        run(&mut p, 1);
        let fresh = p.envelopes().0;
        run(&mut p, 20_000);
        let tired = p.envelopes().0;
        // 20 s at full effort, 1 % a second: about 18 % weaker.
        assert!(tired < fresh && (tired as f64) < 0.85 * fresh as f64, "{fresh} -> {tired}");
        p.contract(0.0, 0.0, 0);
        run(&mut p, 20_000);
        p.contract(1.0, 0.0, 0);
        run(&mut p, 1);
        assert!(p.envelopes().0 >= fresh - 2, "rested again");
    }

    #[test]
    fn an_electrode_off_the_skin_saturates_its_channel() {
        let mut p = Patient::new(quiet(), 1);
        p.lift_off(false, true);
        assert_eq!(p.envelopes(), (25, 1023));
        p.lift_off(false, false);
        assert_eq!(p.envelopes(), (25, 20));
    }

    #[test]
    fn noise_is_reproducible_for_a_seed() {
        let mut a = Patient::new(PatientParams::default(), 7);
        let mut b = Patient::new(PatientParams::default(), 7);
        a.contract(0.5, 0.2, 0);
        b.contract(0.5, 0.2, 0);
        run(&mut a, 1);
        run(&mut b, 1);
        let xs: Vec<_> = (0..50).map(|_| a.envelopes()).collect();
        let ys: Vec<_> = (0..50).map(|_| b.envelopes()).collect();
        assert_eq!(xs, ys);
        assert!(xs.windows(2).any(|w| w[0] != w[1]), "and it is noise");
    }

    #[test]
    fn efforts_out_of_range_are_refused_with_the_range() {
        assert_eq!(Effort::parse("0.6,0,200"), Ok(Effort { close: 0.6, open: 0.0, ramp_ms: 200 }));
        assert_eq!(Effort::parse(" 0 , 1 "), Ok(Effort { close: 0.0, open: 1.0, ramp_ms: 0 }));
        assert_eq!(Effort::parse("0.6,0,200ms"), Ok(Effort { close: 0.6, open: 0.0, ramp_ms: 200 }));
        for bad in ["1.2,0", "-0.1,0", "NaN,0", "0.5", "0.5,0,1,2", "x,0", "0,0,-5", "0,0,61000"] {
            assert!(Effort::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(Effort { close: 0.5, open: 2.0, ramp_ms: 0 }.check(), Err(EffortError::Fraction(2.0)));
        assert_eq!(Command::parse("rest"), Ok(Command::Contract(Effort::REST)));
        assert_eq!(Command::parse("lift-off open"), Ok(Command::LiftOff { close: false, open: true }));
        assert_eq!(Command::parse("lift-off none"), Ok(Command::LiftOff { close: false, open: false }));
        assert!(Command::parse("lift-off elbow").is_err());
        assert!(Command::parse("squeeze").is_err());
    }

    #[test]
    fn a_remote_applies_what_it_was_asked_once_and_reports_the_patient() {
        let remote = Remote::default();
        let mut p = Patient::new(quiet(), 1);
        assert!(remote.contract(Effort { close: 1.5, open: 0.0, ramp_ms: 0 }).is_err());
        remote.apply(&mut p);
        assert_eq!(p.activation(), (0.0, 0.0), "a refused effort changes nothing");
        remote.contract(Effort { close: 0.4, open: 0.1, ramp_ms: 0 }).unwrap();
        remote.lift_off(false, true);
        remote.apply(&mut p);
        p.step(0.001);
        remote.apply(&mut p);
        let seen = remote.observed();
        assert_eq!((seen.close, seen.open, seen.open_lifted_off), (0.4, 0.1, true));
        p.contract(0.0, 0.0, 0);
        p.step(0.001);
        remote.apply(&mut p);
        assert_eq!(p.activation(), (0.0, 0.0), "an effort is applied once, not at every step");
    }
}
