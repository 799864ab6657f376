//! Two-site EMG to a signed command (the prototype's mapping, every constant tunable):
//! dead zone, full scale per channel, the stronger channel wins, a tie opens, optional
//! squared response for finer control at low effort.

/// EMG tuning (0x2200).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmgTuning {
    pub dead_close: u16,
    pub dead_open: u16,
    pub full_close: u16,
    pub full_open: u16,
    pub squared: bool,
    pub swap: bool,
}

fn scale(level: u16, dead: u16, full: u16) -> i32 {
    if level <= dead || full <= dead {
        return 0;
    }
    let x = (level.min(full) - dead) as i32 * 1000 / (full - dead) as i32;
    x.clamp(0, 1000)
}

/// The command in per mille: > 0 closes, < 0 opens, 0 holds.
pub fn command(close: u16, open: u16, t: &EmgTuning) -> i32 {
    let (close, open) = if t.swap { (open, close) } else { (close, open) };
    let c = scale(close, t.dead_close, t.full_close);
    let o = scale(open, t.dead_open, t.full_open);
    let (mag, sign) = if c > o {
        (c, 1)
    } else if o > 0 {
        (o, -1)
    } else {
        (0, 0)
    };
    let mag = if t.squared { mag * mag / 1000 } else { mag };
    sign * mag
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: EmgTuning =
        EmgTuning { dead_close: 80, dead_open: 80, full_close: 600, full_open: 500, squared: true, swap: false };

    #[test]
    fn below_the_dead_zones_nothing_moves() {
        assert_eq!(command(80, 79, &T), 0);
    }

    #[test]
    fn the_stronger_channel_wins_and_a_tie_opens() {
        assert!(command(600, 100, &T) > 0);
        assert!(command(100, 500, &T) < 0);
        // Both at full scale: a tie, which opens.
        assert_eq!(command(600, 500, &T), -1000);
    }

    #[test]
    fn full_scale_is_full_command_and_the_response_is_squared() {
        assert_eq!(command(600, 0, &T), 1000);
        assert_eq!(command(340, 0, &T), 250, "half effort -> quarter command");
        assert_eq!(command(340, 0, &EmgTuning { squared: false, ..T }), 500);
    }

    #[test]
    fn swapped_electrodes_swap_the_directions() {
        assert!(command(600, 0, &EmgTuning { swap: true, ..T }) < 0);
    }
}
