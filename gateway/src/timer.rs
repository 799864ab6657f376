//! A deadline exact to the microsecond, for the bus core's timers (the master heartbeat, SDO
//! and node timeouts, the coalesced reads).
//!
//! tokio's timers have a resolution of one millisecond (its timer wheel's tick, and the
//! millisecond timeout of the `epoll_wait` it parks in), so a heartbeat due at `t` went out
//! anywhere in `[t, t + 1 ms]` plus the wake-up: 0.6-1.0 ms of p99 jitter on an idle machine
//! (`benches/flood.rs`), before any load. A `timerfd` on `CLOCK_MONOTONIC` (the clock of
//! `std::time::Instant`, which tokio's is in a running gateway) wakes the reactor at the
//! deadline itself. tokio has no such timer, and none of the crates the project uses wraps
//! one for tokio: nix's `TimerFd` under tokio's `AsyncFd` is the thin piece here.
//!
//! Where the runtime's clock is paused (the fuzz targets that run the core in virtual time)
//! the real clock's timerfd would never agree with it: [`Deadline::on_tokio_clock`] keeps
//! tokio's sleep there, as it does where no timerfd can be had.

use std::pin::Pin;
use std::time::Duration;

use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use tokio::io::unix::AsyncFd;
use tokio::time::{Instant, Sleep};

/// tokio's `AsyncFd` takes an `AsRawFd`; nix's `TimerFd` gives an `AsFd`.
struct Fd(TimerFd);

impl std::os::fd::AsRawFd for Fd {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        use std::os::fd::AsFd;
        self.0.as_fd().as_raw_fd()
    }
}

enum Clock {
    /// A timerfd, and what it is armed for (none once it fired).
    Exact { fd: AsyncFd<Fd>, armed: Option<Instant> },
    /// tokio's sleep, and whether it fired since it was last armed.
    Tokio { sleep: Pin<Box<Sleep>>, fired: bool },
}

pub struct Deadline(Clock);

impl Deadline {
    /// A deadline on the real clock, exact to the microsecond (tokio's sleep where no timerfd
    /// can be had). Not armed yet.
    #[allow(unsafe_code)] // AsyncFd's registration of a descriptor it does not own
    pub fn new() -> Deadline {
        let fd = TimerFd::new(ClockId::CLOCK_MONOTONIC, TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC)
            .ok()
            // SAFETY: `Fd` owns the timerfd for as long as the `AsyncFd` holds it, and its
            // `as_raw_fd` always returns that descriptor.
            .and_then(|t| unsafe { AsyncFd::register_with_interest(Fd(t), tokio::io::Interest::READABLE) }.ok());
        match fd {
            Some(fd) => Deadline(Clock::Exact { fd, armed: None }),
            None => Deadline::on_tokio_clock(),
        }
    }

    /// A deadline on tokio's clock (with its millisecond resolution), for a runtime whose
    /// clock is paused.
    pub fn on_tokio_clock() -> Deadline {
        Deadline(Clock::Tokio { sleep: Box::pin(tokio::time::sleep(Duration::ZERO)), fired: true })
    }

    /// Whether this one is exact (a timerfd).
    pub fn is_exact(&self) -> bool {
        matches!(self.0, Clock::Exact { .. })
    }

    /// Arms it for `at`. Moving it later than it is armed for leaves it to fire early, once,
    /// unless `exact` is set (an early wake costs an empty turn of the loop; re-arming costs
    /// a system call, or for tokio's sleep a self-wake of the runtime).
    pub fn set(&mut self, at: Instant, exact: bool) {
        match &mut self.0 {
            Clock::Exact { fd, armed } => {
                if exact || armed.is_none_or(|a| at < a) {
                    // A zero value would disarm a timerfd: at least 1 ns.
                    let d = at.saturating_duration_since(Instant::now()).max(Duration::from_nanos(1));
                    let when = Expiration::OneShot(TimeSpec::from_duration(d));
                    if fd.get_ref().0.set(when, TimerSetTimeFlags::empty()).is_ok() {
                        *armed = Some(at);
                    } else {
                        // Never left unarmed (the core would stop keeping time): tokio's.
                        *self = Deadline::on_tokio_clock();
                        self.set(at, true);
                    }
                }
            }
            Clock::Tokio { sleep, fired } => {
                if exact || *fired || at < sleep.deadline() {
                    sleep.as_mut().reset(at);
                    *fired = false;
                }
            }
        }
    }

