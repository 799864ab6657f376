//! `myohand fit`: the EMG fitting in a terminal (issue 16, item 4).
//!
//! - Both channels live on the front end's scale (0..1023 counts), each with its dead-zone
//!   (`|`) and full-scale (`!`) marks, the command they give and the flags (0x2002).
//! - Keys move the thresholds (Tab or 1-4 picks one, Up/Down 5 counts, PgUp/PgDn 25); each
//!   change is written at once and shown with its unit and limits; the hand's refusal (a
//!   dead zone at or above its full scale) is shown in words.
//! - `c`: the guided calibration ([`myohand_master::fitting::Calibration`]): the instruction,
//!   a countdown, then the figures and the proposal, written only on `y`.
//! - `t`: the training view: hold a site's level inside a target band; the score.
//! - `--profile FILE`: the hand's profile with the fitting record saved there.
//!
//! The levels come from TPDO4 (switched on here through its COB-ID, 0x1803:1, and off again
//! at the end: CiA 301 PDO configuration, nothing private) on a bus, and by SDO reads of
//! 0x2002 through a gateway. In a pipe, a line per sample, and `--calibrate` / `--train`
//! run without keys (`--yes` writes the proposal). With `--sim` the simulated patient does
//! what each step asks (and the bent elbow presses its close electrode, raising that rest).

use std::collections::VecDeque;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context};
use myohand_master::fitting::{
    Calibration, CalibrationError, Figures, Levels, Proposal, Protocol, Record, Score, Site, Step, Thresholds,
    Training, THRESHOLDS,
};
use myohand_od::pdo::{tpdo_cob_id, HandEmg};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Gauge, Paragraph, Sparkline, Wrap};
use ratatui::Frame;

use crate::client::{Client, Sdo, Value};

/// What `myohand fit` was asked.
#[derive(Clone, Debug)]
pub struct Options {
    /// Run the calibration at once (in a pipe: without keys).
    pub calibrate: bool,
    /// Run the training on this site at once.
    pub train: Option<Site>,
    pub positions: usize,
    pub rest_ms: u64,
    pub contract_ms: u64,
    /// The training's target (a share of the span from dead zone to full scale) and length.
    pub target: f64,
    pub train_ms: u64,
    /// Write the proposal without asking (a pipe cannot be asked).
    pub yes: bool,
    pub profile: Option<PathBuf>,
    /// Where the access key comes from (the thresholds are protected).
    pub key_file: Option<PathBuf>,
    /// The live view's length in a pipe (a terminal: until `q`).
    pub duration_ms: u64,
    pub json: bool,
}

/// No EMG sample for this long: the stream is broken (said, and in a pipe the end).
const SILENCE_US: u64 = 2_000_000;
/// The samples of history shown.
const HISTORY: usize = 200;
/// The simulated patient's comfortable contraction (a share of a maximal one).
const COMFORTABLE: f64 = 0.5;

/// The access key, when this run may write: taken before the full screen starts (a prompt
/// cannot share the terminal with it).
fn key_for_writes(o: &Options, tty: bool) -> anyhow::Result<Option<u32>> {
    if tty || (o.calibrate && o.yes) {
        return crate::commands::access_key(o.key_file.as_deref()).map(Some);
    }
    Ok(None)
}

fn need_key(key: Option<u32>) -> anyhow::Result<u32> {
    key.ok_or_else(|| anyhow!("writing the thresholds needs the access key (--key-file FILE or MYOHAND_KEY)"))
}

/// Writes a proposal: [`myohand_master::fitting::write_proposal`].
fn write_proposal(c: &mut Client, key: Option<u32>, p: &Proposal) -> anyhow::Result<Thresholds> {
    Ok(myohand_master::fitting::write_proposal(c, need_key(key)?, p)?)
}

/// What the patient is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ask {
    Rest,
    /// A comfortable, repeatable contraction of the site.
    Contract(Site),
    /// The site's level held at this many counts.
    Hold(Site, f64),
}

/// What a key asks of the I/O loop.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Write this threshold (CLI name) to this many counts.
    Write(&'static str, u16),
    /// Write the proposal shown.
    WriteProposal(Proposal),
    /// Save the profile with the fitting record.
    Save,
    Quit,
}

/// What the screen shows below the channels.
#[derive(Clone, Debug)]
pub enum View {
    Live,
    Calibrating(Box<Calibration>),
    Proposal(Box<Figures>),
    Failed(String),
    Training(Training),
    Score(Score),
}

/// The fitting screen's state, sans-I/O: samples and keys in, actions out.
pub struct App {
    pub node: u8,
    pub format: String,
    pub thresholds: Thresholds,
    pub selected: usize,
    pub view: View,
    pub history: VecDeque<(u64, HandEmg)>,
    /// The last write's outcome, or a hint.
    pub message: String,
    pub record: Option<Record>,
    /// The training scores of this session.
    pub scores: Vec<Score>,
    pub protocol: Protocol,
    pub target: f64,
    pub train_ms: u64,
    pub colour: bool,
}

