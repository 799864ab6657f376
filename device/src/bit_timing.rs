//! CAN bit timing from a controller's clock: what a shell programs at start-up (the stored
//! LSS bit rate) and when LSS activates a new one (CiA 305). The sample point is the one
//! CiA 301 recommends (87.5 %), as near as the time quanta allow; the most quanta per bit
//! that fit the controller (finer resynchronisation) are taken.

use crate::node::LSS_BIT_RATES;

/// A nominal bit timing: `prescaler` clock cycles per time quantum; a bit is the sync
/// quantum, `seg1` (propagation + phase 1) and `seg2` (phase 2) quanta; the sample point is
/// after seg1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BitTiming {
    pub prescaler: u16,
    pub seg1: u16,
    pub seg2: u8,
    pub sjw: u8,
}

/// What a controller's nominal bit-timing registers hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    pub prescaler_max: u16,
    pub seg1_max: u16,
    pub seg2_max: u8,
    pub sjw_max: u8,
}

/// The STM32G4's FDCAN (nominal phase): NBRP 1-512, NTSEG1 1-256 (255 here: the `fdcan`
/// crate takes it as a `u8`), NTSEG2 1-128, NSJW 1-128.
pub const FDCAN: Limits = Limits { prescaler_max: 512, seg1_max: 255, seg2_max: 128, sjw_max: 128 };

/// Fewest quanta per bit: below this the sample point cannot be placed near 87.5 %.
const MIN_QUANTA: u32 = 8;
/// Resynchronisation jump width, in quanta, at most (and at most seg2).
const SJW: u8 = 4;

impl BitTiming {
    pub fn quanta(&self) -> u32 {
        1 + self.seg1 as u32 + self.seg2 as u32
    }

    pub fn bit_rate(&self, clock_hz: u32) -> u32 {
        clock_hz / (self.prescaler as u32 * self.quanta())
    }

    /// Sample point in per mille of the bit.
    pub fn sample_point_permille(&self) -> u32 {
        (1 + self.seg1 as u32) * 1000 / self.quanta()
    }

    /// The timing for `kbit` kbit/s from `clock_hz`; `None` when no prescaler gives the rate
    /// exactly within `limits`.
    pub fn for_rate(clock_hz: u32, kbit: u16, limits: Limits) -> Option<BitTiming> {
        let rate = kbit as u32 * 1000;
        if rate == 0 {
            return None;
        }
        (1..=limits.prescaler_max as u32).find_map(|prescaler| {
            let per_bit = prescaler.checked_mul(rate)?;
            if clock_hz % per_bit != 0 {
                return None;
            }
            let quanta = clock_hz / per_bit;
            if quanta < MIN_QUANTA {
                return None;
            }
            // Phase 2 is 12.5 % of the bit, rounded to the nearest quantum.
            let seg2 = ((quanta * 125 + 500) / 1000).max(1);
            let seg1 = quanta - 1 - seg2;
            if seg2 > limits.seg2_max as u32 || seg1 > limits.seg1_max as u32 || seg1 < 1 {
                return None;
            }
            let sjw = (seg2 as u8).min(SJW).min(limits.sjw_max);
            Some(BitTiming { prescaler: prescaler as u16, seg1: seg1 as u16, seg2: seg2 as u8, sjw })
        })
    }
}

/// Every bit rate of the LSS table (CiA 305) this clock gives on this controller, exactly.
pub fn supported(clock_hz: u32, limits: Limits) -> impl Iterator<Item = (u16, BitTiming)> {
    LSS_BIT_RATES.into_iter().flatten().filter_map(move |k| BitTiming::for_rate(clock_hz, k, limits).map(|t| (k, t)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn one_megabit_from_24_mhz_is_24_quanta_sampled_at_87_5_percent() {
        let t = BitTiming::for_rate(24_000_000, 1000, FDCAN).unwrap();
        assert_eq!(t, BitTiming { prescaler: 1, seg1: 20, seg2: 3, sjw: 3 });
        assert_eq!(t.sample_point_permille(), 875);
    }

    #[test]
    fn every_lss_rate_is_reachable_from_the_boards_24_mhz() {
        let rates: Vec<u16> = supported(24_000_000, FDCAN).map(|(k, _)| k).collect();
        assert_eq!(rates, [1000, 800, 500, 250, 125, 50, 20, 10]);
        let t800 = BitTiming::for_rate(24_000_000, 800, FDCAN).unwrap();
        assert_eq!((t800.prescaler, t800.quanta()), (1, 30));
    }

    #[test]
    fn a_rate_the_clock_cannot_give_exactly_is_refused() {
        assert_eq!(BitTiming::for_rate(24_000_000, 0, FDCAN), None);
        assert_eq!(BitTiming::for_rate(7_000_000, 1000, FDCAN), None, "7 quanta at most");
        assert_eq!(BitTiming::for_rate(24_000_000, 7, FDCAN), None);
    }

    proptest! {
        #[test]
        fn a_timing_found_is_exact_within_limits_and_samples_near_87_5_percent(
            mhz in 8u32..=170,
            rate in proptest::sample::select(vec![10u16, 20, 50, 125, 250, 500, 800, 1000]),
        ) {
            let clock = mhz * 1_000_000;
            if let Some(t) = BitTiming::for_rate(clock, rate, FDCAN) {
                prop_assert_eq!(t.bit_rate(clock), rate as u32 * 1000);
                prop_assert_eq!(clock % (t.prescaler as u32 * t.quanta()), 0);
                prop_assert!((1..=512).contains(&t.prescaler) && (1..=255).contains(&t.seg1));
                prop_assert!((1..=128).contains(&t.seg2) && t.sjw >= 1 && t.sjw <= t.seg2);
                // As near 87.5 % as whole quanta allow: within half a quantum.
                let sp = t.sample_point_permille() as i64;
                let half_quantum = 1000 / (2 * t.quanta() as i64) + 1;
                prop_assert!((sp - 875).abs() <= half_quantum, "sample point {} for {:?}", sp, t);
            }
        }
    }
}
