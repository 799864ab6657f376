//! A fault injector for the virtual bus, in the manner of smoltcp's `FaultInjector`: frames
//! from chosen senders are dropped, corrupted (received as an error: no frame), duplicated or
//! delayed, with a seeded generator so that a failing run replays exactly. Two forms:
//! - in the deterministic runner (`myohand_sim::sim::Sim::set_faults`), on a sender's frames;
//! - as middleware over any bus backend ([`Faulty`]), on what one endpoint receives, plus a
//!   bus-off of that endpoint, switched at run time through its [`FaultControl`].
//!
//! A babbling node is a device of the simulator (`myohand_sim::sim::Babbler`).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use myohand_wire::CanFrame;

use crate::canbus::{AsyncCanBus, BusError, BusErrorKind, BusEvent, CanBus, Received};

/// Probabilities (0..1) and delay applied to every frame a faulty sender puts on the bus.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    pub drop: f64,
    pub corrupt: f64,
    pub duplicate: f64,
    /// Extra latency of every frame (us).
    pub delay_us: u64,
    pub seed: u64,
}

/// What happens to one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Deliver,
    Drop,
    /// Received as an error frame by everyone (the frame is lost, the error counted).
    Corrupt,
    Duplicate,
}

/// The injector's state (its generator and counters).
#[derive(Clone, Debug)]
pub struct Injector {
    pub faults: Faults,
    rng: fastrand::Rng,
    pub dropped: u64,
    pub corrupted: u64,
    pub duplicated: u64,
}

impl Injector {
    pub fn new(faults: Faults) -> Injector {
        Injector { faults, rng: fastrand::Rng::with_seed(faults.seed), dropped: 0, corrupted: 0, duplicated: 0 }
    }

    /// Reproducible for a seed: the same faults on every run of a scenario.
    fn uniform(&mut self) -> f64 {
        self.rng.f64()
    }

    /// Decides one frame's fate.
    pub fn fate(&mut self) -> Fate {
        let u = self.uniform();
        let f = self.faults;
        if u < f.drop {
            self.dropped += 1;
            Fate::Drop
        } else if u < f.drop + f.corrupt {
            self.corrupted += 1;
            Fate::Corrupt
        } else if u < f.drop + f.corrupt + f.duplicate {
            self.duplicated += 1;
            Fate::Duplicate
        } else {
            Fate::Deliver
        }
    }
}

#[derive(Debug)]
struct FaultState {
    injector: Injector,
    bus_off: bool,
    /// A bus-off or restart not yet reported to the endpoint's reader.
    announce: Option<BusErrorKind>,
}

/// The switches of a [`Faulty`] endpoint, shared with the test or tool that flips them.
#[derive(Clone, Debug)]
pub struct FaultControl(Arc<Mutex<FaultState>>);

impl FaultControl {
    pub fn new(faults: Faults) -> FaultControl {
        FaultControl(Arc::new(Mutex::new(FaultState {
            injector: Injector::new(faults),
            bus_off: false,
            announce: None,
        })))
    }

    fn state(&self) -> std::sync::MutexGuard<'_, FaultState> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// New probabilities (the generator keeps running).
    pub fn set_faults(&self, faults: Faults) {
        self.state().injector.faults = faults;
    }

    /// Puts the endpoint bus-off (it neither sends nor receives; its reader gets one
    /// `BusOff` event) or restarts it (one `Restarted` event).
    pub fn set_bus_off(&self, off: bool) {
        let mut s = self.state();
        if s.bus_off != off {
            s.bus_off = off;
            s.announce = Some(if off { BusErrorKind::BusOff } else { BusErrorKind::Restarted });
        }
    }

    /// Frames dropped, corrupted and duplicated so far.
    pub fn counters(&self) -> (u64, u64, u64) {
        let s = self.state();
        (s.injector.dropped, s.injector.corrupted, s.injector.duplicated)
    }
}

/// Fault injection over any bus backend (blocking or async), on what this endpoint receives.
pub struct Faulty<B> {
    inner: B,
    ctl: FaultControl,
    /// Frames decided on and waiting for their (delayed) delivery: (due us, event).
    held: Mutex<VecDeque<(u64, Received)>>,
}

