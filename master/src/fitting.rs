//! EMG fitting, sans-I/O: the guided calibration and the training exercise, driven by the
//! hand's EMG levels (0x2002) and time. `myohand fit` and the gateway's fitting page both
//! run them; neither computes a threshold of its own.
//!
//! The calibration follows clinical practice (`clinical-fitting.md`):
//! - in each arm position (two or three: hanging, bent, reaching), the patient rests (5 s:
//!   the noise floor), then gives three comfortable, repeatable contractions of each site
//!   (not maximal ones: they tire and do not repeat);
//! - the proposal holds in every position: each dead zone clears the highest resting level
//!   seen in any position by a margin, and each full scale is a share of the weakest
//!   position's working level, so that a comfortable contraction gives full speed anywhere;
//! - the figures show the variability of the contractions and the crosstalk between the
//!   sites (the other channel's level during a contraction), and flag what would make the
//!   hand unpredictable.
//!
//! Nothing here writes to the hand: the tools show the [`Proposal`] and write it only once
//! the prosthetist confirms it.

use serde::{Deserialize, Serialize};

use crate::od_client::{OdError, Sdo, Value};

/// One sample of the two channels (0x2002:1 and 2), envelope counts 0..1023.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Levels {
    pub close: u16,
    pub open: u16,
}

impl Levels {
    fn of(&self, site: Site) -> u16 {
        match site {
            Site::Close => self.close,
            Site::Open => self.open,
        }
    }
}

/// A muscle site (the channel it drives).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Site {
    Close,
    Open,
}

impl Site {
    pub const BOTH: [Site; 2] = [Site::Close, Site::Open];

    pub fn other(self) -> Site {
        match self {
            Site::Close => Site::Open,
            Site::Open => Site::Close,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Site::Close => "close",
            Site::Open => "open",
        }
    }
}

/// The arm positions clinics calibrate in (limb-position effect, Radmand et al. 2014).
pub const POSITIONS: [&str; 3] = ["arm hanging at the side", "elbow bent at 90 degrees", "arm reaching forward"];

/// The calibration's plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// The arm positions, in order (2 or 3 of [`POSITIONS`], or the clinic's own).
    pub positions: Vec<String>,
    pub rest_ms: u64,
    /// Contractions per site and position.
    pub reps: u8,
    pub contract_ms: u64,
    pub relax_ms: u64,
}

impl Protocol {
    /// The first `positions` (2 or 3) of [`POSITIONS`]: 5 s of rest, then 3 contractions of
    /// 2 s (2 s of relaxation after each) per site, in each.
    pub fn clinical(positions: usize) -> Result<Protocol, CalibrationError> {
        if !(2..=POSITIONS.len()).contains(&positions) {
            return Err(CalibrationError::Positions(positions));
        }
        Ok(Protocol {
            positions: POSITIONS[..positions].iter().map(|p| p.to_string()).collect(),
            rest_ms: 5000,
            reps: 3,
            contract_ms: 2000,
            relax_ms: 2000,
        })
    }

    /// The whole calibration's length.
    pub fn duration_ms(&self) -> u64 {
        self.positions.len() as u64 * (self.rest_ms + 2 * self.reps as u64 * (self.contract_ms + self.relax_ms))
    }
}

/// One step of the calibration: what the patient is asked to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Step {
    Rest { position: usize },
    Contract { position: usize, site: Site, rep: u8 },
    Relax { position: usize, site: Site, rep: u8 },
}

impl Step {
    pub fn position(&self) -> usize {
        match *self {
            Step::Rest { position } | Step::Contract { position, .. } | Step::Relax { position, .. } => position,
        }
    }

    /// The instruction to read out to the patient.
    pub fn instruction(&self, p: &Protocol) -> String {
        let pos = &p.positions[self.position()];
        match *self {
            Step::Rest { .. } => format!("{pos}: relax completely (measuring the noise floor)"),
            Step::Contract { site, rep, .. } => format!(
                "{pos}: {} the hand, comfortably and repeatably, and hold (contraction {rep} of {})",
                site.name(),
                p.reps
            ),
            Step::Relax { .. } => format!("{pos}: relax"),
        }
    }
}

