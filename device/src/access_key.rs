//! The access key (0x2F00): the prosthetist's key unlocks the writes the dictionary marks
//! `needs_unlock` for a time (sub 5, seconds), counts wrong keys (sub 4), and can be
//! changed (sub 3, 0 refused; stored in the persistent group). A manufacturer object, so
//! not in CiA 301; the lock is checked by the write pipeline and LSS's store.

use myohand_od::table::FACTORY_KEY;

use crate::abort::AbortCode;
use crate::values::Values;

/// The object.
pub const INDEX: u16 = 0x2F00;
/// The key is written here to unlock.
pub const SUB_ENTER: u8 = 1;
/// Reads 1 while unlocked.
pub const SUB_UNLOCKED: u8 = 2;
/// The key itself (0: the factory key).
pub const SUB_KEY: u8 = 3;
/// Wrong keys so far.
pub const SUB_FAILURES: u8 = 4;
/// How long an entered key holds, in seconds.
pub const SUB_TIMEOUT: u8 = 5;

/// The lock's state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AccessKey {
    unlocked_until_us: Option<u64>,
}

impl AccessKey {
    pub fn unlocked(&self) -> bool {
        self.unlocked_until_us.is_some()
    }

    /// Locks (a reset, or the time ran out).
    pub fn lock(&mut self) {
        self.unlocked_until_us = None;
    }

    /// A key entered at `now_us`: the right one unlocks for sub 5's time; a wrong one is
    /// counted in sub 4 and refused (CiA 301: cannot be stored).
    pub fn enter(&mut self, now_us: u64, values: &mut Values, key: u32) -> Result<(), AbortCode> {
        let stored = values.of::<INDEX, SUB_KEY>();
        let expected = if stored == 0 { FACTORY_KEY } else { stored };
        if key == expected {
            let timeout_s = values.of::<INDEX, SUB_TIMEOUT>() as u64;
            self.unlocked_until_us = Some(now_us + timeout_s * 1_000_000);
            Ok(())
        } else {
            let n = values.of::<INDEX, SUB_FAILURES>().saturating_add(1);
            values.set_of::<INDEX, SUB_FAILURES>(n);
            Err(AbortCode::CANNOT_STORE)
        }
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
            self.unlocked_until_us = None;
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
        assert_eq!(k.enter(0, &mut v, FACTORY_KEY ^ 1), Err(AbortCode::CANNOT_STORE));
        assert_eq!((k.unlocked(), v.of::<INDEX, SUB_FAILURES>()), (false, 1));
        assert_eq!(k.enter(1_000_000, &mut v, FACTORY_KEY), Ok(()));
        assert_eq!(k.deadline_us(), Some(61_000_000));
        k.handle_timeout(60_999_999);
        assert!(k.unlocked());
        k.handle_timeout(61_000_000);
        assert!(!k.unlocked());
        // A key of the prosthetist's own replaces the factory one.
        v.set_of::<INDEX, SUB_KEY>(1234);
        assert_eq!(k.enter(0, &mut v, FACTORY_KEY), Err(AbortCode::CANNOT_STORE));
        assert_eq!(k.enter(0, &mut v, 1234), Ok(()));
        assert_eq!(AccessKey::check_new_key(0), Err(AbortCode::INVALID_VALUE));
    }
}