impl<B> Faulty<B> {
    pub fn new(inner: B, faults: Faults) -> Faulty<B> {
        Faulty { inner, ctl: FaultControl::new(faults), held: Mutex::new(VecDeque::new()) }
    }

    /// Under switches shared with another endpoint (or a reopened one).
    pub fn with_control(inner: B, ctl: FaultControl) -> Faulty<B> {
        Faulty { inner, ctl, held: Mutex::new(VecDeque::new()) }
    }

    pub fn control(&self) -> FaultControl {
        self.ctl.clone()
    }

    pub fn into_inner(self) -> B {
        self.inner
    }

    fn held(&self) -> std::sync::MutexGuard<'_, VecDeque<(u64, Received)>> {
        self.held.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// What the endpoint's reader gets now, before anything new: an announcement, or a held
    /// event that is due at `now_us` (its due time otherwise).
    fn ready(&self, now_us: u64) -> Result<Option<Received>, Option<u64>> {
        {
            let mut s = self.ctl.state();
            if let Some(kind) = s.announce.take() {
                return Ok(Some(Received { at_us: now_us, event: BusEvent::Error(kind) }));
            }
            if s.bus_off {
                self.held().clear();
                return Err(None);
            }
        }
        let mut held = self.held();
        match held.front() {
            Some((due, _)) if *due <= now_us => Ok(held.pop_front().map(|(_, r)| r)),
            Some((due, _)) => Err(Some(*due)),
            None => Err(None),
        }
    }

    /// Decides the fate of one received event and holds the result for delivery.
    fn stage(&self, r: Received) {
        let mut s = self.ctl.state();
        if s.bus_off {
            return; // a bus-off controller hears nothing
        }
        let due = r.at_us + s.injector.faults.delay_us;
        let mut held = self.held();
        match r.event {
            BusEvent::Error(_) => held.push_back((due, r)),
            BusEvent::Frame(_) => match s.injector.fate() {
                Fate::Deliver => held.push_back((due, r)),
                Fate::Drop => {}
                Fate::Corrupt => {
                    held.push_back((due, Received { at_us: r.at_us, event: BusEvent::Error(BusErrorKind::Protocol) }))
                }
                Fate::Duplicate => {
                    held.push_back((due, r));
                    held.push_back((due, r));
                }
            },
        }
    }

    fn check_send(&self) -> Result<(), BusError> {
        if self.ctl.state().bus_off {
            Err(BusError::BusOff)
        } else {
            Ok(())
        }
    }
}

