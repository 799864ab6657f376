//! Recording and playing the bus in can-utils' `candump -l` format, as middleware over any
//! backend: [`Recorded`] logs what its endpoint sends and receives to a [`LogSink`] (memory,
//! or a file rotated by size as `candump` users do with logrotate); [`play`] puts a log back
//! on a bus with its original timing.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use myohand_wire::CanFrame;

use crate::canbus::{AsyncCanBus, BusError, CanBus, Received};
use crate::candump::{format_line, Entry};

fn epoch_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

/// A candump log file that rotates: past `max_bytes`, `FILE` becomes `FILE.1` (`FILE.1`
/// becomes `FILE.2`, ...) and the oldest beyond `keep` is deleted. Lines are buffered and
/// written out at least every 100 ms, and when the sink is dropped.
///
/// Hand-written on purpose (about 30 lines): the `file-rotate` crate (0.8) cuts a file at
/// exactly N bytes (`ContentLimit::Bytes`, which splits a candump line across two files, and
/// an unreadable line is a lost frame) or after it has passed N (`BytesSurpassed`, which
/// breaks the size bound an SD card is sized by), and it brings chrono and flate2 to a
/// gateway that needs neither.
pub struct RotatingLog {
    path: PathBuf,
    iface: String,
    max_bytes: u64,
    keep: usize,
    out: BufWriter<File>,
    written: u64,
    last_flush: Instant,
}

impl RotatingLog {
    pub fn create(path: &Path, iface: &str, max_bytes: u64, keep: usize) -> std::io::Result<RotatingLog> {
        let f = OpenOptions::new().create(true).append(true).open(path)?;
        let written = f.metadata()?.len();
        Ok(RotatingLog {
            path: path.to_path_buf(),
            iface: iface.to_string(),
            max_bytes: max_bytes.max(1),
            keep: keep.max(1),
            out: BufWriter::with_capacity(64 * 1024, f),
            written,
            last_flush: Instant::now(),
        })
    }

    fn numbered(&self, n: usize) -> PathBuf {
        let mut p = self.path.clone().into_os_string();
        p.push(format!(".{n}"));
        p.into()
    }

    fn rotate(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        let _ = std::fs::remove_file(self.numbered(self.keep));
        for n in (1..self.keep).rev() {
            let from = self.numbered(n);
            if from.exists() {
                std::fs::rename(&from, self.numbered(n + 1))?;
            }
        }
        std::fs::rename(&self.path, self.numbered(1))?;
        let f = OpenOptions::new().create(true).append(true).open(&self.path)?;
        self.out = BufWriter::with_capacity(64 * 1024, f);
        self.written = 0;
        Ok(())
    }

    /// Appends one frame (time in us since the epoch).
    pub fn write(&mut self, e: &Entry) -> std::io::Result<()> {
        let mut line = format_line(e, &self.iface);
        line.push('\n');
        if self.written > 0 && self.written + line.len() as u64 > self.max_bytes {
            self.rotate()?;
        }
        self.out.write_all(line.as_bytes())?;
        self.written += line.len() as u64;
        if self.last_flush.elapsed() >= Duration::from_millis(100) {
            self.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.last_flush = Instant::now();
        self.out.flush()
    }
}

impl Drop for RotatingLog {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// Where a recorder puts its frames.
pub enum LogSink {
    /// Kept in memory (for a tool that writes the file atomically at the end, and tests).
    Memory(Vec<Entry>),
    File(RotatingLog),
}

/// A shared handle on a recorder's sink; `none()` records nothing and costs nothing per
/// frame (no lock, no clock), so a shell whose recording is optional keeps one type.
#[derive(Clone)]
pub struct Recording(Option<Arc<Mutex<LogSink>>>);

impl Recording {
    pub fn none() -> Recording {
        Recording(None)
    }

    pub fn memory() -> Recording {
        Recording(Some(Arc::new(Mutex::new(LogSink::Memory(Vec::new())))))
    }

    pub fn file(log: RotatingLog) -> Recording {
        Recording(Some(Arc::new(Mutex::new(LogSink::File(log)))))
    }

    fn sink(&self) -> Option<std::sync::MutexGuard<'_, LogSink>> {
        self.0.as_ref().map(|m| m.lock().unwrap_or_else(|p| p.into_inner()))
    }

    fn push(&self, frame: &CanFrame) {
        let Some(mut sink) = self.sink() else { return };
        let e = Entry { t_us: epoch_us(), frame: *frame };
        match &mut *sink {
            LogSink::Memory(v) => v.push(e),
            // A full disk must not stop the bus: the frame is lost from the log only.
            LogSink::File(f) => {
                let _ = f.write(&e);
            }
        }
    }

    /// The frames recorded in memory so far (empty for a file sink or none).
    pub fn entries(&self) -> Vec<Entry> {
        match self.sink().as_deref() {
            Some(LogSink::Memory(v)) => v.clone(),
            _ => Vec::new(),
        }
    }

