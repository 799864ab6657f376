//! Stall detection, the prototype's algorithm with every threshold tunable (0x2300):
//! ratio = 1000 R I / (cmd Vbat), evaluated above a minimum command; a stall when the ratio
//! and the current exceed their thresholds for the detection time; then the motor is off for
//! the short-stall time, and until the long-stall time it restarts only on a reversal or a
//! command stronger than the stall command by the restart factor.

/// Stall tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StallTuning {
    pub ratio_permille: f32,
    pub current_a: f32,
    pub detect_ms: f32,
    pub short_ms: f32,
    pub long_ms: f32,
    pub restart_factor: f32,
    pub min_command_permille: f32,
    pub resistance_ohm: f32,
}

/// The detector's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stall {
    over_ms: f32,
    /// Time since the stall, and the command then (signed per mille).
    since_ms: Option<f32>,
    command: f32,
}

/// What the detector allows now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StallState {
    Running,
    /// Motor forced off (1 in 0x2001:12).
    Short,
    /// Restart only on reversal or a stronger command (2).
    Long,
}

impl Stall {
    /// Updates with this tick's command (signed per mille), current and battery voltage;
    /// returns the state and whether a stall was just detected.
    pub fn update(&mut self, t: &StallTuning, cmd: f32, current_a: f32, vbat: f32, dt_ms: f32) -> (StallState, bool) {
        if let Some(since) = self.since_ms.as_mut() {
            *since += dt_ms;
            let since = *since;
            if since < t.short_ms {
                return (StallState::Short, false);
            }
            let reversal = cmd != 0.0 && cmd.signum() != self.command.signum();
            let stronger = cmd.abs() >= self.command.abs() * t.restart_factor;
            if since >= t.long_ms || reversal || stronger {
                self.since_ms = None;
                self.over_ms = 0.0;
            } else {
                return (StallState::Long, false);
            }
        }
        let ratio = if cmd.abs() > t.min_command_permille && vbat > 0.1 {
            // 1000 R I / (cmd Vbat), cmd as a fraction of full: 1000 = a blocked motor.
            1000.0 * t.resistance_ohm * current_a.abs() / (cmd.abs() / 1000.0 * vbat)
        } else {
            0.0
        };
        if ratio > t.ratio_permille && current_a.abs() > t.current_a {
            self.over_ms += dt_ms;
        } else {
            self.over_ms = 0.0;
        }
        if self.over_ms >= t.detect_ms {
            self.since_ms = Some(0.0);
            self.command = cmd;
            return (StallState::Short, true);
        }
        (StallState::Running, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: StallTuning = StallTuning {
        ratio_permille: 750.0,
        current_a: 1.5,
        detect_ms: 50.0,
        short_ms: 300.0,
        long_ms: 1000.0,
        restart_factor: 1.1,
        min_command_permille: 125.0,
        resistance_ohm: 0.65,
    };

    fn blocked(cmd: f32) -> f32 {
        // A blocked motor draws cmd Vbat / R.
        cmd / 1000.0 * 8.0 / 0.65
    }

    #[test]
    fn a_blocked_motor_is_detected_after_the_detection_time() {
        let mut s = Stall::default();
        for i in 0..49 {
            assert_eq!(s.update(&T, 800.0, blocked(800.0), 8.0, 1.0), (StallState::Running, false), "{i}");
        }
        assert_eq!(s.update(&T, 800.0, blocked(800.0), 8.0, 1.0), (StallState::Short, true));
    }

    #[test]
    fn a_free_running_motor_is_not_a_stall() {
        let mut s = Stall::default();
        for _ in 0..1000 {
            assert_eq!(s.update(&T, 800.0, 0.4, 8.0, 1.0).0, StallState::Running);
        }
    }

    #[test]
    fn after_the_short_stall_only_a_reversal_or_a_stronger_command_restarts() {
        let mut s = Stall::default();
        for _ in 0..50 {
            s.update(&T, 600.0, blocked(600.0), 8.0, 1.0);
        }
        for _ in 0..299 {
            assert_eq!(s.update(&T, 600.0, 0.0, 8.0, 1.0).0, StallState::Short);
        }
        assert_eq!(s.update(&T, 600.0, 0.0, 8.0, 1.0).0, StallState::Long);
        assert_eq!(s.update(&T, 640.0, 0.0, 8.0, 1.0).0, StallState::Long, "1.07x is not enough");
        assert_eq!(s.update(&T, 670.0, 0.0, 8.0, 1.0).0, StallState::Running, "1.1x restarts");
    }

    #[test]
    fn a_reversal_restarts_after_the_short_stall() {
        let mut s = Stall::default();
        for _ in 0..50 {
            s.update(&T, 600.0, blocked(600.0), 8.0, 1.0);
        }
        for _ in 0..300 {
            s.update(&T, 600.0, 0.0, 8.0, 1.0);
        }
        assert_eq!(s.update(&T, -300.0, 0.0, 8.0, 1.0).0, StallState::Running);
    }

    #[test]
    fn the_long_stall_ends_on_its_own() {
        let mut s = Stall::default();
        for _ in 0..50 {
            s.update(&T, 600.0, blocked(600.0), 8.0, 1.0);
        }
        for _ in 0..999 {
            assert_ne!(s.update(&T, 600.0, 0.0, 8.0, 1.0).0, StallState::Running);
        }
        assert_eq!(s.update(&T, 600.0, 0.0, 8.0, 1.0).0, StallState::Running);
    }

    #[test]
    fn below_the_minimum_command_or_with_no_battery_reading_nothing_counts() {
        // The prototype's rule: under 12.5 % the ratio is not judged, whatever the current
        // (a creeping grip's current says nothing of a block).
        let mut s = Stall::default();
        for _ in 0..200 {
            assert_eq!(s.update(&T, 100.0, 5.0, 8.0, 1.0), (StallState::Running, false));
        }
        for _ in 0..200 {
            assert_eq!(s.update(&T, 800.0, blocked(800.0), 0.05, 1.0), (StallState::Running, false));
        }
    }
}
