//! `myohand log`: record the bus in candump format, replay a log with its timing, check one.

use std::path::Path;

use anyhow::{anyhow, Context};
use myohand_bus::candump::{self, Entry};
use myohand_wire::CanFrame;

use crate::link::Link;

/// Records everything the tool sends and receives on a link.
pub struct Recorder {
    pub inner: Box<dyn Link>,
    pub entries: Vec<Entry>,
    /// Time of the first frame in the epoch, so logs carry wall-clock time as candump's do.
    epoch_offset_us: u64,
}

impl Recorder {
    pub fn new(inner: Box<dyn Link>) -> Recorder {
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        let offset = wall.saturating_sub(inner.now_us());
        Recorder { inner, entries: Vec::new(), epoch_offset_us: offset }
    }

    /// Writes the log (atomically).
    pub fn save(&self, path: &Path) -> anyhow::Result<usize> {
        let mut text = String::new();
        for e in &self.entries {
            text.push_str(&candump::format_line(
                &Entry { t_us: e.t_us + self.epoch_offset_us, frame: e.frame },
                "vcan0",
            ));
            text.push('\n');
        }
        crate::profile::write_atomic(path, &text)?;
        Ok(self.entries.len())
    }
}

impl Link for Recorder {
    fn send(&mut self, frame: CanFrame) {
        self.entries.push(Entry { t_us: self.inner.now_us(), frame });
        self.inner.send(frame);
    }
    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        let got = self.inner.wait(ms);
        self.entries.extend(got.iter().map(|(t, f)| Entry { t_us: *t, frame: *f }));
        got
    }
    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.inner.set_heartbeat(period_ms)
    }
}

/// Reads and parses a log file.
pub fn load(path: &Path) -> anyhow::Result<Vec<Entry>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    candump::parse(&text).map_err(|e| anyhow!("{} is not a candump log: {e}", path.display()))
}

/// Sends the frames of a log on a link with their original spacing (scaled by `speed`).
pub fn replay(link: &mut dyn Link, entries: &[Entry], speed: f64) -> usize {
    let Some(first) = entries.first() else { return 0 };
    let start = link.now_us();
    for e in entries {
        let due = start + ((e.t_us - first.t_us) as f64 / speed) as u64;
        let now = link.now_us();
        if due > now {
            link.wait((due - now).div_ceil(1000));
        }
        link.send(e.frame);
    }
    link.wait(5);
    entries.len()
}

/// A summary of a log: frames, duration, frames per identifier.
pub fn summary(entries: &[Entry]) -> serde_json::Value {
    let mut by_id = std::collections::BTreeMap::<String, usize>::new();
    for e in entries {
        *by_id.entry(format!("0x{:03X}", e.frame.id())).or_default() += 1;
    }
    let span = match (entries.first(), entries.last()) {
        (Some(a), Some(b)) => (b.t_us.saturating_sub(a.t_us)) as f64 / 1e6,
        _ => 0.0,
    };
    serde_json::json!({ "frames": entries.len(), "duration_s": span, "by_id": by_id })
}