impl App {
    pub fn new(node: u8, thresholds: Thresholds, protocol: Protocol, o: &Options) -> App {
        App {
            node,
            format: String::new(),
            thresholds,
            selected: 0,
            view: View::Live,
            history: VecDeque::new(),
            message: "Tab picks a threshold, Up/Down moves it; c calibrates, t trains, s saves, q quits".into(),
            record: None,
            scores: vec![],
            protocol,
            target: o.target,
            train_ms: o.train_ms,
            colour: false,
        }
    }

    pub fn start_calibration(&mut self) {
        self.view = View::Calibrating(Box::new(Calibration::new(self.protocol.clone())));
    }

    pub fn start_training(&mut self, site: Site) {
        let (dead, full) = self.thresholds.of(site);
        self.view = View::Training(Training::new(site, dead, full, self.target, 0.1, self.train_ms));
    }

    /// The step the patient is at, during a calibration.
    pub fn step(&self) -> Option<Step> {
        match &self.view {
            View::Calibrating(c) => c.step(),
            _ => None,
        }
    }

    /// What the patient is asked to do now (an obliging simulated patient does it).
    pub fn ask(&self) -> Ask {
        match &self.view {
            View::Calibrating(c) => match c.step() {
                Some(Step::Contract { site, .. }) => Ask::Contract(site),
                _ => Ask::Rest,
            },
            // Aim at the band's middle, as a trained patient does.
            View::Training(t) => Ask::Hold(t.site, (t.low as f64 + t.high as f64) / 2.0),
            _ => Ask::Rest,
        }
    }

    /// A sample at `t_ms`: into the history and the exercise running.
    pub fn sample(&mut self, t_ms: u64, e: HandEmg) {
        self.history.push_back((t_ms, e));
        while self.history.len() > HISTORY {
            self.history.pop_front();
        }
        let levels = Levels { close: e.close_level, open: e.open_level };
        match &mut self.view {
            View::Calibrating(c) => {
                c.sample(t_ms, levels);
                if c.is_done() {
                    self.view = match c.figures() {
                        Ok(f) => {
                            self.message = "y writes the proposal, n discards it".into();
                            View::Proposal(Box::new(f))
                        }
                        Err(e) => View::Failed(e.to_string()),
                    };
                }
            }
            View::Training(t) => {
                if t.sample(t_ms, levels) {
                    return; // going on
                }
                let s = t.score();
                self.scores.push(s);
                self.view = View::Score(s);
            }
            _ => {}
        }
    }

    /// The calibration's outcome, when it has one (kept in the record for the profile).
    pub fn finish_calibration(&mut self, written: bool) {
        if let View::Proposal(f) = &self.view {
            self.record = Some(Record { date: today(), figures: (**f).clone(), written, training: vec![] });
            self.message = if written { "the proposal is written".into() } else { "the proposal was discarded".into() };
            self.view = View::Live;
        }
    }

    /// A key: what it asks the loop to do, if anything.
    pub fn key(&mut self, key: ratatui::crossterm::event::KeyCode) -> Option<Action> {
        use ratatui::crossterm::event::KeyCode as K;
        match (&self.view, key) {
            (_, K::Char('q') | K::Esc) => Some(Action::Quit),
            (View::Proposal(f), K::Char('y')) => Some(Action::WriteProposal(f.proposal)),
            (View::Proposal(_), K::Char('n')) => {
                self.finish_calibration(false);
                None
            }
            (View::Calibrating(_) | View::Training(_), _) => None,
            (_, K::Char('c')) => {
                self.start_calibration();
                None
            }
            (_, K::Char('t')) => {
                self.start_training(Site::Close);
                None
            }
            (_, K::Char('T')) => {
                self.start_training(Site::Open);
                None
            }
            (_, K::Char('s')) => Some(Action::Save),
            (_, K::Tab) => {
                self.selected = (self.selected + 1) % THRESHOLDS.len();
                None
            }
            (_, K::BackTab) => {
                self.selected = (self.selected + THRESHOLDS.len() - 1) % THRESHOLDS.len();
                None
            }
            (_, K::Char(d @ '1'..='4')) => {
                self.selected = d as usize - '1' as usize;
                None
            }
            (_, K::Up | K::Down | K::PageUp | K::PageDown) => {
                let step: i32 = match key {
                    K::Up => 5,
                    K::Down => -5,
                    K::PageUp => 25,
                    _ => -25,
                };
                let now = self.thresholds.get(self.selected) as i32;
                let v = (now + step).clamp(0, 1023) as u16;
                (v as i32 != now).then_some(Action::Write(THRESHOLDS[self.selected], v))
            }
            _ => None,
        }
    }

    /// A sample's line for a pipe.
    pub fn line(&self, t_ms: u64, e: &HandEmg) -> String {
        let step = match &self.view {
            View::Calibrating(c) => c.step().map_or(String::new(), |s| {
                format!("  [{} of {}] {}", c.progress().0 + 1, c.progress().1, s.instruction(&c.protocol))
            }),
            View::Training(t) => format!("  [training: {} {}..{} counts]", t.site.name(), t.low, t.high),
            _ => String::new(),
        };
        format!(
            "{:8.2} s  close {:4}  open {:4}  command {:+5} per mille  {}{step}",
            t_ms as f64 / 1000.0,
            e.close_level,
            e.open_level,
            e.command_permille,
            flags(e.flags)
        )
    }

    fn style(&self, c: Color) -> Style {
        if self.colour {
            Style::default().fg(c)
        } else {
            Style::default()
        }
    }

