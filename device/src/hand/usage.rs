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
    for s in 1..=7 {
        values.set_at(INDEX, s, 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reset_zeroes_the_counters_and_keeps_the_interval_and_the_crash_record() {
        let mut v = Values::defaults(5);
        for s in 1..=7 {
            v.set_at(INDEX, s, 40 + s as u32);
        }
        v.set_at(INDEX, 9, 600);
        v.set_at(INDEX, 10, 3);
        reset(&mut v);
        assert_eq!((1..=7).map(|s| v.at(INDEX, s)).collect::<Vec<_>>(), [0; 7]);
        assert_eq!((v.at(INDEX, 9), v.at(INDEX, 10)), (600, 3));
    }
}
