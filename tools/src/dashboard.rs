//! `monitor`'s screen. On a terminal: full screen (ratatui), the hand's state and grip mode,
//! aperture, force and current as gauges over sparklines of the last samples, the battery,
//! the faults and the last EMCYs in words; `q`, Esc or Ctrl-C ends it (colours unless
//! `NO_COLOR` is set). Elsewhere (a pipe, a file): one line per sample and per EMCY.

use std::collections::VecDeque;

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Gauge, List, ListItem, Paragraph, Sparkline};
use ratatui::Frame;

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

/// Full scales of the gauges: the hand's widest aperture, a force and current floor (the
/// scale grows with the peak seen), the battery between empty and full (2S Li-ion).
const APERTURE_MAX_MM: f64 = 110.0;
const FORCE_FLOOR_N: f64 = 10.0;
const CURRENT_FLOOR_A: f64 = 0.5;
const BATTERY_EMPTY_V: f64 = 6.0;
const BATTERY_FULL_V: f64 = 8.4;
/// EMCYs kept on the screen.
const EMCYS_SHOWN: usize = 6;

/// The terminal in full-screen mode; restored when dropped (and on a panic, by ratatui).
pub struct Tui {
    pub terminal: ratatui::DefaultTerminal,
}

impl Tui {
    /// Whether standard output is a terminal that tells its size (some consoles, a bare pty,
    /// do not: they get lines).
    pub fn available() -> bool {
        std::io::IsTerminal::is_terminal(&std::io::stdout())
            && ratatui::crossterm::terminal::size().is_ok_and(|(w, h)| w > 0 && h > 0)
    }

    /// The full screen, when [`Tui::available`].
    pub fn start() -> anyhow::Result<Option<Tui>> {
        if !Tui::available() {
            return Ok(None);
        }
        Ok(Some(Tui { terminal: ratatui::try_init()? }))
    }
}

impl Drop for Tui {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// The screen: the samples kept, the EMCYs, and the terminal when there is one.
pub struct Dashboard {
    node: u8,
    tty: bool,
    colour: bool,
    width: usize,
    history: VecDeque<Snapshot>,
    emcys: VecDeque<String>,
    tui: Option<Tui>,
    quit: bool,
}

impl Dashboard {
    pub fn new(node: u8) -> Dashboard {
        let tty = std::io::IsTerminal::is_terminal(&std::io::stdout());
        Dashboard::with(node, tty, tty && std::env::var_os("NO_COLOR").is_none(), 120)
    }

    pub fn with(node: u8, tty: bool, colour: bool, width: usize) -> Dashboard {
        Dashboard { node, tty, colour, width, history: VecDeque::new(), emcys: VecDeque::new(), tui: None, quit: false }
    }

    /// An EMCY in words: on the screen (or printed as a line).
    pub fn emcy(&mut self, t_s: f64, text: String) -> anyhow::Result<()> {
        if !self.tty {
            println!("{t_s:7.2} s  EMCY {text}");
        }
        self.emcys.push_back(format!("{t_s:7.2} s  {text}"));
        keep_last(&mut self.emcys, EMCYS_SHOWN);
        Ok(())
    }

    /// Whether the user asked to stop (`q`, Esc, Ctrl-C on the full screen).
    pub fn quit_requested(&mut self) -> bool {
        use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
        if self.tui.is_none() {
            return self.quit;
        }
        while event::poll(std::time::Duration::ZERO).unwrap_or(false) {
            if let Ok(Event::Key(k)) = event::read() {
                let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if k.kind == KeyEventKind::Press && (ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)) {
                    self.quit = true;
                }
            }
        }
        self.quit
    }

    /// Adds a sample and shows it: the full screen redrawn, or one line.
    pub fn show(&mut self, s: Snapshot) -> anyhow::Result<()> {
        if self.tty && self.tui.is_none() {
            // A terminal that tells no size (some consoles, a bare pty) gets the lines.
            let size = ratatui::crossterm::terminal::size().unwrap_or((0, 0));
            self.tty = size.0 > 0 && size.1 > 0;
        }
        if !self.tty {
            println!("{}", s.line());
        }
        self.history.push_back(s);
        keep_last(&mut self.history, self.width);
        if !self.tty {
            return Ok(());
        }
        if self.tui.is_none() {
            self.tui = Some(Tui { terminal: ratatui::try_init()? });
        }
        let mut tui = self.tui.take().expect("just set");
        let drawn = tui.terminal.draw(|f| self.render(f, f.area())).map(|_| ());
        self.tui = Some(tui);
        Ok(drawn?)
    }