    fn bold(&self) -> Style {
        Style::default().add_modifier(Modifier::BOLD)
    }

    /// Draws the screen into `area`.
    pub fn render(&self, f: &mut Frame, area: Rect) {
        let [head, close, open, command, spark, thresholds, panel, foot] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Length(2),
            Constraint::Length(2),
            Constraint::Length(1),
            Constraint::Length(3),
            Constraint::Length(3),
            Constraint::Min(4),
            Constraint::Length(1),
        ])
        .areas(area);
        f.render_widget(
            Paragraph::new(Line::from(vec![
                Span::styled(format!("myohand fit · node {}", self.node), self.bold()),
                Span::raw(format!("  {}", self.format)),
            ])),
            head,
        );
        let last = self.history.back().map(|(_, e)| *e).unwrap_or_default();
        let band = match &self.view {
            View::Training(t) => Some((t.site, t.low, t.high)),
            _ => None,
        };
        for (at, site, level, colour) in
            [(close, Site::Close, last.close_level, Color::Green), (open, Site::Open, last.open_level, Color::Cyan)]
        {
            let (dead, full) = self.thresholds.of(site);
            let band = band.filter(|b| b.0 == site).map(|b| (b.1, b.2));
            let width = at.width.saturating_sub(2) as usize;
            let bar = channel_bar(level, dead, full, band, width);
            f.render_widget(
                Paragraph::new(vec![
                    Line::from(vec![
                        Span::styled(format!("{:<5} ", site.name()), self.bold()),
                        Span::raw(format!(
                            "{level:4} counts   dead zone {dead} ( | )   full scale {full} ( ! ){}",
                            band.map_or(String::new(), |(l, h)| format!("   target {l}..{h} ( [ ] )"))
                        )),
                    ]),
                    Line::from(Span::styled(bar, self.style(colour))),
                ]),
                at,
            );
        }
        f.render_widget(
            Paragraph::new(format!(
                "command {:+5} per mille ({})   {}",
                last.command_permille,
                match last.command_permille.signum() {
                    1 => "closes",
                    -1 => "opens",
                    _ => "holds",
                },
                flags(last.flags)
            )),
            command,
        );
        let [sc, so] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(spark);
        for (at, title, pick, colour) in [
            (sc, "close, last 2 s", (|e: &HandEmg| e.close_level) as fn(&HandEmg) -> u16, Color::Green),
            (so, "open, last 2 s", |e: &HandEmg| e.open_level, Color::Cyan),
        ] {
            let n = at.width as usize;
            let data: Vec<u64> =
                self.history.iter().skip(self.history.len().saturating_sub(n)).map(|(_, e)| pick(e) as u64).collect();
            f.render_widget(
                Sparkline::default()
                    .block(Block::default().borders(Borders::TOP).title(title))
                    .data(&data)
                    .max(1023)
                    .style(self.style(colour)),
                at,
            );
        }
        let items: Vec<Span> = THRESHOLDS
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let e = myohand_od::by_name(name).expect("declared");
                let text = format!(
                    "{}{} {} counts ({}..{})  ",
                    if i == self.selected { "> " } else { "  " },
                    &name[4..],
                    self.thresholds.get(i),
                    e.sub.min.unwrap_or(0),
                    e.sub.max.unwrap_or(1023)
                );
                if i == self.selected {
                    Span::styled(text, Style::default().add_modifier(Modifier::REVERSED))
                } else {
                    Span::raw(text)
                }
            })
            .collect();
        f.render_widget(
            Paragraph::new(Line::from(items))
                .wrap(Wrap { trim: false })
                .block(Block::default().borders(Borders::TOP).title("thresholds (Tab, 1-4; Up/Down, PgUp/PgDn)")),
            thresholds,
        );
        self.render_panel(f, panel);
        f.render_widget(Paragraph::new(self.message.as_str()), foot);
    }

    fn render_panel(&self, f: &mut Frame, at: Rect) {
        let block = |t: &str| Block::default().borders(Borders::TOP).title(t.to_string());
        // The text views: (text, title, style).
        let (text, title, style) = match &self.view {
            View::Live => {
                let text = match &self.record {
                    Some(r) => format!(
                        "calibrated {}: {}; training scores: {}",
                        r.date,
                        if r.written { "written" } else { "not written" },
                        if self.scores.is_empty() {
                            "none".to_string()
                        } else {
                            let s: Vec<String> =
                                self.scores.iter().map(|s| format!("{} {:.0} %", s.site.name(), s.percent)).collect();
                            s.join(", ")
                        }
                    ),
                    None => "c: calibrate (rest, then 3 contractions per site, in each arm position)   \
                             t / T: train the close / open site"
                        .into(),
                };
                (text, "fitting", Style::default())
            }
            View::Calibrating(c) => {
                let [what, gauge] = Layout::vertical([Constraint::Min(2), Constraint::Length(1)]).areas(at);
                let (done, all) = c.progress();
                let now = c.step().map_or(String::new(), |s| s.instruction(&c.protocol));
                let left = self.history.back().map_or(0, |(t, _)| c.remaining_ms(*t));
                f.render_widget(
                    Paragraph::new(vec![
                        Line::from(Span::styled(now, self.bold())),
                        Line::from(format!("{:.1} s left in this step", left as f64 / 1000.0)),
                    ])
                    .wrap(Wrap { trim: true })
                    .block(block(&format!("calibration: step {} of {all}", done + 1))),
                    what,
                );
                f.render_widget(Gauge::default().ratio(done as f64 / all as f64).label(format!("{done}/{all}")), gauge);
                return;
            }
            View::Proposal(fig) => {
                (figures_text(fig), "calibration: the proposal (y writes, n discards)", Style::default())
            }
            View::Failed(why) => (why.clone(), "calibration: no proposal (c tries again)", self.style(Color::Red)),
            View::Training(t) => {
                let left = self.history.back().map_or(t.duration_ms, |(now, _)| t.remaining_ms(*now));
                let text = format!(
                    "hold the {} level inside {}..{} counts (the [ ] marks): {:.0} s left, {:.0} % inside so far",
                    t.site.name(),
                    t.low,
                    t.high,
                    left as f64 / 1000.0,
                    t.score().percent
                );
                (text, "training", Style::default())
            }
            View::Score(s) => (score_text(s), "training: the score (t trains again)", Style::default()),
        };
        f.render_widget(Paragraph::new(text).style(style).wrap(Wrap { trim: false }).block(block(title)), at);
    }
}