    pub fn flush(&self) -> std::io::Result<()> {
        match self.sink().as_deref_mut() {
            Some(LogSink::File(f)) => f.flush(),
            _ => Ok(()),
        }
    }
}

/// A backend whose traffic (both directions; not error frames) is recorded.
pub struct Recorded<B> {
    inner: B,
    rec: Recording,
}

impl<B> Recorded<B> {
    pub fn new(inner: B, rec: Recording) -> Recorded<B> {
        Recorded { inner, rec }
    }
    pub fn recording(&self) -> Recording {
        self.rec.clone()
    }
}

impl<B: CanBus> CanBus for Recorded<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.inner.send(frame)?;
        self.rec.push(frame);
        Ok(())
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        let r = self.inner.recv(timeout)?;
        if let Some(f) = r.as_ref().and_then(Received::frame) {
            self.rec.push(f);
        }
        Ok(r)
    }
    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
}

impl<B: AsyncCanBus> AsyncCanBus for Recorded<B> {
    async fn send(&self, frame: CanFrame) -> Result<(), BusError> {
        self.inner.send(frame).await?;
        self.rec.push(&frame);
        Ok(())
    }
    async fn recv(&self) -> Result<Received, BusError> {
        let r = self.inner.recv().await?;
        if let Some(f) = r.frame() {
            self.rec.push(f);
        }
        Ok(r)
    }
    fn try_send(&self, frame: &CanFrame) -> Result<(), BusError> {
        self.inner.try_send(frame)?;
        self.rec.push(frame);
        Ok(())
    }
    fn try_recv(&self) -> Option<Received> {
        let r = self.inner.try_recv()?;
        if let Some(f) = r.frame() {
            self.rec.push(f);
        }
        Some(r)
    }
    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
}

/// Sends the frames of a log with their original spacing, scaled by `speed` (2.0: twice as
/// fast); what arrives meanwhile is handed to `seen`. Returns the frames sent.
pub fn play<B: CanBus>(
    bus: &mut B,
    entries: &[Entry],
    speed: f64,
    mut seen: impl FnMut(Received),
) -> Result<usize, BusError> {
    let Some(first) = entries.first() else { return Ok(0) };
    let speed = if speed > 0.0 { speed } else { 1.0 };
    let start = bus.now_us();
    for e in entries {
        let due = start + (e.t_us.saturating_sub(first.t_us) as f64 / speed) as u64;
        loop {
            let now = bus.now_us();
            if now >= due {
                break;
            }
            if let Some(r) = bus.recv(Duration::from_micros(due - now))? {
                seen(r);
            }
        }
        bus.send(&e.frame)?;
    }
    Ok(entries.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canbus::Hub;

    #[test]
    fn both_directions_are_recorded_and_play_back_with_their_timing() {
        let hub = Hub::new(1_000_000);
        let mut peer = hub.port();
        let mut me = Recorded::new(hub.port(), Recording::memory());
        me.send(&CanFrame::new(0x601, &[0x40, 0x18, 0x10, 1, 0, 0, 0, 0]).unwrap()).unwrap();
        std::thread::sleep(Duration::from_millis(30));
        peer.send(&CanFrame::new(0x581, &[0x43, 0x18, 0x10, 1, 0x4D, 0, 0, 0]).unwrap()).unwrap();
        assert!(me.recv(Duration::from_millis(100)).unwrap().is_some());
        let log = me.recording().entries();
        assert_eq!(log.iter().map(|e| e.frame.id()).collect::<Vec<_>>(), vec![0x601, 0x581]);
        assert!(log[1].t_us - log[0].t_us >= 30_000);

        // The log back on the bus: same frames, same spacing (within the scheduler's slack).
        let mut player = hub.port();
        while peer.recv(Duration::ZERO).unwrap().is_some() {}
        let t0 = peer.now_us();
        assert_eq!(play(&mut player, &log, 1.0, |_| {}).unwrap(), 2);
        let a = peer.recv(Duration::from_secs(1)).unwrap().unwrap();
        let b = peer.recv(Duration::from_secs(1)).unwrap().unwrap();
        assert_eq!((a.frame().unwrap().id(), b.frame().unwrap().id()), (0x601, 0x581));
        assert!(b.at_us - a.at_us >= 29_000, "{}", b.at_us - a.at_us);
        assert!(peer.now_us() - t0 < 1_000_000);
    }

    #[test]
    fn a_file_log_rotates_and_keeps_every_line_readable() {
        let dir = std::env::temp_dir().join(format!("myohand-rot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bus.log");
        {
            let mut log = RotatingLog::create(&path, "vcan0", 1000, 3).unwrap();
            for i in 0..200u16 {
                log.write(&Entry {
                    t_us: 1_000_000 + i as u64,
                    frame: CanFrame::new(0x181, &i.to_le_bytes()).unwrap(),
                })
                .unwrap();
            }
        }
        let mut total = 0;
        for p in [path.clone(), dir.join("bus.log.1"), dir.join("bus.log.2"), dir.join("bus.log.3")] {
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(text.len() <= 1000, "{} is {} bytes", p.display(), text.len());
            total += crate::candump::parse(&text).unwrap().len();
        }
        assert!(!dir.join("bus.log.4").exists(), "only `keep` old files");
        assert!(total < 200 && total > 100, "the newest lines are kept: {total}");
        let newest = crate::candump::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(newest.last().unwrap().frame.data(), &199u16.to_le_bytes());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
