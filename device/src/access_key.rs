//! The access key (0x2F00), two roles: the prosthetist's key unlocks the writes the
//! dictionary marks [`Lock::Prosthetist`], the manufacturer's also the unit's calibration
//! ([`Lock::Manufacturer`]), for a time (sub 5, seconds). Wrong keys are counted (sub 4);
//! each key can be changed by its holder (sub 3, sub 7; 0 refused, stored in the persistent
//! group). A manufacturer object, so not in CiA 301; the lock is checked by the write
//! pipeline and LSS's store. A key that is both (a prosthetist who set the manufacturer's)
//! opens the prosthetist's level only: the prosthetist's key cannot probe the other.
//!
//! Wrong keys are throttled: after [`FREE_TRIES`] in a row (sub 6, kept in the persistent
//! group so that a reset does not lift it), each try must wait [`wait_after`] the last wrong
//! one (1 s, doubling, at most [`MAX_WAIT_US`]), counted from the boot after a reset; a try
//! sooner is refused unexamined (0x08000022). A brute force of the 32-bit key over the bus
//! then needs about 2^31 tries at the ceiling: 4,000 years (docs/safety.md).

use myohand_od::table::{FACTORY_KEY, MANUFACTURER_FACTORY_KEY};
use myohand_od::Lock;

use crate::abort::AbortCode;
use crate::values::Values;

/// The object.
pub const INDEX: u16 = 0x2F00;
/// The key is written here to unlock.
pub const SUB_ENTER: u8 = 1;
/// Reads the level unlocked: 0 none, 1 the prosthetist's, 2 the manufacturer's.
pub const SUB_UNLOCKED: u8 = 2;
/// The key itself (0: the factory key).
pub const SUB_KEY: u8 = 3;
/// Wrong keys so far.
pub const SUB_FAILURES: u8 = 4;
/// How long an entered key holds, in seconds.
pub const SUB_TIMEOUT: u8 = 5;
/// Wrong keys in a row (persistent).
pub const SUB_STREAK: u8 = 6;
/// The manufacturer's key (0: its factory key).
pub const SUB_MANUFACTURER_KEY: u8 = 7;

/// Wrong keys in a row that are tried at once; each after them waits.
pub const FREE_TRIES: u32 = 3;
/// The longest wait between two tries.
pub const MAX_WAIT_US: u64 = 60_000_000;

/// How long a try must wait after `streak` wrong keys in a row: none for the first
/// [`FREE_TRIES`], then 1 s, 2 s, 4 s ... [`MAX_WAIT_US`].
pub fn wait_after(streak: u32) -> u64 {
    if streak < FREE_TRIES {
        return 0;
    }
    let doublings = (streak - FREE_TRIES).min(16);
    (1_000_000u64 << doublings).min(MAX_WAIT_US)
}

/// What a wrong key did to the throttle: the hand reports its start with an EMCY.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// The key was tried and is wrong; `throttled` from now on (the streak reached
    /// [`FREE_TRIES`] with it).
    Wrong { streak: u32, throttled: bool },
    /// Too soon after the last wrong one: not tried.
    TooSoon,
}

impl Refusal {
    pub fn abort(self) -> AbortCode {
        match self {
            Refusal::Wrong { .. } => AbortCode::CANNOT_STORE,
            Refusal::TooSoon => AbortCode::DEVICE_STATE,
        }
    }
}

/// The lock's state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AccessKey {
    unlocked_until_us: Option<u64>,
    /// The level the entered key opened.
    level: Lock,
    /// No key is tried before this (the throttle).
    next_try_us: u64,
}

impl AccessKey {
    pub fn unlocked(&self) -> bool {
        self.unlocked_until_us.is_some()
    }

    /// The level open now ([`Lock::Open`] when locked).
    pub fn level(&self) -> Lock {
        if self.unlocked() {
            self.level
        } else {
            Lock::Open
        }
    }

    /// Whether a write that needs `lock` may go ahead.
    pub fn opens(&self, lock: Lock) -> bool {
        lock <= self.level()
    }

    /// Locks (a reset, or the time ran out).
    pub fn lock(&mut self) {
        self.unlocked_until_us = None;
        self.level = Lock::Open;
    }

    /// At a boot (power-on or reset, the values loaded): locked, and a throttle that was on
    /// counts its wait again from now.
    pub fn boot(&mut self, now_us: u64, values: &Values) {
        self.lock();
        self.next_try_us = now_us + wait_after(values.of::<INDEX, SUB_STREAK>());
    }

