//! A fault injector for the virtual bus, in the manner of smoltcp's `FaultInjector`: frames
//! from chosen senders are dropped, corrupted (received as an error: no frame), duplicated or
//! delayed, with a seeded generator so that a failing run replays exactly. A babbling node
//! and a bus-off endpoint are devices and `VirtualBus::set_bus_off`.

use myohand_device::CanFrame;

use crate::sim::Device;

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
    rng: u64,
    pub dropped: u64,
    pub corrupted: u64,
    pub duplicated: u64,
}

impl Injector {
    pub fn new(faults: Faults) -> Injector {
        Injector { faults, rng: faults.seed ^ 0x9E37_79B9_7F4A_7C15, dropped: 0, corrupted: 0, duplicated: 0 }
    }

    fn uniform(&mut self) -> f64 {
        // xorshift64*: small, fast, reproducible.
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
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

/// A babbling node: floods one identifier as fast as the bus lets it.
pub struct Babbler {
    pub frame: CanFrame,
    pub from_us: u64,
    pub until_us: u64,
    now_us: u64,
    /// One frame per wake-up (every 100 us: faster than a frame crosses a 1 Mbit/s bus).
    ready: bool,
}

impl Babbler {
    pub fn new(id: u16, from_us: u64, until_us: u64) -> Babbler {
        Babbler { frame: CanFrame::new(id, &[0xFF; 8]).expect("valid id"), from_us, until_us, now_us: 0, ready: false }
    }
}

impl Device for Babbler {
    fn handle_frame(&mut self, _now_us: u64, _frame: &CanFrame) {}
    fn handle_timeout(&mut self, now_us: u64) {
        self.now_us = now_us;
        self.ready = now_us >= self.from_us && now_us < self.until_us;
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        std::mem::take(&mut self.ready).then_some(self.frame)
    }
    fn poll_timeout(&self) -> Option<u64> {
        // Wake every 100 us while babbling: always a frame queued, so the bus stays saturated.
        if self.now_us < self.from_us {
            Some(self.from_us)
        } else if self.now_us < self.until_us {
            Some(self.now_us + 100)
        } else {
            None
        }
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
}