    /// Waits until it fires (or, for a timerfd, until a stale readiness says to look again:
    /// the caller's loop re-arms it either way).
    pub async fn fired(&mut self) {
        match &mut self.0 {
            Clock::Exact { fd, armed } => {
                if armed.is_none() {
                    return std::future::pending().await;
                }
                if let Ok(mut g) = fd.readable().await {
                    // Reads the expiry count. Cleared either way: a one-shot timer is
                    // readable again only on a new expiry, which makes a new edge.
                    let expired = g.get_inner().0.wait().is_ok();
                    g.clear_ready();
                    if expired {
                        *armed = None;
                    }
                }
            }
            Clock::Tokio { sleep, fired } => {
                if *fired {
                    return std::future::pending().await;
                }
                sleep.await;
                *fired = true;
            }
        }
    }
}

impl Default for Deadline {
    fn default() -> Self {
        Deadline::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The timerfd wakes the loop at its deadline, where tokio's sleep alone rounds it up to
    /// its next millisecond tick; measured against the real clock over many deadlines at
    /// sub-millisecond offsets (tokio's sleep alone was late by 1.2 ms at the median).
    #[tokio::test(flavor = "current_thread")]
    async fn fires_at_its_deadline_not_at_the_next_millisecond() {
        for (mut d, exact) in [(Deadline::new(), true), (Deadline::on_tokio_clock(), false)] {
            assert_eq!(d.is_exact(), exact);
            let mut late = vec![];
            for i in 0..40u64 {
                let at = Instant::now() + Duration::from_micros(300 + 17 * i);
                d.set(at, true);
                d.fired().await;
                let now = Instant::now();
                assert!(now >= at, "fired early by {:?}", at - now);
                late.push((now - at).as_micros() as u64);
            }
            late.sort();
            // The median: one scheduling delay of a busy CI machine may hit any single wake.
            if exact {
                assert!(late[20] < 300, "median lateness {} us", late[20]);
            } else {
                // The control: the resolution the timerfd is there for.
                assert!(late[20] >= 300, "tokio's sleep alone, median lateness {} us", late[20]);
            }
        }
    }

    /// Moved later without `exact`, it fires early once (at the old deadline), and the loop
    /// re-arms it; moved earlier, it fires at the new one. On both clocks.
    #[tokio::test(flavor = "current_thread")]
    async fn moved_later_fires_early_once_moved_earlier_fires_then() {
        for mut d in [Deadline::new(), Deadline::on_tokio_clock()] {
            let t0 = Instant::now();
            let ms = Duration::from_millis;
            d.set(t0 + ms(10), false);
            d.set(t0 + ms(50), false);
            d.fired().await;
            let e = t0.elapsed();
            assert!(e >= ms(10) && e < ms(40), "early, at the first deadline: {e:?}");
            d.set(t0 + ms(50), false);
            d.set(t0 + ms(30), false);
            d.fired().await;
            let e = t0.elapsed();
            assert!(e >= ms(30) && e < ms(48), "at the earlier one: {e:?}");
        }
    }

    /// Fired and not re-armed, it waits for ever (no busy loop on a spent deadline).
    #[tokio::test(flavor = "current_thread")]
    async fn a_spent_deadline_never_fires_again() {
        for mut d in [Deadline::new(), Deadline::on_tokio_clock()] {
            d.set(Instant::now() + Duration::from_millis(1), false);
            d.fired().await;
            let again = tokio::time::timeout(Duration::from_millis(30), d.fired()).await;
            assert!(again.is_err(), "fired twice");
        }
    }

    /// On a paused clock, tokio's sleep: the deadline passes at once in virtual time.
    #[tokio::test(flavor = "current_thread", start_paused = true)]
    async fn on_tokios_clock_it_holds_in_virtual_time() {
        let mut d = Deadline::on_tokio_clock();
        let t0 = Instant::now();
        d.set(t0 + Duration::from_secs(3600), false);
        d.fired().await;
        assert_eq!(Instant::now(), t0 + Duration::from_secs(3600));
    }
}