/// Why a calibration gives no proposal.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibrate in 2 or 3 arm positions, not {0}")]
    Positions(usize),
    #[error("the calibration is not finished: {0} of its steps are left")]
    Unfinished(usize),
    #[error("no EMG levels arrived during \"{0}\": is the EMG PDO (TPDO4) on and the hand operational?")]
    NoSamples(String),
    #[error(
        "the {site} channel reads {level} counts, the front end's maximum, in \"{position}\": an electrode is \
         off the skin; seat it and calibrate again"
    )]
    Saturated { site: &'static str, position: String, level: u16 },
    #[error(
        "the {site} site's contractions ({working:.0} counts in \"{position}\") do not stand out from its rest \
         (a dead zone of {dead_zone}): move the electrode or choose another site"
    )]
    NoContraction { site: &'static str, position: String, working: f64, dead_zone: u16 },
}

/// The dead zones and full scales to write (0x2200:2-5), in counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Proposal {
    pub dead_zone_close: u16,
    pub dead_zone_open: u16,
    pub full_scale_close: u16,
    pub full_scale_open: u16,
}

impl Proposal {
    /// The four settings by their CLI names, with their values in counts.
    pub fn settings(&self) -> [(&'static str, u16); 4] {
        [
            ("emg.dead-zone.close", self.dead_zone_close),
            ("emg.dead-zone.open", self.dead_zone_open),
            ("emg.full-scale.close", self.full_scale_close),
            ("emg.full-scale.open", self.full_scale_open),
        ]
    }
}

/// The thresholds a hand has now (0x2200:2-5), counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Thresholds {
    pub dead_close: u16,
    pub full_close: u16,
    pub dead_open: u16,
    pub full_open: u16,
}

/// The four thresholds' CLI names, in the order a tool walks them (and [`Thresholds::get`]).
pub const THRESHOLDS: [&str; 4] =
    ["emg.dead-zone.close", "emg.full-scale.close", "emg.dead-zone.open", "emg.full-scale.open"];

fn threshold_entry(name: &str) -> myohand_od::EntryRef {
    myohand_od::by_name(name).expect("the thresholds are declared")
}

impl Thresholds {
    /// Reads them from the hand.
    pub fn read(sdo: &mut dyn Sdo) -> Result<Thresholds, OdError> {
        let mut v = [0u16; 4];
        for (slot, name) in v.iter_mut().zip(THRESHOLDS) {
            *slot = match sdo.read(&threshold_entry(name))? {
                Value::Int(x) => x as u16,
                Value::Text(t) => return Err(OdError::Text(t)),
            };
        }
        Ok(Thresholds { dead_close: v[0], full_close: v[1], dead_open: v[2], full_open: v[3] })
    }

    /// By index in [`THRESHOLDS`].
    pub fn get(&self, i: usize) -> u16 {
        [self.dead_close, self.full_close, self.dead_open, self.full_open][i]
    }

    /// The site's (dead zone, full scale).
    pub fn of(&self, site: Site) -> (u16, u16) {
        match site {
            Site::Close => (self.dead_close, self.full_close),
            Site::Open => (self.dead_open, self.full_open),
        }
    }
}

impl From<&Proposal> for Thresholds {
    fn from(p: &Proposal) -> Thresholds {
        Thresholds {
            dead_close: p.dead_zone_close,
            full_close: p.full_scale_close,
            dead_open: p.dead_zone_open,
            full_open: p.full_scale_open,
        }
    }
}

