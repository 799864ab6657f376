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

/// One site's properties.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Site {
    /// The envelope at rest (counts): the noise floor a dead zone must clear.
    pub rest_counts: f64,
    /// The envelope at a maximal contraction, fatigue aside (counts).
    pub mvc_counts: f64,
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
}