    /// A key entered at `now_us`: the right one (the prosthetist's, else the manufacturer's)
    /// unlocks its level for sub 5's time and ends the streak; a wrong one is counted in sub 4 and sub 6 and refused (CiA 301: cannot be
    /// stored); one before the throttle's wait is over is refused untried. Whether the
    /// persistent group changed (to be staged) comes back with the outcome.
    pub fn enter(&mut self, now_us: u64, values: &mut Values, key: u32) -> (Result<(), Refusal>, bool) {
        if now_us < self.next_try_us {
            return (Err(Refusal::TooSoon), false);
        }
        let or_factory = |stored: u32, factory: u32| if stored == 0 { factory } else { stored };
        let prosthetist = or_factory(values.of::<INDEX, SUB_KEY>(), FACTORY_KEY);
        let manufacturer = or_factory(values.of::<INDEX, SUB_MANUFACTURER_KEY>(), MANUFACTURER_FACTORY_KEY);
        let streak = values.of::<INDEX, SUB_STREAK>();
        let level = if key == prosthetist {
            Some(Lock::Prosthetist)
        } else if key == manufacturer {
            Some(Lock::Manufacturer)
        } else {
            None
        };
        if let Some(level) = level {
            let timeout_s = values.of::<INDEX, SUB_TIMEOUT>() as u64;
            self.unlocked_until_us = Some(now_us + timeout_s * 1_000_000);
            self.level = level;
            values.set_of::<INDEX, SUB_STREAK>(0);
            (Ok(()), streak != 0)
        } else {
            let n = values.of::<INDEX, SUB_FAILURES>().saturating_add(1);
            values.set_of::<INDEX, SUB_FAILURES>(n);
            // Staged while the wait still grows: past the ceiling, a stored streak that says
            // "at the ceiling" is all a reset needs, and a brute force cannot wear the memory
            // out with wrong keys and resets.
            let stage = wait_after(streak) < MAX_WAIT_US;
            let streak = streak.saturating_add(1);
            values.set_of::<INDEX, SUB_STREAK>(streak);
            self.next_try_us = now_us + wait_after(streak);
            (Err(Refusal::Wrong { streak, throttled: streak == FREE_TRIES }), stage)
        }
    }

    /// Whether wrong keys are being throttled (the EMCY stays active while they are).
    pub fn throttled(values: &Values) -> bool {
        values.of::<INDEX, SUB_STREAK>() >= FREE_TRIES
    }

    /// A new key: 0 is refused (it would mean the factory key).
    pub fn check_new_key(key: u32) -> Result<(), AbortCode> {
        if key == 0 {
            Err(AbortCode::INVALID_VALUE)
        } else {
            Ok(())
        }
    }

    /// Locks again once the time has run out.
    pub fn handle_timeout(&mut self, now_us: u64) {
        if self.unlocked_until_us.is_some_and(|t| now_us >= t) {
            self.lock();
        }
    }