/// Why a proposal was not written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{name} = {value} counts: {source}; nothing was changed")]
    Refused { name: &'static str, value: u16, source: OdError },
    #[error("{name} = {value} counts: {source}; undoing failed too, check the thresholds")]
    NotUndone { name: &'static str, value: u16, source: OdError },
    #[error("the hand reads back {got:?}, not the proposal {want:?}")]
    ReadBack { got: Thresholds, want: Thresholds },
    #[error(transparent)]
    Od(#[from] OdError),
}

/// Writes a proposal (the hand unlocked with `key` first) in an order the hand accepts at
/// every step (a dead zone stays below its full scale: the hand refuses otherwise), all or
/// nothing: on a refusal what was written is put back; then reads all four back.
pub fn write_proposal(sdo: &mut dyn Sdo, key: u32, p: &Proposal) -> Result<Thresholds, WriteError> {
    sdo.unlock(key)?;
    let now = Thresholds::read(sdo)?;
    let mut order: Vec<(&'static str, u16)> = vec![];
    for (dead, full, new_dead, new_full, cur_full) in [
        (THRESHOLDS[0], THRESHOLDS[1], p.dead_zone_close, p.full_scale_close, now.full_close),
        (THRESHOLDS[2], THRESHOLDS[3], p.dead_zone_open, p.full_scale_open, now.full_open),
    ] {
        if new_dead < cur_full {
            order.extend([(dead, new_dead), (full, new_full)]);
        } else {
            order.extend([(full, new_full), (dead, new_dead)]);
        }
    }
    let old = |name: &str| now.get(THRESHOLDS.iter().position(|n| *n == name).expect("a threshold"));
    let mut done: Vec<&'static str> = vec![];
    for (name, value) in order {
        if let Err(source) = sdo.write(&threshold_entry(name), value as i64) {
            // Undo in reverse order: each step back is one the hand accepted before.
            let undone = done.iter().rev().all(|n| sdo.write(&threshold_entry(n), old(n) as i64).is_ok());
            return Err(if undone {
                WriteError::Refused { name, value, source }
            } else {
                WriteError::NotUndone { name, value, source }
            });
        }
        done.push(name);
    }
    let (got, want) = (Thresholds::read(sdo)?, Thresholds::from(p));
    if got != want {
        return Err(WriteError::ReadBack { got, want });
    }
    Ok(got)
}

/// One site's figures in one position.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PositionLevels {
    pub position: String,
    /// The highest resting level of each channel (counts).
    pub rest_max_close: u16,
    pub rest_max_open: u16,
    /// Each contraction's level (the mean of its plateau, counts), per site.
    pub working_close: Vec<f64>,
    pub working_open: Vec<f64>,
}

/// A site's figures over all positions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SiteFigures {
    pub rest_max: u16,
    /// The mean working level, and that of the weakest position.
    pub working_mean: f64,
    pub working_weakest: f64,
    /// The contractions' coefficient of variation (standard deviation / mean).
    pub variability: f64,
    /// The other channel's rise above its rest during this site's contractions, as a share
    /// of this site's rise, and its highest level then (counts).
    pub crosstalk: f64,
    pub other_channel_max: f64,
}

/// What a calibration measured, and what it proposes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    pub positions: Vec<PositionLevels>,
    pub close: SiteFigures,
    pub open: SiteFigures,
    pub proposal: Proposal,
    /// What would make the hand unpredictable, in words (empty: none).
    pub warnings: Vec<String>,
}

/// A dead zone clears the highest resting level by this share of it, and at least by
/// [`MIN_MARGIN`] counts.
pub const MARGIN_SHARE: f64 = 0.2;
pub const MIN_MARGIN: u16 = 10;
/// The full scale is this share of the weakest position's working level.
pub const FULL_SCALE_SHARE: f64 = 0.8;
/// Between a dead zone and its full scale at least this many counts (a usable span).
pub const MIN_SPAN: u16 = 50;
/// Contractions more variable than this are flagged (the patient needs practice).
pub const VARIABILITY_LIMIT: f64 = 0.2;
/// The front end's highest count: a channel there has lost its electrode.
pub const SATURATED: u16 = 1023;

/// The plateau of a contraction: its samples from 40 % to 90 % of the step (the reaction
/// time and the ramp before, the release after); a rest's: after its first 500 ms.
fn plateau(samples: &[(u64, Levels)], start_ms: u64, len_ms: u64) -> impl Iterator<Item = &Levels> {
    let (from, to) = (start_ms + len_ms * 4 / 10, start_ms + len_ms * 9 / 10);
    samples.iter().filter(move |(t, _)| (from..to).contains(t)).map(|(_, l)| l)
}

fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        0.0
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