    fn style(&self, colour: Color) -> Style {
        if self.colour {
            Style::default().fg(colour)
        } else {
            Style::default()
        }
    }

    fn bold(&self) -> Style {
        if self.colour {
            Style::default().add_modifier(Modifier::BOLD)
        } else {
            Style::default()
        }
    }

    /// Draws the screen for the history so far into `area`.
    pub fn render(&self, f: &mut Frame, area: Rect) {
        let Some(s) = self.history.back() else { return };
        let [head, state, aperture, force, current, battery, faults, emcys] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Length(1),
            Constraint::Length(4),
            Constraint::Length(4),
            Constraint::Length(4),
            Constraint::Length(1),
            Constraint::Length(1),
            Constraint::Min(3),
        ])
        .areas(area);
        f.render_widget(
            Paragraph::new(Line::from(vec![
                Span::styled(format!("myohand node {}", self.node), self.bold()),
                Span::raw(format!("  monitor  {:7.2} s   q, Esc or Ctrl-C ends", s.t_s)),
            ])),
            head,
        );
        let state_colour = match s.state.as_str() {
            "fault" | "stalled" => Color::Red,
            "opening" | "closing" | "gripping at force" => Color::Green,
            _ => Color::Reset,
        };
        f.render_widget(
            Paragraph::new(Line::from(vec![
                Span::raw("state "),
                Span::styled(format!("{:<20}", s.state), self.style(state_colour).patch(self.bold())),
                Span::raw(format!("  grip mode {}", s.mode)),
            ])),
            state,
        );
        let series = |f: fn(&Snapshot) -> f64| self.history.iter().map(f).collect::<Vec<f64>>();
        let peak = |v: &[f64], floor: f64| v.iter().cloned().fold(floor, f64::max);
        let (ap, fo, cu) = (series(|s| s.aperture_mm), series(|s| s.force_n), series(|s| s.current_a));
        let rows = [
            (aperture, format!("aperture {:6.1} mm", s.aperture_mm), &ap, APERTURE_MAX_MM, "mm", Color::Cyan),
            (force, format!("force {:6.1} N", s.force_n), &fo, peak(&fo, FORCE_FLOOR_N), "N (peak)", Color::Yellow),
            (
                current,
                format!("current {:6.2} A", s.current_a),
                &cu,
                peak(&cu, CURRENT_FLOOR_A),
                "A (peak)",
                Color::Magenta,
            ),
        ];
        for (at, title, values, full, unit, colour) in rows {
            self.quantity(f, at, &title, values, (full, unit), colour);
        }
        let charge = share(s.battery_v - BATTERY_EMPTY_V, BATTERY_FULL_V - BATTERY_EMPTY_V);
        f.render_widget(
            Gauge::default()
                .gauge_style(self.style(if charge < 0.2 { Color::Red } else { Color::Green }))
                .ratio(charge)
                .label(format!("battery {:.2} V", s.battery_v)),
            battery,
        );
        let fault_text = if s.faults.is_empty() { "none".to_string() } else { s.faults.join(", ") };
        let fault_style =
            if s.faults.is_empty() { Style::default() } else { self.style(Color::Red).patch(self.bold()) };
        f.render_widget(
            Paragraph::new(Line::from(vec![Span::raw("faults "), Span::styled(fault_text, fault_style)])),
            faults,
        );
        let items: Vec<ListItem> = if self.emcys.is_empty() {
            vec![ListItem::new("none")]
        } else {
            self.emcys.iter().rev().map(|e| ListItem::new(e.as_str())).collect()
        };
        f.render_widget(List::new(items).block(Block::default().borders(Borders::TOP).title("last EMCYs")), emcys);
    }

    /// One quantity: a gauge of the last value (against its full scale) over a sparkline of
    /// the history.
    fn quantity(&self, f: &mut Frame, at: Rect, title: &str, values: &[f64], scale: (f64, &str), colour: Color) {
        let (full, unit) = scale;
        let block = Block::default().borders(Borders::TOP).title(Span::styled(title.to_string(), self.bold()));
        let inner = block.inner(at);
        f.render_widget(block, at);
        let [gauge, spark] = Layout::vertical([Constraint::Length(1), Constraint::Min(1)]).areas(inner);
        let last = values.last().copied().unwrap_or(0.0);
        f.render_widget(
            Gauge::default()
                .gauge_style(self.style(colour))
                .ratio(share(last, full))
                .label(format!("{:.0} % of {full:.1} {unit}", 100.0 * share(last, full))),
            gauge,
        );
        // The newest samples the width holds, oldest at the left, in thousandths of the scale.
        let n = spark.width as usize;
        let data: Vec<u64> =
            values[values.len().saturating_sub(n)..].iter().map(|v| (share(*v, full) * 1000.0) as u64).collect();
        f.render_widget(Sparkline::default().data(&data).max(1000).style(self.style(colour)), spark);
    }
}