    pub fn deadline_us(&self) -> Option<u64> {
        self.unlocked_until_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_key_unlocks_for_its_time_and_a_wrong_one_is_counted() {
        let mut v = Values::defaults(5);
        v.set_of::<INDEX, SUB_TIMEOUT>(60);
        let mut k = AccessKey::default();
        assert_eq!(k.enter(0, &mut v, FACTORY_KEY ^ 1).0, Err(Refusal::Wrong { streak: 1, throttled: false }));
        assert_eq!((k.unlocked(), v.of::<INDEX, SUB_FAILURES>()), (false, 1));
        assert_eq!(k.enter(1_000_000, &mut v, FACTORY_KEY), (Ok(()), true), "the streak ends: stage it");
        assert_eq!(k.deadline_us(), Some(61_000_000));
        k.handle_timeout(60_999_999);
        assert!(k.unlocked());
        k.handle_timeout(61_000_000);
        assert!(!k.unlocked());
        // A key of the prosthetist's own replaces the factory one.
        v.set_of::<INDEX, SUB_KEY>(1234);
        assert_eq!(k.enter(0, &mut v, FACTORY_KEY).0.map_err(Refusal::abort), Err(AbortCode::CANNOT_STORE));
        assert_eq!(k.enter(0, &mut v, 1234).0, Ok(()));
        assert_eq!(AccessKey::check_new_key(0), Err(AbortCode::INVALID_VALUE));
    }

    #[test]
    fn each_key_opens_its_own_level_and_the_prosthetists_cannot_open_the_calibration() {
        let mut v = Values::defaults(5);
        let mut k = AccessKey::default();
        assert_eq!((k.level(), k.opens(Lock::Open), k.opens(Lock::Prosthetist)), (Lock::Open, true, false));
        assert_eq!(k.enter(0, &mut v, FACTORY_KEY).0, Ok(()));
        assert_eq!(k.level(), Lock::Prosthetist);
        assert!(k.opens(Lock::Prosthetist) && !k.opens(Lock::Manufacturer));
        assert_eq!(k.enter(0, &mut v, MANUFACTURER_FACTORY_KEY).0, Ok(()));
        assert!(k.opens(Lock::Manufacturer) && k.opens(Lock::Prosthetist), "the manufacturer's opens both");
        k.lock();
        assert_eq!(k.level(), Lock::Open);
        // Each holder's own key replaces its factory key; the old one is a wrong key.
        v.set_of::<INDEX, SUB_MANUFACTURER_KEY>(77);
        assert!(matches!(k.enter(0, &mut v, MANUFACTURER_FACTORY_KEY).0, Err(Refusal::Wrong { .. })));
        assert_eq!(k.enter(0, &mut v, 77).0, Ok(()));
        assert_eq!(k.level(), Lock::Manufacturer);
        // A prosthetist who set the manufacturer's key as theirs gets their own level only.
        v.set_of::<INDEX, SUB_KEY>(77);
        assert_eq!(k.enter(0, &mut v, 77).0, Ok(()));
        assert_eq!(k.level(), Lock::Prosthetist);
        // The time runs out for both levels alike.
        v.set_of::<INDEX, SUB_KEY>(0);
        assert_eq!(k.enter(0, &mut v, 77).0, Ok(()));
        k.handle_timeout(k.deadline_us().unwrap());
        assert_eq!(k.level(), Lock::Open);
    }

    #[test]
    fn wrong_keys_in_a_row_wait_longer_each_time_even_across_a_reset() {
        let mut v = Values::defaults(5);
        let mut k = AccessKey::default();
        let s = 1_000_000;
        // Three tried at once; the third starts the throttle.
        assert_eq!(k.enter(0, &mut v, 1).0, Err(Refusal::Wrong { streak: 1, throttled: false }));
        assert_eq!(k.enter(0, &mut v, 2).0, Err(Refusal::Wrong { streak: 2, throttled: false }));
        assert_eq!(k.enter(0, &mut v, 3).0, Err(Refusal::Wrong { streak: 3, throttled: true }));
        assert!(AccessKey::throttled(&v));
        // Then 1 s: sooner, even the right key is not tried (and nothing is counted).
        assert_eq!(k.enter(s - 1, &mut v, FACTORY_KEY), (Err(Refusal::TooSoon), false));
        assert_eq!(v.of::<INDEX, SUB_FAILURES>(), 3);
        assert_eq!(k.enter(s, &mut v, 4).0, Err(Refusal::Wrong { streak: 4, throttled: false }));
        // 2 s after that one.
        assert_eq!(k.enter(3 * s - 1, &mut v, FACTORY_KEY).0, Err(Refusal::TooSoon));
        // A reset: the streak is kept (persistent), and the wait counts from the boot.
        let mut k = AccessKey::default();
        k.boot(10 * s, &v);
        assert_eq!(k.enter(10 * s, &mut v, FACTORY_KEY).0, Err(Refusal::TooSoon), "a reset does not lift it");
        assert_eq!(k.enter(12 * s, &mut v, FACTORY_KEY), (Ok(()), true));
        assert!(!AccessKey::throttled(&v) && v.of::<INDEX, SUB_STREAK>() == 0);
        // At the ceiling, a wrong key is not staged any more (the stored streak already says
        // "the ceiling").
        let mut v = Values::defaults(5);
        let mut k = AccessKey::default();
        let mut staged = 0;
        let mut t = 0;
        for _ in 0..100 {
            let (r, stage) = k.enter(t, &mut v, 1);
            assert!(matches!(r, Err(Refusal::Wrong { .. })));
            staged += stage as u32;
            t += MAX_WAIT_US;
        }
        assert_eq!(staged, FREE_TRIES + 6, "staged until the stored streak reached the ceiling, then not");
        assert_eq!(wait_after(v.of::<INDEX, SUB_STREAK>()), MAX_WAIT_US);
        // The ceiling.
        assert_eq!(wait_after(FREE_TRIES + 5), 32 * s);
        assert_eq!(wait_after(FREE_TRIES + 6), MAX_WAIT_US);
        assert_eq!(wait_after(u32::MAX), MAX_WAIT_US);
        assert_eq!(Refusal::TooSoon.abort(), AbortCode::DEVICE_STATE);
    }
}