fn variation(xs: &[f64]) -> f64 {
    let m = mean(xs);
    if xs.len() < 2 || m <= 0.0 {
        return 0.0;
    }
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
    var.sqrt() / m
}

/// The guided calibration: fed samples with their time, it walks its steps by time.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub protocol: Protocol,
    steps: Vec<(Step, u64)>,
    /// The current step, and when it began (its first sample).
    at: usize,
    began_ms: Option<u64>,
    /// Every step's samples, with their time since the step began.
    recorded: Vec<Vec<(u64, Levels)>>,
}

impl Calibration {
    pub fn new(protocol: Protocol) -> Calibration {
        let mut steps = vec![];
        for position in 0..protocol.positions.len() {
            steps.push((Step::Rest { position }, protocol.rest_ms));
            for site in Site::BOTH {
                for rep in 1..=protocol.reps {
                    steps.push((Step::Contract { position, site, rep }, protocol.contract_ms));
                    steps.push((Step::Relax { position, site, rep }, protocol.relax_ms));
                }
            }
        }
        let recorded = vec![vec![]; steps.len()];
        Calibration { protocol, steps, at: 0, began_ms: None, recorded }
    }

    /// The step the patient is at (none once finished).
    pub fn step(&self) -> Option<Step> {
        self.steps.get(self.at).map(|s| s.0)
    }

    /// Steps done and in all.
    pub fn progress(&self) -> (usize, usize) {
        (self.at, self.steps.len())
    }

    /// What is left of the current step at `now_ms`.
    pub fn remaining_ms(&self, now_ms: u64) -> u64 {
        let Some(&(_, len)) = self.steps.get(self.at) else { return 0 };
        self.began_ms.map_or(len, |b| (b + len).saturating_sub(now_ms))
    }

    pub fn is_done(&self) -> bool {
        self.at >= self.steps.len()
    }

    /// A sample at `now_ms` (a monotonic clock): recorded into the step it falls in; the
    /// steps advance by time.
    pub fn sample(&mut self, now_ms: u64, levels: Levels) {
        while let Some(&(_, len)) = self.steps.get(self.at) {
            let began = *self.began_ms.get_or_insert(now_ms);
            if now_ms < began + len {
                self.recorded[self.at].push((now_ms - began, levels));
                return;
            }
            self.at += 1;
            self.began_ms = Some(began + len);
        }
    }