/// The flags of 0x2002:4 in words.
fn flags(bits: u8) -> String {
    let names: Vec<&str> = [(0, "close active"), (1, "open active"), (2, "co-contraction")]
        .iter()
        .filter(|(b, _)| bits & (1 << b) != 0)
        .map(|(_, n)| *n)
        .collect();
    if names.is_empty() {
        "both at rest".into()
    } else {
        names.join(", ")
    }
}

/// One channel as a bar of `width` characters: `#` up to the level, `|` at the dead zone,
/// `!` at the full scale, `[` `]` around a training band.
pub fn channel_bar(level: u16, dead: u16, full: u16, band: Option<(u16, u16)>, width: usize) -> String {
    if width == 0 {
        return String::new();
    }
    let at = |v: u16| ((v.min(1023) as usize * (width - 1)) + 511) / 1023;
    let mut bar: Vec<char> = (0..width).map(|i| if level > 0 && i <= at(level) { '#' } else { '.' }).collect();
    if let Some((l, h)) = band {
        bar[at(l)] = '[';
        bar[at(h)] = ']';
    }
    bar[at(dead)] = '|';
    bar[at(full)] = '!';
    bar.into_iter().collect()
}

/// A calibration's figures and proposal as text.
pub fn figures_text(f: &Figures) -> String {
    let mut t = String::new();
    for p in &f.positions {
        t += &format!(
            "{}: rest max close {} / open {}; contractions close {} / open {}\n",
            p.position,
            p.rest_max_close,
            p.rest_max_open,
            p.working_close.iter().map(|x| format!("{x:.0}")).collect::<Vec<_>>().join(" "),
            p.working_open.iter().map(|x| format!("{x:.0}")).collect::<Vec<_>>().join(" ")
        );
    }
    for (name, s) in [("close", &f.close), ("open", &f.open)] {
        t += &format!(
            "{name}: rest max {} counts, working {:.0} (weakest position {:.0}), variability {:.0} %, crosstalk {:.0} %\n",
            s.rest_max,
            s.working_mean,
            s.working_weakest,
            s.variability * 100.0,
            s.crosstalk * 100.0
        );
    }
    let p = &f.proposal;
    t += &format!(
        "proposal: close dead zone {} / full scale {} counts; open dead zone {} / full scale {} counts\n",
        p.dead_zone_close, p.full_scale_close, p.dead_zone_open, p.full_scale_open
    );
    for w in &f.warnings {
        t += &format!("warning: {w}\n");
    }
    t
}

fn score_text(s: &Score) -> String {
    format!(
        "{} site held inside {}..{} counts {:.0} % of the time ({} samples)",
        s.site.name(),
        s.low,
        s.high,
        s.percent,
        s.samples
    )
}

/// Today's date (UTC), for the record.
fn today() -> String {
    time::OffsetDateTime::now_utc().date().to_string()
}

/// The EMG levels as they arrive: TPDO4 on a bus, SDO reads through a gateway.
struct Stream {
    /// TPDO4's COB-ID before it was switched on (put back at the end), on a bus.
    saved_cob: Option<i64>,
    t0_us: u64,
}

impl Stream {
    fn open(c: &mut Client) -> anyhow::Result<Stream> {
        let t0_us = c.now_us();
        if c.via_gateway() {
            return Ok(Stream { saved_cob: None, t0_us });
        }
        let cob = myohand_od::entry(0x1803, 1).expect("TPDO4 is declared");
        let before = match c.read(&cob)? {
            Value::Int(v) => v,
            Value::Text(_) => bail!("TPDO4's COB-ID is not a number"),
        };
        // Valid (bit 31 clear), on its predefined identifier.
        c.write(&cob, tpdo_cob_id(4, c.node) as i64).context("switching the EMG PDO (TPDO4) on")?;
        c.start_node()?;
        c.wait(20);
        Ok(Stream { saved_cob: Some(before), t0_us })
    }

