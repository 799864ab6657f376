//! The usage statistics (0x2700): counters the hand keeps in the persistent group, and
//! their reset by the prosthetist (sub 8, behind the access key).

use crate::values::Values;

/// The object.
pub const INDEX: u16 = 0x2700;
/// Writing 1 here resets the statistics.
pub const SUB_RESET: u8 = 8;

/// Zeroes the usage counters (subs 1-7). The store interval (sub 9) is a setting, and the
/// watchdog resets (sub 10) are the crash record a service visit reads: both are kept.
pub fn reset(values: &mut Values) {
    values.set_of::<INDEX, 1>(0);
    values.set_of::<INDEX, 2>(0);
    values.set_of::<INDEX, 3>(0);
    values.set_of::<INDEX, 4>(0);
    values.set_of::<INDEX, 5>(0);
    values.set_of::<INDEX, 6>(0);
    values.set_of::<INDEX, 7>(0);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reset_zeroes_the_counters_and_keeps_the_interval_and_the_crash_record() {
        let mut v = Values::defaults(5);
        let at = |v: &Values, s| v.lookup(INDEX, s).unwrap();
        for s in 1..=10 {
            v.set_at(INDEX, s, 40 + s as u32).unwrap();
        }
        reset(&mut v);
        assert_eq!((1..=10).map(|s| at(&v, s)).collect::<Vec<_>>(), [0, 0, 0, 0, 0, 0, 0, 48, 49, 50]);
    }
}