    /// The figures and the proposal, once finished.
    pub fn figures(&self) -> Result<Figures, CalibrationError> {
        if !self.is_done() {
            return Err(CalibrationError::Unfinished(self.steps.len() - self.at));
        }
        let p = &self.protocol;
        let mut positions: Vec<PositionLevels> = p
            .positions
            .iter()
            .map(|name| PositionLevels {
                position: name.clone(),
                rest_max_close: 0,
                rest_max_open: 0,
                working_close: vec![],
                working_open: vec![],
            })
            .collect();
        // Per site: (the other channel's plateau mean, this one's) for every contraction.
        let mut cross: [Vec<(f64, f64)>; 2] = [vec![], vec![]];
        for ((step, len), samples) in self.steps.iter().zip(&self.recorded) {
            let name = &p.positions[step.position()];
            let pos = &mut positions[step.position()];
            match *step {
                Step::Rest { .. } => {
                    let settled: Vec<&Levels> = samples.iter().filter(|(t, _)| *t >= 500).map(|(_, l)| l).collect();
                    if settled.is_empty() {
                        return Err(CalibrationError::NoSamples(step.instruction(p)));
                    }
                    for site in Site::BOTH {
                        let max = settled.iter().map(|l| l.of(site)).max().unwrap_or(0);
                        if max >= SATURATED {
                            return Err(CalibrationError::Saturated {
                                site: site.name(),
                                position: name.clone(),
                                level: max,
                            });
                        }
                        match site {
                            Site::Close => pos.rest_max_close = max,
                            Site::Open => pos.rest_max_open = max,
                        }
                    }
                }
                Step::Contract { site, .. } => {
                    let plateau: Vec<&Levels> = plateau(samples, 0, *len).collect();
                    if plateau.is_empty() {
                        return Err(CalibrationError::NoSamples(step.instruction(p)));
                    }
                    let avg = |s: Site| plateau.iter().map(|l| l.of(s) as f64).sum::<f64>() / plateau.len() as f64;
                    let (this, other) = (avg(site), avg(site.other()));
                    match site {
                        Site::Close => pos.working_close.push(this),
                        Site::Open => pos.working_open.push(this),
                    }
                    cross[site as usize].push((other, this));
                }
                Step::Relax { .. } => {}
            }
        }
        let rest_max = |s: Site| {
            positions
                .iter()
                .map(|p| if s == Site::Close { p.rest_max_close } else { p.rest_max_open })
                .max()
                .unwrap_or(0)
        };
        let working = |pos: &PositionLevels, s: Site| -> Vec<f64> {
            if s == Site::Close {
                pos.working_close.clone()
            } else {
                pos.working_open.clone()
            }
        };
        let dead_zone = |s: Site| {
            let r = rest_max(s);
            let margin = ((r as f64 * MARGIN_SHARE).round() as u16).max(MIN_MARGIN);
            r.saturating_add(margin).min(SATURATED - MIN_SPAN)
        };
        let mut figures = [None, None];
        let mut full_scale = [0u16; 2];
        let mut warnings = vec![];
        for site in Site::BOTH {
            let dz = dead_zone(site);
            let (weakest_pos, weakest) = positions
                .iter()
                .map(|pos| (pos, mean(&working(pos, site))))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("a protocol has positions");
            if weakest < (dz + MIN_SPAN) as f64 / FULL_SCALE_SHARE {
                return Err(CalibrationError::NoContraction {
                    site: site.name(),
                    position: weakest_pos.position.clone(),
                    working: weakest,
                    dead_zone: dz,
                });
            }
            let all: Vec<f64> = positions.iter().flat_map(|pos| working(pos, site)).collect();
            full_scale[site as usize] = ((weakest * FULL_SCALE_SHARE).round() as u16).clamp(dz + MIN_SPAN, SATURATED);
            let other_rest = rest_max(site.other()) as f64;
            let this_rest = rest_max(site) as f64;
            let pairs = &cross[site as usize];
            let crosstalk = mean(
                &pairs
                    .iter()
                    .map(|(o, t)| ((o - other_rest).max(0.0) / (t - this_rest).max(1.0)).min(1.0))
                    .collect::<Vec<_>>(),
            );
            let other_max = pairs.iter().map(|(o, _)| *o).fold(0.0, f64::max);
            let variability = variation(&all);
            if variability > VARIABILITY_LIMIT {
                warnings.push(format!(
                    "the {} contractions vary by {:.0} % (more than {:.0} %): practise graded, repeatable \
                     contractions before relying on proportional speed",
                    site.name(),
                    variability * 100.0,
                    VARIABILITY_LIMIT * 100.0
                ));
            }
            figures[site as usize] = Some(SiteFigures {
                rest_max: rest_max(site),
                working_mean: mean(&all),
                working_weakest: weakest,
                variability,
                crosstalk,
                other_channel_max: other_max,
            });
        }
        let proposal = Proposal {
            dead_zone_close: dead_zone(Site::Close),
            dead_zone_open: dead_zone(Site::Open),
            full_scale_close: full_scale[0],
            full_scale_open: full_scale[1],
        };
        for site in Site::BOTH {
            let f = figures[site as usize].expect("both sites measured");
            let other_dz = dead_zone(site.other());
            if f.other_channel_max > other_dz as f64 {
                warnings.push(format!(
                    "crosstalk: contracting the {} site raises the {} channel to {:.0} counts, above its dead zone \
                     ({other_dz}): the hand may hesitate; move the electrodes apart or raise that dead zone",
                    site.name(),
                    site.other().name(),
                    f.other_channel_max
                ));
            }
        }
        Ok(Figures {
            positions,
            close: figures[0].expect("measured"),
            open: figures[1].expect("measured"),
            proposal,
            warnings,
        })
    }
}

/// The training exercise: hold one site's level inside a target band; the score is the
/// share of the time spent in it, after the first second (reaching it is not holding it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Training {
    pub site: Site,
    /// The band, in counts.
    pub low: u16,
    pub high: u16,
    pub duration_ms: u64,
    began_ms: Option<u64>,
    inside: u64,
    counted: u64,
}