    /// The samples of the next ~10 ms, with their time since the start (ms).
    fn next(&mut self, c: &mut Client) -> anyhow::Result<Vec<(u64, HandEmg)>> {
        let node = c.node;
        if c.via_gateway() {
            let mut v = [0i64; 4];
            for (i, slot) in v.iter_mut().enumerate() {
                *slot = match c.read(&myohand_od::entry(0x2002, i as u8 + 1).expect("0x2002"))? {
                    Value::Int(x) => x,
                    Value::Text(_) => 0,
                };
            }
            let e = HandEmg {
                close_level: v[0] as u16,
                open_level: v[1] as u16,
                command_permille: v[2] as i16,
                flags: v[3] as u8,
            };
            std::thread::sleep(std::time::Duration::from_millis(10));
            return Ok(vec![((c.now_us() - self.t0_us) / 1000, e)]);
        }
        let t0 = self.t0_us;
        Ok(c.wait(10)
            .into_iter()
            .filter(|(_, f)| f.id() == tpdo_cob_id(4, node))
            .filter_map(|(t, f)| HandEmg::decode(f.data()).map(|e| (t.saturating_sub(t0) / 1000, e)))
            .collect())
    }

    fn close(self, c: &mut Client) -> anyhow::Result<()> {
        if let Some(cob) = self.saved_cob {
            let e = myohand_od::entry(0x1803, 1).expect("TPDO4 is declared");
            c.write(&e, cob).context("switching the EMG PDO (TPDO4) off again")?;
        }
        Ok(())
    }
}

/// The simulated patient, when the hand is the built-in one: it does what the step asks,
/// and the bent elbow (the second position) presses the close electrode (its rest +15
/// counts), as sockets do.
fn oblige(c: &mut Client, app: &App) -> anyhow::Result<()> {
    if c.via_gateway() {
        return Ok(());
    }
    let Some(hand) = c.link()?.sim_hand() else { return Ok(()) };
    use myohand_sim::patient::{Patient, PatientParams};
    let patient = hand.plant.patient.get_or_insert_with(|| Patient::new(PatientParams::default(), 16));
    let pressed = app.step().is_some_and(|s| s.position() == 1);
    patient.p.close.rest_counts = PatientParams::default().close.rest_counts + if pressed { 15.0 } else { 0.0 };
    let (close, open) = match app.ask() {
        Ask::Rest => (0.0, 0.0),
        Ask::Contract(Site::Close) => (COMFORTABLE, 0.0),
        Ask::Contract(Site::Open) => (0.0, COMFORTABLE),
        Ask::Hold(Site::Close, counts) => (patient.p.close.share_for(counts), 0.0),
        Ask::Hold(Site::Open, counts) => (0.0, patient.p.open.share_for(counts)),
    };
    patient.contract(close, open, 150);
    Ok(())
}

fn format_name(c: &mut Client) -> String {
    let e = myohand_od::by_name("emg.format").expect("declared");
    match c.read(&e) {
        Ok(Value::Int(0)) => "two-site proportional".into(),
        Ok(Value::Int(1)) => "one-site three-state".into(),
        Ok(Value::Int(2)) => "first-wins".into(),
        _ => "controller format unknown".into(),
    }
}

/// The outcome of a `fit` run, for `--json` and the last lines.
#[derive(Debug, serde::Serialize)]
pub struct Outcome {
    pub figures: Option<Figures>,
    pub written: bool,
    pub failure: Option<String>,
    pub training: Option<Score>,
    pub profile: Option<PathBuf>,
}

/// Runs `myohand fit`.
pub fn run(c: &mut Client, o: &Options) -> anyhow::Result<Outcome> {
    let protocol = Protocol {
        rest_ms: o.rest_ms,
        contract_ms: o.contract_ms,
        relax_ms: o.contract_ms,
        ..Protocol::clinical(o.positions).map_err(|e: CalibrationError| anyhow!("{e}"))?
    };
    let mut app = App::new(c.node, Thresholds::read(c)?, protocol, o);
    app.format = format_name(c);
    let tty = crate::dashboard::Tui::available();
    let key = key_for_writes(o, tty)?;
    let mut tui = if tty { crate::dashboard::Tui::start()? } else { None };
    app.colour = tui.is_some() && std::env::var_os("NO_COLOR").is_none();
    if o.calibrate {
        app.start_calibration();
    } else if let Some(site) = o.train {
        app.start_training(site);
    }
    let mut stream = Stream::open(c)?;
    let mut outcome = Outcome { figures: None, written: false, failure: None, training: None, profile: None };
    let result = fit_loop(c, o, key, &mut app, &mut stream, &mut tui, &mut outcome);
    drop(tui);
    let closed = stream.close(c);
    result?;
    closed?;
    if let Some(path) = &o.profile {
        save(c, &app, path)?;
        outcome.profile = Some(path.clone());
    }
    Ok(outcome)
}

