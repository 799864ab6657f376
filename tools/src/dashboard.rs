//! `monitor`'s screen: on a terminal, a table redrawn in place with the last seconds of
//! aperture, force and current as sparklines, the faults and the last EMCY in words (colours
//! unless `NO_COLOR` is set); elsewhere (a pipe, a file) one line per sample.

use std::collections::VecDeque;
use std::io::Write;

/// One sample of the hand's status.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    pub t_s: f64,
    pub state: String,
    pub mode: String,
    pub aperture_mm: f64,
    pub force_n: f64,
    pub current_a: f64,
    pub battery_v: f64,
    pub faults: Vec<String>,
}

impl Snapshot {
    /// The line printed per sample when the output is not a terminal.
    pub fn line(&self) -> String {
        format!(
            "{:7.2} s  {:<18} {:<24} aperture {:5.1} mm  force {:5.1} N  current {:5.2} A  battery {:4.2} V  faults: {}",
            self.t_s,
            self.state,
            self.mode,
            self.aperture_mm,
            self.force_n,
            self.current_a,
            self.battery_v,
            if self.faults.is_empty() { "none".to_string() } else { self.faults.join(", ") }
        )
    }
}

/// Block characters from low to high.
const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// `values` as a sparkline between `lo` and `hi` (values outside are clamped).
pub fn sparkline(values: impl Iterator<Item = f64>, lo: f64, hi: f64) -> String {
    values
        .map(|v| {
            let x = ((v - lo) / (hi - lo).max(1e-9)).clamp(0.0, 1.0);
            BARS[((x * 7.0).round() as usize).min(7)]
        })
        .collect()
}

/// The screen: history and where the cursor is.
pub struct Dashboard {
    node: u8,
    tty: bool,
    colour: bool,
    width: usize,
    history: VecDeque<Snapshot>,
    last_emcy: Option<String>,
    drawn: usize,
}

impl Dashboard {
    pub fn new(node: u8) -> Dashboard {
        let tty = std::io::IsTerminal::is_terminal(&std::io::stdout());
        Dashboard::with(node, tty, tty && std::env::var_os("NO_COLOR").is_none(), 48)
    }

    pub fn with(node: u8, tty: bool, colour: bool, width: usize) -> Dashboard {
        Dashboard { node, tty, colour, width, history: VecDeque::new(), last_emcy: None, drawn: 0 }
    }

    fn paint(&self, text: &str, code: &str) -> String {
        if self.colour {
            format!("\x1b[{code}m{text}\x1b[0m")
        } else {
            text.to_string()
        }
    }

    /// An EMCY in words: shown on the screen (or printed as a line).
    pub fn emcy(&mut self, t_s: f64, text: String) -> anyhow::Result<()> {
        if !self.tty {
            println!("{t_s:7.2} s  EMCY {text}");
        }
        self.last_emcy = Some(format!("{text} (at {t_s:.2} s)"));
        Ok(())
    }

    /// The screen for the history so far.
    pub fn render(&self) -> Vec<String> {
        let Some(s) = self.history.back() else { return vec![] };
        let series = |f: fn(&Snapshot) -> f64| self.history.iter().map(f).collect::<Vec<f64>>();
        let (ap, fo, cu) = (series(|s| s.aperture_mm), series(|s| s.force_n), series(|s| s.current_a));
        let peak = |v: &[f64], min: f64| v.iter().cloned().fold(min, f64::max);
        let state = match s.state.as_str() {
            "fault" | "stalled" => self.paint(&s.state, "31"),
            "opening" | "closing" | "gripping at force" => self.paint(&s.state, "32"),
            _ => s.state.clone(),
        };
        let faults = if s.faults.is_empty() { "none".to_string() } else { self.paint(&s.faults.join(", "), "31;1") };
        vec![
            format!("myohand node {}  monitor  {:7.2} s  (Ctrl-C stops)", self.node, s.t_s),
            format!("  state     {state:<20}  grip mode {}", s.mode),
            format!("  aperture  {:6.1} mm  {}", s.aperture_mm, sparkline(ap.iter().cloned(), 0.0, 110.0)),
            format!("  force     {:6.1} N   {}", s.force_n, sparkline(fo.iter().cloned(), 0.0, peak(&fo, 10.0))),
            format!("  current   {:6.2} A   {}", s.current_a, sparkline(cu.iter().cloned(), 0.0, peak(&cu, 0.5))),
            format!("  battery   {:6.2} V   faults: {faults}", s.battery_v),
            format!("  last EMCY {}", self.last_emcy.as_deref().unwrap_or("none")),
        ]
    }

    /// Adds a sample and shows it: the screen redrawn in place, or one line.
    pub fn show(&mut self, s: Snapshot) -> anyhow::Result<()> {
        if !self.tty {
            println!("{}", s.line());
            self.history.push_back(s);
            keep_last(&mut self.history, self.width);
            return Ok(());
        }
        self.history.push_back(s);
        keep_last(&mut self.history, self.width);
        let lines = self.render();
        let mut out = std::io::stdout().lock();
        if self.drawn > 0 {
            write!(out, "\x1b[{}A", self.drawn)?;
        }
        for l in &lines {
            writeln!(out, "\r{l}\x1b[K")?;
        }
        out.flush()?;
        self.drawn = lines.len();
        Ok(())
    }
}

/// Keeps the newest `n` samples.
fn keep_last<T>(v: &mut VecDeque<T>, n: usize) {
    while v.len() > n {
        v.pop_front();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, ap: f64, f: f64) -> Snapshot {
        Snapshot {
            t_s: t,
            state: "closing".into(),
            mode: "opposed (tripod)".into(),
            aperture_mm: ap,
            force_n: f,
            current_a: f / 20.0,
            battery_v: 8.4,
            faults: vec![],
        }
    }

    #[test]
    fn sparklines_span_their_range() {
        assert_eq!(sparkline([0.0, 55.0, 110.0, 200.0, -5.0].into_iter(), 0.0, 110.0), "▁▅██▁");
    }

    #[test]
    fn the_screen_shows_the_last_sample_its_history_and_the_last_emcy() {
        let mut d = Dashboard::with(16, false, false, 5);
        for i in 0..8 {
            d.history.push_back(sample(i as f64 * 0.1, 100.0 - i as f64 * 12.0, i as f64 * 4.0));
            keep_last(&mut d.history, d.width);
        }
        d.last_emcy = Some("0xFF01 command timeout (at 0.70 s)".into());
        let screen = d.render().join("\n");
        assert_eq!(
            screen,
            "myohand node 16  monitor     0.70 s  (Ctrl-C stops)\n  state     closing               grip mode opposed (tripod)\n  aperture    16.0 mm  ▅▄▄▃▂\n  force       28.0 N   ▄▅▆▇█\n  current     1.40 A   ▄▅▆▇█\n  battery     8.40 V   faults: none\n  last EMCY 0xFF01 command timeout (at 0.70 s)"
        );
        assert_eq!(d.history.len(), 5, "the history keeps its width");
    }

    #[test]
    fn colours_only_when_asked() {
        let mut d = Dashboard::with(16, true, true, 5);
        let mut s = sample(0.0, 50.0, 0.0);
        s.faults = vec!["command timeout".into()];
        d.history.push_back(s);
        assert!(d.render()[5].contains("\x1b[31;1mcommand timeout"));
        let mut d = Dashboard::with(16, true, false, 5);
        d.history.push_back(sample(0.0, 50.0, 0.0));
        assert!(!d.render().join("").contains('\x1b'));
    }
}