/// A training run's outcome.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    pub site: Site,
    pub low: u16,
    pub high: u16,
    /// The share of the samples (after the first second) inside the band, per cent.
    pub percent: f64,
    pub samples: u64,
}

impl Training {
    /// A band around `target` (a share of the span from dead zone to full scale, 0..1), of
    /// +/- `tolerance` of that span, for `duration_ms`.
    pub fn new(site: Site, dead_zone: u16, full_scale: u16, target: f64, tolerance: f64, duration_ms: u64) -> Training {
        let span = full_scale.saturating_sub(dead_zone) as f64;
        let at = |share: f64| (dead_zone as f64 + share.clamp(0.0, 1.0) * span).round() as u16;
        Training {
            site,
            low: at(target - tolerance),
            high: at(target + tolerance),
            duration_ms,
            began_ms: None,
            inside: 0,
            counted: 0,
        }
    }

    /// A sample at `now_ms`; whether the exercise goes on.
    pub fn sample(&mut self, now_ms: u64, levels: Levels) -> bool {
        let began = *self.began_ms.get_or_insert(now_ms);
        let t = now_ms - began;
        if t >= self.duration_ms {
            return false;
        }
        if t >= 1000 {
            self.counted += 1;
            let l = levels.of(self.site);
            self.inside += (self.low..=self.high).contains(&l) as u64;
        }
        true
    }

    pub fn remaining_ms(&self, now_ms: u64) -> u64 {
        self.began_ms.map_or(self.duration_ms, |b| (b + self.duration_ms).saturating_sub(now_ms))
    }

    pub fn score(&self) -> Score {
        let percent = if self.counted == 0 { 0.0 } else { 100.0 * self.inside as f64 / self.counted as f64 };
        Score { site: self.site, low: self.low, high: self.high, percent, samples: self.counted }
    }
}