fn fit_loop(
    c: &mut Client,
    o: &Options,
    key: Option<u32>,
    app: &mut App,
    stream: &mut Stream,
    tui: &mut Option<crate::dashboard::Tui>,
    outcome: &mut Outcome,
) -> anyhow::Result<()> {
    let exercise = o.calibrate || o.train.is_some();
    let mut last_draw = 0u64;
    // On a terminal the built-in simulated hand runs in real time (its clock is simulated
    // and would otherwise race through a calibration); in a pipe, as fast as it can.
    let wall = std::time::Instant::now();
    let t0_us = c.now_us();
    let mut last_sample_us = t0_us;
    loop {
        if tui.is_some() {
            let ahead = (c.now_us() - t0_us).saturating_sub(wall.elapsed().as_micros() as u64);
            std::thread::sleep(std::time::Duration::from_micros(ahead));
        }
        oblige(c, app)?;
        let samples = stream.next(c)?;
        let now = samples.last().map(|(t, _)| *t);
        let now_us = c.now_us();
        if now.is_some() {
            last_sample_us = now_us;
        } else if now_us - last_sample_us > SILENCE_US {
            let why = format!(
                "no EMG levels from node {} for {} s: is it operational, its TPDO4 mapped (0x1A03) and on? (myohand info)",
                c.node,
                SILENCE_US / 1_000_000
            );
            if tui.is_none() {
                bail!("{why}");
            }
            app.message = why;
        }
        for (t, e) in samples {
            if tui.is_none() && !o.json {
                println!("{}", app.line(t, &e));
            }
            app.sample(t, e);
        }
        // Without a terminal: the exercise asked for, or the live view for its duration.
        if tui.is_none() {
            match &app.view {
                View::Proposal(f) => {
                    outcome.figures = Some((**f).clone());
                    if o.yes {
                        app.thresholds = write_proposal(c, key, &f.proposal)?;
                    }
                    outcome.written = o.yes;
                    app.finish_calibration(o.yes);
                    return Ok(());
                }
                View::Failed(why) => {
                    outcome.failure = Some(why.clone());
                    return Ok(());
                }
                View::Score(s) => {
                    outcome.training = Some(*s);
                    return Ok(());
                }
                _ if !exercise && (now_us - t0_us) / 1000 >= o.duration_ms => return Ok(()),
                _ => {}
            }
            continue;
        }
        let t = tui.as_mut().expect("a terminal");
        while ratatui::crossterm::event::poll(std::time::Duration::ZERO).unwrap_or(false) {
            use ratatui::crossterm::event::{Event, KeyEventKind};
            let Ok(Event::Key(k)) = ratatui::crossterm::event::read() else { continue };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            match app.key(k.code) {
                Some(Action::Quit) => return Ok(()),
                Some(Action::Write(name, v)) => {
                    app.message = write_one(c, key, name, v);
                    app.thresholds = Thresholds::read(c)?;
                }
                Some(Action::WriteProposal(p)) => match write_proposal(c, key, &p) {
                    Ok(now) => {
                        app.thresholds = now;
                        outcome.written = true;
                        if let View::Proposal(f) = &app.view {
                            outcome.figures = Some((**f).clone());
                        }
                        app.finish_calibration(true);
                    }
                    Err(e) => app.message = e.to_string(),
                },
                Some(Action::Save) => {
                    app.message = match &o.profile {
                        Some(p) => match save(c, app, p) {
                            Ok(()) => format!("saved the profile and the fitting record in {}", p.display()),
                            Err(e) => e.to_string(),
                        },
                        None => "no profile to save into: start with --profile FILE".into(),
                    };
                }
                None => {}
            }
        }
        if let View::Score(s) = &app.view {
            outcome.training = Some(*s);
        }
        if now.is_some_and(|n| n >= last_draw + 50) || now.is_none() {
            last_draw = now.unwrap_or(last_draw);
            t.terminal.draw(|f| app.render(f, f.area()))?;
        }
    }
}

/// One threshold written: the outcome in words, with its unit and limits.
fn write_one(c: &mut Client, key: Option<u32>, name: &str, v: u16) -> String {
    let Ok(e) = crate::commands::entry(name) else { return format!("{name}: no such entry") };
    let limits = format!("{}..{} counts", e.sub.min.unwrap_or(0), e.sub.max.unwrap_or(1023));
    if let Err(err) = need_key(key).and_then(|k| Ok(c.unlock(k)?)) {
        return format!("{name} not written: {err}");
    }
    match c.write(&e, v as i64) {
        Ok(()) => format!("{name} = {v} counts (limits {limits})"),
        Err(err) => {
            format!("{name} = {v} counts refused: {err} (limits {limits}; a dead zone stays below its full scale)")
        }
    }
}

