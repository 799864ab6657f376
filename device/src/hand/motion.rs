//! Motion shaping: slew limits on acceleration and deceleration, applied through zero when
//! the direction reverses (the prototype jumped across zero), and soft end stops.

/// Moves `current` towards `target` (both per mille, signed) by at most the acceleration
/// limit when the magnitude grows and the deceleration limit when it shrinks, per `dt_ms`.
/// A reversal decelerates to zero first. Limits are per mille per 10 ms.
pub fn slew(current: f32, target: f32, accel: f32, decel: f32, dt_ms: f32) -> f32 {
    let up = accel * dt_ms / 10.0;
    let down = decel * dt_ms / 10.0;
    if current == 0.0 || current.signum() == target.signum() && target != 0.0 {
        if target.abs() > current.abs() {
            // Growing in the same direction (or starting from rest).
            let step = up.min(target.abs() - current.abs());
            current + step * target.signum()
        } else {
            let step = down.min(current.abs() - target.abs());
            current - step * current.signum()
        }
    } else {
        // Reversal or stop: decelerate towards zero, never jump across it.
        let step = down.min(current.abs());
        current - step * current.signum()
    }
}

/// Speed factor near an end stop: 1 outside the zone, down to `floor` at the stop.
pub fn end_stop_factor(distance_deg: f32, zone_deg: f32, floor: f32) -> f32 {
    if zone_deg <= 0.0 || distance_deg >= zone_deg {
        1.0
    } else if distance_deg <= 0.0 {
        0.0
    } else {
        floor + (1.0 - floor) * distance_deg / zone_deg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acceleration_is_limited_per_10_ms() {
        let mut d = 0.0;
        for _ in 0..10 {
            d = slew(d, 1000.0, 35.0, 50.0, 1.0);
        }
        assert!((d - 35.0).abs() < 1e-3);
    }

    #[test]
    fn a_reversal_goes_through_zero_at_the_deceleration_limit() {
        let mut d = 500.0;
        let mut seen_zero = false;
        for _ in 0..200 {
            let next = slew(d, -500.0, 35.0, 50.0, 1.0);
            assert!((next - d).abs() <= 5.0 + 1e-3, "at most 50 per 10 ms");
            if next == 0.0 {
                seen_zero = true;
            }
            assert!(!(d > 0.0 && next < 0.0), "never jumps across zero");
            d = next;
        }
        assert!(seen_zero);
        assert!(d < 0.0);
    }

    #[test]
    fn the_speed_ramps_down_into_an_end_stop() {
        assert_eq!(end_stop_factor(5.0, 3.0, 0.2), 1.0);
        assert!((end_stop_factor(1.5, 3.0, 0.2) - 0.6).abs() < 1e-6);
        assert_eq!(end_stop_factor(0.0, 3.0, 0.2), 0.0);
    }

    #[test]
    fn a_ramp_lands_on_its_target_neither_past_nor_short() {
        // Steps that do not divide the distance: the last one is cut to the target.
        assert_eq!(slew(995.0, 1000.0, 100.0, 50.0, 1.0), 1000.0, "rising");
        assert_eq!(slew(-995.0, -1000.0, 100.0, 50.0, 1.0), -1000.0, "rising, opening");
        assert_eq!(slew(502.0, 500.0, 100.0, 50.0, 1.0), 500.0, "falling");
        assert_eq!(slew(-502.0, -500.0, 100.0, 50.0, 1.0), -500.0, "falling, opening");
        assert_eq!(slew(3.0, -500.0, 100.0, 50.0, 1.0), 0.0, "a reversal stops at zero first");
    }

    #[test]
    fn the_limits_scale_with_the_tick() {
        assert_eq!(slew(0.0, 1000.0, 35.0, 50.0, 10.0), 35.0, "35 per mille in one 10 ms tick");
        assert_eq!(slew(0.0, 1000.0, 35.0, 50.0, 2.0), 7.0);
        assert_eq!(slew(500.0, 0.0, 35.0, 50.0, 10.0), 450.0, "50 per mille down in 10 ms");
        assert_eq!(slew(500.0, 0.0, 35.0, 50.0, 2.0), 490.0);
    }
}