/// The fitting as the patient's profile keeps it: when, what was measured, what was
/// written, and the training scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The date of the calibration (UTC, YYYY-MM-DD).
    pub date: String,
    pub figures: Figures,
    /// Whether the proposal was written to the hand (confirmed).
    pub written: bool,
    #[serde(default)]
    pub training: Vec<Score>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A patient for the tests: resting at `rest`, contracting to `work` (per site), with
    /// `cross` of the other site's contraction on each channel; a sample every 10 ms.
    fn run(c: &mut Calibration, rest: (u16, u16), work: impl Fn(usize, Site, u8) -> f64, cross: f64) {
        let mut t = 0;
        while !c.is_done() {
            let step = c.step().unwrap();
            let (close, open) = match step {
                Step::Contract { position, site: Site::Close, rep } => {
                    let w = work(position, Site::Close, rep);
                    (w, rest.1 as f64 + cross * (w - rest.0 as f64))
                }
                Step::Contract { position, site: Site::Open, rep } => {
                    let w = work(position, Site::Open, rep);
                    (rest.0 as f64 + cross * (w - rest.1 as f64), w)
                }
                _ => (rest.0 as f64, rest.1 as f64),
            };
            c.sample(t, Levels { close: close as u16, open: open as u16 });
            t += 10;
        }
    }

    fn three() -> Calibration {
        Calibration::new(Protocol::clinical(3).unwrap())
    }

    #[test]
    fn the_steps_go_rest_then_three_contractions_per_site_in_each_position() {
        let c = three();
        assert_eq!(c.progress(), (0, 3 * (1 + 2 * 3 * 2)));
        assert_eq!(c.protocol.duration_ms(), 3 * (5000 + 6 * 4000));
        assert_eq!(c.step(), Some(Step::Rest { position: 0 }));
        let mut c = c;
        c.sample(1000, Levels::default());
        assert_eq!(c.remaining_ms(1000), 5000);
        c.sample(6000, Levels::default());
        assert_eq!(c.step(), Some(Step::Contract { position: 0, site: Site::Close, rep: 1 }));
        c.sample(8000, Levels::default());
        assert_eq!(c.step(), Some(Step::Relax { position: 0, site: Site::Close, rep: 1 }));
        // A long gap (a stalled link) skips the steps it spans.
        c.sample(8000 + 2000 + 2 * 4000, Levels::default());
        assert_eq!(c.step(), Some(Step::Contract { position: 0, site: Site::Open, rep: 1 }));
        assert!(matches!(c.figures(), Err(CalibrationError::Unfinished(_))));
        assert!(Step::Contract { position: 1, site: Site::Open, rep: 2 }
            .instruction(&c.protocol)
            .contains("elbow bent"));
    }

    #[test]
    fn the_proposal_clears_the_highest_rest_and_scales_to_the_weakest_position() {
        let mut c = three();
        // Close works at 600 counts but only 500 reaching forward; open at 400.
        run(
            &mut c,
            (30, 20),
            |pos, s, _| {
                if s == Site::Close {
                    if pos == 2 {
                        500.0
                    } else {
                        600.0
                    }
                } else {
                    400.0
                }
            },
            0.0,
        );
        let f = c.figures().unwrap();
        // Dead zones: the highest rest + 20 %, at least 10 counts (30 -> 40, 20 -> 30).
        // Full scales: 80 % of the weakest position (500 -> 400; 400 -> 320).
        assert_eq!(
            f.proposal,
            Proposal { dead_zone_close: 40, dead_zone_open: 30, full_scale_close: 400, full_scale_open: 320 }
        );
        assert_eq!(f.close.working_weakest, 500.0);
        assert!((f.close.working_mean - (600.0 * 6.0 + 500.0 * 3.0) / 9.0).abs() < 1e-9);
        assert_eq!(f.positions[2].working_close, vec![500.0; 3]);
        assert!(f.warnings.is_empty(), "{:?}", f.warnings);
        assert_eq!(f.close.crosstalk, 0.0);
    }

    #[test]
    fn a_higher_rest_in_one_position_raises_the_dead_zone() {
        let mut c = three();
        let mut t = 0;
        while !c.is_done() {
            let step = c.step().unwrap();
            // Bent elbow: the socket presses the close electrode, its rest rises to 90.
            let rest_close = if step.position() == 1 { 90 } else { 30 };
            let l = match step {
                Step::Contract { site: Site::Close, .. } => Levels { close: 600, open: 20 },
                Step::Contract { site: Site::Open, .. } => Levels { close: rest_close, open: 400 },
                _ => Levels { close: rest_close, open: 20 },
            };
            c.sample(t, l);
            t += 10;
        }
        assert_eq!(c.figures().unwrap().proposal.dead_zone_close, 108, "90 + 20 %");
    }

    #[test]
    fn crosstalk_and_variable_contractions_are_flagged() {
        let mut c = three();
        // 50 % of each contraction on the other channel; close varies 300..700 by repetition.
        run(&mut c, (30, 20), |_, s, rep| if s == Site::Close { 300.0 + 200.0 * (rep - 1) as f64 } else { 400.0 }, 0.5);
        let f = c.figures().unwrap();
        assert!((f.open.crosstalk - 0.5).abs() < 0.02, "{}", f.open.crosstalk);
        assert!(f.close.variability > 0.3, "{}", f.close.variability);
        let text = f.warnings.join("\n");
        assert!(text.contains("the close contractions vary by"), "{text}");
        assert!(text.contains("crosstalk: contracting the close site raises the open channel"), "{text}");
        assert!(text.contains("crosstalk: contracting the open site raises the close channel"), "{text}");
    }

    #[test]
    fn a_site_that_does_not_contract_or_a_lifted_electrode_gives_no_proposal() {
        let mut c = three();
        run(&mut c, (30, 20), |_, s, _| if s == Site::Close { 600.0 } else { 60.0 }, 0.0);
        match c.figures() {
            Err(e @ CalibrationError::NoContraction { site: "open", .. }) => {
                assert!(e.to_string().contains("do not stand out from its rest"), "{e}")
            }
            other => panic!("{other:?}"),
        }
        let mut c = three();
        run(&mut c, (30, 1023), |_, _, _| 600.0, 0.0);
        assert!(matches!(c.figures(), Err(CalibrationError::Saturated { site: "open", .. })));
        let mut c = three();
        c.sample(0, Levels::default());
        c.sample(c.protocol.duration_ms() + 1, Levels::default());
        assert!(matches!(c.figures(), Err(CalibrationError::NoSamples(_))), "{:?}", c.figures());
        assert_eq!(Protocol::clinical(4), Err(CalibrationError::Positions(4)));
        assert_eq!(Protocol::clinical(1), Err(CalibrationError::Positions(1)));
    }

    #[test]
    fn training_scores_the_time_held_inside_the_band_after_the_first_second() {
        // Dead zone 100, full scale 500: a target of 50 % +/- 10 % is 260..340 counts.
        let mut tr = Training::new(Site::Open, 100, 500, 0.5, 0.1, 5000);
        assert_eq!((tr.low, tr.high), (260, 340));
        let mut t = 0;
        while tr.sample(t, Levels { close: 0, open: if t < 3000 { 300 } else { 400 } }) {
            t += 10;
        }
        // Counted from 1 s to 5 s; inside from 1 s to 3 s: half.
        let s = tr.score();
        assert_eq!(s.samples, 400);
        assert!((s.percent - 50.0).abs() < 0.5, "{}", s.percent);
    }

    proptest::proptest! {
        /// Whatever the patient's levels, a proposal clears every resting sample of every
        /// position, leaves a usable span, is reachable by the weakest position's
        /// contractions, and lies in the dictionary's ranges.
        #[test]
        fn a_proposal_clears_every_rest_and_is_reachable(
            rest in (0u16..300, 0u16..300),
            noise in 0u16..40,
            work in (400u16..1000, 400u16..1000),
            positions in 2usize..=3,
            seed in 0u64..1000,
        ) {
            let mut c = Calibration::new(Protocol::clinical(positions).unwrap());
            let mut rng = seed;
            let mut jitter = |amp: u16| {
                rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((rng >> 33) % (amp as u64 + 1)) as u16
            };
            let (mut rest_seen, mut t) = ((0u16, 0u16), 0u64);
            while !c.is_done() {
                let step = c.step().unwrap();
                let l = match step {
                    Step::Contract { site: Site::Close, .. } => Levels { close: work.0 - jitter(noise), open: rest.1 + jitter(noise) },
                    Step::Contract { site: Site::Open, .. } => Levels { close: rest.0 + jitter(noise), open: work.1 - jitter(noise) },
                    _ => Levels { close: rest.0 + jitter(noise), open: rest.1 + jitter(noise) },
                };
                if matches!(step, Step::Rest { .. }) {
                    rest_seen = (rest_seen.0.max(l.close), rest_seen.1.max(l.open));
                }
                c.sample(t, l);
                t += 10;
            }
            match c.figures() {
                Ok(f) => {
                    let p = f.proposal;
                    proptest::prop_assert!(p.dead_zone_close > rest_seen.0 && p.dead_zone_open > rest_seen.1, "{p:?} {rest_seen:?}");
                    proptest::prop_assert!(p.full_scale_close >= p.dead_zone_close + MIN_SPAN);
                    proptest::prop_assert!(p.full_scale_open >= p.dead_zone_open + MIN_SPAN);
                    proptest::prop_assert!((p.full_scale_close as f64) <= f.close.working_weakest);
                    proptest::prop_assert!((p.full_scale_open as f64) <= f.open.working_weakest);
                    for (name, v) in p.settings() {
                        let e = myohand_od::by_name(name).unwrap();
                        proptest::prop_assert!(e.sub.min.is_none_or(|m| v as i64 >= m) && e.sub.max.is_none_or(|m| v as i64 <= m), "{name} {v}");
                    }
                }
                // Refused only when a site's contraction does not clear its dead zone by the span.
                Err(CalibrationError::NoContraction { working, dead_zone, .. }) => {
                    proptest::prop_assert!(working < (dead_zone + MIN_SPAN) as f64 / FULL_SCALE_SHARE);
                }
                Err(e) => proptest::prop_assert!(false, "{e}"),
            }
        }
    }
}