impl<B: CanBus> CanBus for Faulty<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.check_send()?;
        self.inner.send(frame)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        let end = self.inner.now_us() + timeout.as_micros() as u64;
        loop {
            let now = self.inner.now_us();
            let due = match self.ready(now) {
                Ok(r) => return Ok(r),
                Err(due) => due,
            };
            let wait_until = due.map_or(end, |d| d.min(end));
            match self.inner.recv(Duration::from_micros(wait_until.saturating_sub(now)))? {
                Some(r) => self.stage(r),
                None if self.inner.now_us() >= end => return Ok(self.ready(self.inner.now_us()).ok().flatten()),
                None => {}
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
}

impl<B: AsyncCanBus> AsyncCanBus for Faulty<B> {
    async fn send(&self, frame: CanFrame) -> Result<(), BusError> {
        self.check_send()?;
        self.inner.send(frame).await
    }

    fn try_send(&self, frame: &CanFrame) -> Result<(), BusError> {
        self.check_send()?;
        self.inner.try_send(frame)
    }

    async fn recv(&self) -> Result<Received, BusError> {
        loop {
            let now = self.inner.now_us();
            let due = match self.ready(now) {
                Ok(Some(r)) => return Ok(r),
                Ok(None) => continue,
                Err(due) => due,
            };
            // Wait for the next held event to be due, or for the bus (re-checking the
            // switches every 10 ms so a bus-off or restart is announced promptly).
            let wait = due.map_or(10_000, |d| d.saturating_sub(now).min(10_000));
            tokio::select! {
                r = self.inner.recv() => self.stage(r?),
                _ = tokio::time::sleep(Duration::from_micros(wait)) => {}
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fates_follow_their_probabilities_and_replay_with_the_seed() {
        let faults = Faults { drop: 0.1, corrupt: 0.05, duplicate: 0.2, delay_us: 0, seed: 42 };
        let mut a = Injector::new(faults);
        let mut b = Injector::new(faults);
        let n = 100_000;
        let fates: Vec<Fate> = (0..n).map(|_| a.fate()).collect();
        assert_eq!(fates, (0..n).map(|_| b.fate()).collect::<Vec<_>>(), "same seed, same run");
        let share = |f| fates.iter().filter(|x| **x == f).count() as f64 / n as f64;
        assert!((share(Fate::Drop) - 0.1).abs() < 0.01);
        assert!((share(Fate::Corrupt) - 0.05).abs() < 0.01);
        assert!((share(Fate::Duplicate) - 0.2).abs() < 0.01);
    }

    #[test]
    fn faulty_middleware_drops_corrupts_duplicates_and_goes_bus_off() {
        use crate::canbus::Hub;
        let hub = Hub::new(1_000_000);
        let mut tx = hub.port();
        let mut rx = Faulty::new(hub.port(), Faults { drop: 0.2, corrupt: 0.1, duplicate: 0.1, delay_us: 0, seed: 7 });
        let n = 2000;
        for i in 0..n {
            tx.send(&CanFrame::new(0x181, &(i as u16).to_le_bytes()).unwrap()).unwrap();
        }
        let got: Vec<Received> = std::iter::from_fn(|| rx.recv(Duration::ZERO).unwrap()).collect();
        let frames = got.iter().filter(|r| r.frame().is_some()).count() as u64;
        let errors = got.iter().filter(|r| r.event == BusEvent::Error(BusErrorKind::Protocol)).count() as u64;
        let (dropped, corrupted, duplicated) = rx.control().counters();
        assert_eq!(dropped + corrupted + (frames - duplicated), n, "every frame has one fate");
        assert_eq!(errors, corrupted);
        assert!(dropped > 300 && corrupted > 120 && duplicated > 120, "{dropped} {corrupted} {duplicated}");

        let ctl = rx.control();
        ctl.set_bus_off(true);
        assert!(matches!(rx.send(&CanFrame::new(0x1, &[]).unwrap()), Err(BusError::BusOff)));
        tx.send(&CanFrame::new(0x2, &[]).unwrap()).unwrap();
        let first = rx.recv(Duration::ZERO).unwrap().unwrap();
        assert_eq!(first.event, BusEvent::Error(BusErrorKind::BusOff));
        assert_eq!(rx.recv(Duration::from_millis(2)).unwrap(), None, "a bus-off endpoint hears nothing");
        ctl.set_bus_off(false);
        assert_eq!(rx.recv(Duration::ZERO).unwrap().unwrap().event, BusEvent::Error(BusErrorKind::Restarted));
        rx.send(&CanFrame::new(0x3, &[]).unwrap()).unwrap();
        assert_eq!(tx.recv(Duration::ZERO).unwrap().unwrap().frame().unwrap().id(), 0x3);
    }

    #[test]
    fn delayed_frames_arrive_late_and_in_order() {
        use crate::canbus::Hub;
        let hub = Hub::new(1_000_000);
        let mut tx = hub.port();
        let mut rx = Faulty::new(hub.port(), Faults { delay_us: 20_000, ..Faults::default() });
        let sent = rx.now_us();
        for i in 0..3u8 {
            tx.send(&CanFrame::new(0x100, &[i]).unwrap()).unwrap();
        }
        assert_eq!(rx.recv(Duration::from_millis(1)).unwrap(), None, "not yet");
        let r: Vec<Received> = (0..3).map(|_| rx.recv(Duration::from_secs(1)).unwrap().unwrap()).collect();
        assert!(rx.now_us() - sent >= 20_000);
        assert_eq!(r.iter().map(|r| r.frame().unwrap().data()[0]).collect::<Vec<_>>(), vec![0, 1, 2]);
    }
}
