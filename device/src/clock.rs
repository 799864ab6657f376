//! The control loop's time base, sans-I/O: a free-running tick counter (the MCU's SysTick
//! exception increments it, one a millisecond) turned into the `now_us` every service takes.
//!
//! The counter is read, never reset: the ticks since the last read are the wrapping
//! difference of two readings, so none is lost when the loop runs late (a flash page erase
//! stalls it for tens of ms: the next read counts all of them, where a polled SysTick
//! COUNTFLAG says only "at least one") and the count may wrap (2^32 ms, 49.7 days of use) with
//! time still going forward.

/// The loop's view of the tick counter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickClock {
    last: u32,
    now_us: u64,
    tick_us: u64,
    /// The most ticks one read has seen at once: how late the loop ran (1 when on time).
    pub worst_late_ticks: u32,
}

impl TickClock {
    /// A clock whose counter reads `start` now, at time 0.
    pub const fn new(start: u32, tick_us: u64) -> TickClock {
        TickClock { last: start, now_us: 0, tick_us, worst_late_ticks: 0 }
    }

    /// Takes a reading of the counter: the ticks since the last one (0: no tick is due yet)
    /// and the time now.
    pub fn read(&mut self, counter: u32) -> (u32, u64) {
        let ticks = counter.wrapping_sub(self.last);
        self.last = counter;
        self.now_us += ticks as u64 * self.tick_us;
        self.worst_late_ticks = self.worst_late_ticks.max(ticks);
        (ticks, self.now_us)
    }

    pub fn now_us(&self) -> u64 {
        self.now_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ticks_are_counted_across_the_counters_wrap_and_none_is_lost_when_late() {
        let mut c = TickClock::new(u32::MAX - 2, 1000);
        assert_eq!(c.read(u32::MAX - 2), (0, 0), "nothing due");
        assert_eq!(c.read(u32::MAX - 1), (1, 1000));
        // Across the wrap: MAX-1 -> 1 is three ticks (MAX, 0, 1).
        assert_eq!(c.read(1), (3, 4000));
        // A loop 40 ticks late (a page erase): all 40 counted, and said.
        assert_eq!(c.read(41), (40, 44_000));
        assert_eq!(c.worst_late_ticks, 40);
        assert_eq!(c.now_us(), 44_000);
    }

    proptest! {
        /// Whatever the start and the steps between reads (each under 2^31 ticks), the time is
        /// the ticks counted times the tick, and never goes back.
        #[test]
        fn time_is_the_ticks_counted_whatever_the_start_and_the_wraps(
            start in any::<u32>(),
            steps in proptest::collection::vec(0u32..1 << 31, 1..50),
        ) {
            let mut c = TickClock::new(start, 1000);
            let (mut counter, mut total, mut prev) = (start, 0u64, 0u64);
            for s in steps {
                counter = counter.wrapping_add(s);
                total += s as u64;
                let (ticks, now) = c.read(counter);
                prop_assert_eq!(ticks, s);
                prop_assert_eq!(now, total * 1000);
                prop_assert!(now >= prev);
                prev = now;
            }
        }
    }
}
