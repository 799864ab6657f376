//! The over-current trip's own test. The trip (`Drive::trip_ma`, the bridge's shunt into a
//! comparator that breaks the PWM) only ever acts when the current reading has failed, so
//! a trip that can no longer fire (an open shunt, a dead comparator or DAC, a break input
//! cut) would stay hidden until the day the reading fails too: then nothing holds the
//! limit. The test finds it at the next closing.
//!
//! Before a closing drive starts from rest, the hand puts out one tick of a test pulse
//! with the trip armed at half the least current the pulse draws into a rotor at rest (an
//! empty pack, the hottest winding at the top of its tolerance). A sound trip fires within
//! microseconds, so the rotor barely moves; the next tick keeps the drive off, which
//! re-arms it, and the closing ramps up as ever, two ticks late. A trip that did not fire
//! is a fault that holds until a reset: the hand refuses to close, and reports it.
//!
//! Sans-I/O: [`TripTest::tick`] takes what the tick decided and what the trip did, and
//! returns what the bridge does and what the test found.

/// The pulse's duty (per mille): at 7 V on a 0.65 ohm winding about 1 A, 50 mV on the
/// trip's 50 mohm shunt against a threshold of 18 mV (22 of the DAC's steps).
pub const PULSE_PERMILLE: i16 = 100;
/// Of the least current the pulse draws, the threshold (the comparator's offset and the
/// DAC's step are a few mV).
const THRESHOLD_FRACTION: f32 = 0.5;
/// The winding's resistance at most, of the declared: hot (`force::HOT_WINDING`), then the
/// tolerance of a production motor (20 %).
const RESISTANCE_HIGH: f32 = super::force::HOT_WINDING * 1.2;

/// The test's threshold (mA) for the pulse, at the pack's lowest working voltage (V) and the
/// declared winding resistance (ohm).
pub fn threshold_ma(v_low: f32, resistance_ohm: f32) -> u16 {
    let least_a = PULSE_PERMILLE as f32 / 1000.0 * v_low / (resistance_ohm * RESISTANCE_HIGH);
    (THRESHOLD_FRACTION * least_a * 1000.0).clamp(1.0, 60_000.0) as u16
}

/// What the bridge does this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// As the hand decided.
    Drive,
    /// The test pulse instead: this duty, the trip at this threshold (mA).
    Pulse { duty_permille: i16, trip_ma: u16 },
    /// Off (braked), whatever the hand decided: the trip re-arms.
    Off,
}

/// What the test found this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Passed,
    /// The trip did not fire: a fault until a reset.
    Failed,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TripTest {
    /// The pulse went out last tick: its verdict is due.
    pulsed: bool,
    failed: bool,
}

impl TripTest {
    /// The trip failed its test (since the last reset).
    pub fn failed(&self) -> bool {
        self.failed
    }

    /// One control tick. `starting`: the hand is about to close from rest (no drive last
    /// tick, the rotor stopped, a closing drive decided now); `tripped`: the trip fired
    /// during the last tick; `threshold_ma`: [`threshold_ma`] now.
    pub fn tick(&mut self, starting: bool, tripped: bool, threshold_ma: u16) -> (Action, Option<Outcome>) {
        if self.pulsed {
            self.pulsed = false;
            let outcome = if tripped { Outcome::Passed } else { Outcome::Failed };
            self.failed |= outcome == Outcome::Failed;
            return (Action::Off, Some(outcome));
        }
        if starting && !self.failed {
            self.pulsed = true;
            return (Action::Pulse { duty_permille: PULSE_PERMILLE, trip_ma: threshold_ma }, None);
        }
        (Action::Drive, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_start_pulses_then_the_trip_decides() {
        let mut t = TripTest::default();
        assert_eq!(t.tick(false, false, 300), (Action::Drive, None), "no start, no test");
        assert_eq!(t.tick(true, false, 300), (Action::Pulse { duty_permille: PULSE_PERMILLE, trip_ma: 300 }, None));
        assert_eq!(t.tick(true, true, 300), (Action::Off, Some(Outcome::Passed)), "fired: re-arm");
        assert!(!t.failed());
        assert_eq!(t.tick(false, false, 300), (Action::Drive, None));
        assert!(matches!(t.tick(true, false, 300).0, Action::Pulse { .. }), "every start from rest");
        assert_eq!(t.tick(true, false, 300), (Action::Off, Some(Outcome::Failed)), "did not fire");
        assert!(t.failed());
        for tripped in [false, true] {
            assert_eq!(t.tick(true, tripped, 300), (Action::Drive, None), "no pulse once failed");
            assert!(t.failed(), "latched");
        }
    }

    #[test]
    fn the_threshold_is_half_the_least_current_of_the_pulse() {
        // 7 V, 0.65 ohm: 0.7 V over 0.65 x 1.25 x 1.2 ohm is 717.9 mA, half of it 358.97,
        // rounded down.
        assert_eq!(threshold_ma(7.0, 0.65), 358);
        assert_eq!(threshold_ma(0.0, 0.65), 1, "never zero: a comparator at 0 fires on noise");
        // 0.9 V over 0.15 ohm, 6 A: half is 3 A, within a rounding.
        assert!((2999..=3000).contains(&threshold_ma(9.0, 0.1)));
    }

    proptest! {
        /// Whatever the ticks: a pulse is always followed by the drive off and a verdict,
        /// a verdict comes only after a pulse, and nothing pulses after a failure.
        #[test]
        fn every_pulse_gets_a_verdict_and_a_failure_stops_the_pulses(
            ticks in proptest::collection::vec((any::<bool>(), any::<bool>()), 1..200),
        ) {
            let mut t = TripTest::default();
            let mut last = Action::Drive;
            for (starting, tripped) in ticks {
                let was_failed = t.failed();
                let (a, o) = t.tick(starting, tripped, 400);
                if matches!(last, Action::Pulse { .. }) {
                    prop_assert_eq!(a, Action::Off);
                    prop_assert_eq!(o, Some(if tripped { Outcome::Passed } else { Outcome::Failed }));
                } else {
                    prop_assert_eq!(o, None);
                    prop_assert_eq!(matches!(a, Action::Pulse { .. }), starting && !was_failed);
                }
                last = a;
            }
        }
    }
}