/// Saves the hand's profile with the fitting record into `path`: this session's calibration
/// (else the file's last one) with this session's training scores added; the file's comment
/// is kept.
fn save(c: &mut Client, app: &App, path: &std::path::Path) -> anyhow::Result<()> {
    use myohand_master::profile;
    let before = profile::load(path).ok();
    let comment = before.as_ref().map(|p| p.profile.comment.clone()).unwrap_or_default();
    let mut p = profile::read(c, &comment)?;
    p.fitting = app.record.clone().or_else(|| before.and_then(|b| b.fitting));
    match p.fitting.as_mut() {
        Some(r) => r.training.extend(app.scores.iter().copied()),
        None if !app.scores.is_empty() => {
            bail!("the training scores are kept with a calibration: calibrate first (c, or --calibrate)")
        }
        None => {}
    }
    let title = format!("myohand patient profile, fitted: `myohand profile import {}` restores it", path.display());
    profile::save(path, &p, c.node, &title)?;
    Ok(())
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(fig) = &self.figures {
            write!(f, "{}", figures_text(fig))?;
            writeln!(
                f,
                "{}",
                if self.written {
                    "the proposal is written to the hand"
                } else {
                    "the proposal is NOT written (confirm on a terminal, or give --yes)"
                }
            )?;
        }
        if let Some(why) = &self.failure {
            writeln!(f, "calibration: no proposal: {why}")?;
        }
        if let Some(s) = &self.training {
            writeln!(f, "training: {}", score_text(s))?;
        }
        if let Some(p) = &self.profile {
            writeln!(f, "saved the profile and the fitting record in {}", p.display())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::crossterm::event::KeyCode as K;
    use ratatui::Terminal;

    fn options() -> Options {
        Options {
            calibrate: false,
            train: None,
            positions: 3,
            rest_ms: 5000,
            contract_ms: 2000,
            target: 0.5,
            train_ms: 10_000,
            yes: false,
            profile: None,
            key_file: None,
            duration_ms: 1000,
            json: false,
        }
    }

    fn thresholds() -> Thresholds {
        Thresholds { dead_close: 80, full_close: 600, dead_open: 80, full_open: 500 }
    }

    fn app() -> App {
        App::new(16, thresholds(), Protocol::clinical(3).unwrap(), &options())
    }

    fn screen(app: &App) -> String {
        let mut t = Terminal::new(TestBackend::new(100, 24)).unwrap();
        t.draw(|f| app.render(f, f.area())).unwrap();
        let buf = t.backend().buffer().clone();
        (0..buf.area.height)
            .map(|y| (0..buf.area.width).map(|x| buf[(x, y)].symbol()).collect::<String>().trim_end().to_string())
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn keys_pick_and_move_the_thresholds_within_the_front_ends_range() {
        let mut a = app();
        assert_eq!(a.key(K::Up), Some(Action::Write("emg.dead-zone.close", 85)));
        assert_eq!(a.key(K::Tab), None);
        assert_eq!(a.key(K::PageDown), Some(Action::Write("emg.full-scale.close", 575)));
        a.key(K::Char('4'));
        assert_eq!(a.key(K::Down), Some(Action::Write("emg.full-scale.open", 495)));
        a.key(K::BackTab);
        assert_eq!(a.selected, 2);
        a.thresholds.dead_open = 1023;
        assert_eq!(a.key(K::Up), None, "nothing above the front end's maximum");
        a.thresholds.dead_open = 2;
        assert_eq!(a.key(K::Down), Some(Action::Write("emg.dead-zone.open", 0)));
        assert_eq!(a.key(K::Char('q')), Some(Action::Quit));
    }

    #[test]
    fn the_calibration_walks_its_steps_and_ends_in_a_proposal_that_y_writes() {
        let mut a = app();
        a.key(K::Char('c'));
        assert_eq!(a.step(), Some(Step::Rest { position: 0 }));
        assert_eq!(a.key(K::Up), None, "thresholds stay put during a calibration");
        let mut t = 0;
        while a.step().is_some() {
            let (c, o) = match a.ask() {
                Ask::Contract(Site::Close) => (0.5, 0.0),
                Ask::Contract(Site::Open) => (0.0, 0.5),
                _ => (0.0, 0.0),
            };
            let e = HandEmg {
                close_level: (25.0 + c * 800.0) as u16,
                open_level: (20.0 + o * 700.0) as u16,
                command_permille: 0,
                flags: 0,
            };
            a.sample(t, e);
            t += 10;
        }
        let View::Proposal(f) = &a.view else { panic!("{:?}", a.view) };
        let want = f.proposal;
        // Rest 25 / 20 (+10 counts); full scale 80 % of 425 / 370.
        assert_eq!(
            want,
            Proposal { dead_zone_close: 35, dead_zone_open: 30, full_scale_close: 340, full_scale_open: 296 }
        );
        assert!(screen(&a).contains("proposal: close dead zone 35 / full scale 340"), "{}", screen(&a));
        assert_eq!(a.key(K::Char('y')), Some(Action::WriteProposal(want)));
        a.finish_calibration(true);
        assert!(a.record.as_ref().is_some_and(|r| r.written));
        assert!(matches!(a.view, View::Live));
    }

    #[test]
    fn the_bar_marks_the_level_the_thresholds_and_the_training_band() {
        assert_eq!(channel_bar(0, 0, 1023, None, 11), "|.........!");
        // 11 characters for 0..1023: a character every 102.3 counts, rounded.
        assert_eq!(channel_bar(512, 205, 818, None, 11), "##|###..!..");
        assert_eq!(channel_bar(1023, 100, 900, Some((300, 500)), 11), "#|#[#]###!#");
        assert_eq!(channel_bar(5, 5, 6, None, 0), "");
    }

    #[test]
    fn the_screen_shows_the_channels_the_thresholds_and_each_view() {
        let mut a = app();
        a.format = "two-site proportional".into();
        a.sample(10, HandEmg { close_level: 425, open_level: 40, command_permille: 520, flags: 1 });
        let live = screen(&a);
        for want in [
            "myohand fit · node 16",
            "close  425 counts   dead zone 80",
            "command  +520 per mille (closes)",
            "close active",
            "> dead-zone.close 80 counts (0..1023)",
        ] {
            assert!(live.contains(want), "{want}:\n{live}");
        }
        a.start_training(Site::Open);
        let train = screen(&a);
        // 50 % +/- 10 % of the span from 80 to 500 counts.
        assert!(train.contains("hold the open level inside 248..332 counts"), "{train}");
        assert!(train.contains("target 248..332"), "{train}");
        a.view = View::Failed(CalibrationError::Unfinished(3).to_string());
        assert!(screen(&a).contains("calibration: no proposal"));
    }

    #[test]
    fn a_pipe_line_per_sample_says_the_levels_the_command_and_the_step() {
        let mut a = app();
        a.start_calibration();
        let e = HandEmg { close_level: 30, open_level: 21, command_permille: -3, flags: 0 };
        let line = a.line(1500, &e);
        assert_eq!(
            line,
            "    1.50 s  close   30  open   21  command    -3 per mille  both at rest  [1 of 39] arm hanging at the side: relax completely (measuring the noise floor)"
        );
    }

    /// The whole fitting on the built-in simulated hand and patient: the calibration writes
    /// thresholds, and the oracle is the patient and the hand, not the proposal's arithmetic:
    /// the patient's model (a resting floor of 25 counts on the close site, 40 with the elbow
    /// bent, 20 on the open one, 5 % noise; a comfortable contraction of 50 % of MVC is 425 /
    /// 370 counts) bounds the thresholds, and at rest the hand then gets no command while a
    /// comfortable contraction gives it full speed, through its own EMG controller.
    #[test]
    fn on_the_simulated_patient_the_calibration_writes_thresholds_rest_ignores_and_effort_reaches() {
        let dir = tempfile::tempdir().unwrap();
        let key = dir.path().join("key");
        std::fs::write(&key, "0x4D594F48").unwrap();
        let profile = dir.path().join("patient.toml");
        let o = Options {
            calibrate: true,
            yes: true,
            json: true,
            key_file: Some(key),
            profile: Some(profile.clone()),
            ..options()
        };
        let mut c = Client::new(Box::new(crate::link::SimLink::new(16)), 16);
        let out = run(&mut c, &o).unwrap();
        assert!(out.written && out.failure.is_none(), "{out}");
        let hand = c.link().unwrap().sim_hand().unwrap();
        let t = |sub| hand.node.get(0x2200, sub).unwrap();
        let (dead_close, dead_open, full_close, full_open) = (t(2), t(3), t(4), t(5));
        assert!((43..=60).contains(&dead_close), "above the bent elbow's floor (40 + 5 %): {dead_close}");
        assert!((22..=40).contains(&dead_open), "above the open floor (20 + 5 %): {dead_open}");
        assert!((300..=425).contains(&full_close), "within a comfortable contraction (425): {full_close}");
        assert!((260..=370).contains(&full_open), "within a comfortable contraction (370): {full_open}");
        assert_eq!(hand.node.get(0x1803, 1).map(|c| c >> 31), Some(1), "TPDO4 off again");

        // The hand's own controller with these thresholds, fed by the patient.
        let command = |c: &mut Client, close: f64, open: f64| -> Vec<i16> {
            let hand = c.link().unwrap().sim_hand().unwrap();
            hand.plant.patient.as_mut().unwrap().contract(close, open, 0);
            c.wait(300);
            (0..50)
                .map(|_| {
                    c.wait(2);
                    c.link().unwrap().sim_hand().unwrap().node.get(0x2002, 3).unwrap() as u16 as i16
                })
                .collect()
        };
        for (pressed, label) in [(0.0, "arm hanging"), (15.0, "elbow bent")] {
            let hand = c.link().unwrap().sim_hand().unwrap();
            hand.plant.patient.as_mut().unwrap().p.close.rest_counts = 25.0 + pressed;
            let rest = command(&mut c, 0.0, 0.0);
            assert!(rest.iter().all(|&x| x == 0), "{label}: at rest the hand holds: {rest:?}");
            let close = command(&mut c, 0.5, 0.0);
            assert!(close.iter().all(|&x| x >= 950), "{label}: a comfortable close is full speed: {close:?}");
            let open = command(&mut c, 0.0, 0.5);
            assert!(open.iter().all(|&x| x <= -950), "{label}: a comfortable open is full speed: {open:?}");
        }
        // The profile has the settings and the record.
        let p = myohand_master::profile::load(&profile).unwrap();
        assert_eq!(p.values["emg.dead-zone.close"], format!("{dead_close} counts"));
        let r = p.fitting.unwrap();
        assert!(r.written && r.figures.positions.len() == 3);
        assert_eq!(r.figures.proposal.full_scale_open as u32, full_open);
    }

    #[test]
    fn a_hand_whose_emg_stream_stays_silent_is_an_error_not_a_hang() {
        // TPDO4 with nothing mapped (0x1A03:0 = 0): it is switched on, and no level comes.
        let mut c = Client::new(Box::new(crate::link::SimLink::new(16)), 16);
        c.download(0x1A03, 0, &[0]).unwrap();
        for o in [Options { duration_ms: 60_000, ..options() }, Options { calibrate: true, ..options() }] {
            let e = run(&mut c, &o).unwrap_err().to_string();
            assert!(e.contains("no EMG levels from node 16 for 2 s"), "{e}");
        }
    }
}