/// A share of a full scale for a gauge (which refuses anything outside 0..=1): a value
/// that is not a number counts as none.
fn share(value: f64, full: f64) -> f64 {
    let x = value / full.max(1e-9);
    if x.is_nan() {
        0.0
    } else {
        x.clamp(0.0, 1.0)
    }
}

/// Keeps the newest `n` items.
fn keep_last<T>(v: &mut VecDeque<T>, n: usize) {
    while v.len() > n {
        v.pop_front();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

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

    /// The screen as text, and the terminal's buffer for its styles.
    fn draw(d: &Dashboard) -> (String, ratatui::buffer::Buffer) {
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| d.render(f, f.area())).unwrap();
        let buf = t.backend().buffer().clone();
        let text = (0..buf.area.height)
            .map(|y| (0..buf.area.width).map(|x| buf[(x, y)].symbol()).collect::<String>())
            .collect::<Vec<_>>()
            .join("\n");
        (text, buf)
    }

    #[test]
    fn the_screen_shows_the_last_sample_its_history_the_faults_and_the_last_emcys() {
        let mut d = Dashboard::with(16, false, false, 5);
        for i in 0..8 {
            d.history.push_back(sample(i as f64 * 0.1, 100.0 - i as f64 * 12.0, i as f64 * 4.0));
            keep_last(&mut d.history, d.width);
        }
        d.emcy(0.5, "0xFF01 command timeout".into()).unwrap();
        d.emcy(0.7, "0x3100 undervoltage".into()).unwrap();
        let (screen, _) = draw(&d);
        if std::env::var_os("SHOW_SCREEN").is_some() {
            println!("{screen}");
        }
        for want in [
            "myohand node 16",
            "0.70 s",
            "state closing",
            "grip mode opposed (tripod)",
            "aperture   16.0 mm",
            "force   28.0 N",
            "current   1.40 A",
            "battery 8.40 V",
            "faults none",
            "0.70 s  0x3100 undervoltage",
            "0.50 s  0xFF01 command timeout",
        ] {
            assert!(screen.contains(want), "`{want}` missing:\n{screen}");
        }
        assert!(screen.find("undervoltage") < screen.find("command timeout"), "newest EMCY first:\n{screen}");
        // The force's sparkline climbs to the right edge (the peak is the scale's top).
        assert!(screen.contains('█'), "{screen}");
        assert_eq!(d.history.len(), 5, "the history keeps its width");
    }

    #[test]
    fn faults_in_red_only_with_colours() {
        let mut s = sample(0.0, 50.0, 0.0);
        s.faults = vec!["command timeout".into()];
        let find = |screen: &str, buf: &ratatui::buffer::Buffer| {
            let (y, line) = screen.lines().enumerate().find(|(_, l)| l.contains("command timeout")).unwrap();
            let x = line.find("command timeout").unwrap();
            buf[(x as u16, y as u16)].fg
        };
        let mut d = Dashboard::with(16, false, true, 5);
        d.history.push_back(s.clone());
        let (screen, buf) = draw(&d);
        assert_eq!(find(&screen, &buf), Color::Red);
        let mut d = Dashboard::with(16, false, false, 5);
        d.history.push_back(s);
        let (screen, buf) = draw(&d);
        assert_eq!(find(&screen, &buf), Color::Reset);
        assert!(buf.content.iter().all(|c| c.fg == Color::Reset && c.bg == Color::Reset), "no colour at all");
    }

    #[test]
    fn a_small_terminal_or_extreme_values_draw_without_panic() {
        let mut d = Dashboard::with(16, false, true, 5);
        let mut s = sample(1.0, -5.0, 1e9);
        s.battery_v = f64::NAN;
        d.history.push_back(s);
        for (w, h) in [(1, 1), (10, 3), (200, 60)] {
            let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
            t.draw(|f| d.render(f, f.area())).unwrap();
        }
    }
}
