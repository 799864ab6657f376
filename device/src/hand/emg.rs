//! EMG to a signed command in per mille (> 0 closes, < 0 opens, 0 holds), by the controller
//! format the clinic chooses (0x2200:8), every constant tunable (0x2200):
//!
//! - [`Format::TwoSiteProportional`]: two sites, each scaled from its dead zone to its full
//!   scale; the stronger wins, a tie opens (the prototype's mapping);
//! - [`Format::OneSiteThreeState`]: one site (the close input) for a user with a single
//!   usable muscle: at rest the hand holds; a contraction above the dead zone but under the
//!   close "full scale" opens; one at or above it closes; both at full speed;
//! - [`Format::FirstWins`]: two sites, proportional, but the site that left its dead zone
//!   first keeps the command until it falls back into it (a co-contraction never reverses
//!   the hand).
//!
//! The squared response (0x2200:6) shapes the proportional formats' magnitude.

/// The controller formats of 0x2200:8.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Format {
    #[default]
    TwoSiteProportional,
    OneSiteThreeState,
    FirstWins,
}

impl Format {
    /// The format of 0x2200:8's value (the dictionary's range keeps it to these).
    pub fn from_raw(raw: u32) -> Format {
        match raw {
            1 => Format::OneSiteThreeState,
            2 => Format::FirstWins,
            _ => Format::TwoSiteProportional,
        }
    }
}

/// EMG tuning (0x2200).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmgTuning {
    pub dead_close: u16,
    pub dead_open: u16,
    pub full_close: u16,
    pub full_open: u16,
    pub squared: bool,
    pub swap: bool,
    pub format: Format,
}

fn scale(level: u16, dead: u16, full: u16) -> i32 {
    if level <= dead || full <= dead {
        return 0;
    }
    let x = (level.min(full) - dead) as i32 * 1000 / (full - dead) as i32;
    x.clamp(0, 1000)
}

fn shaped(mag: i32, t: &EmgTuning) -> i32 {
    if t.squared {
        mag * mag / 1000
    } else {
        mag
    }
}

/// The two channels as the tuning wires them (after the electrode swap).
pub fn channels(close: u16, open: u16, t: &EmgTuning) -> (u16, u16) {
    if t.swap {
        (open, close)
    } else {
        (close, open)
    }
}

/// The stateless two-site proportional command (the stronger channel wins, a tie opens).
pub fn command(close: u16, open: u16, t: &EmgTuning) -> i32 {
    let (close, open) = channels(close, open, t);
    let c = scale(close, t.dead_close, t.full_close);
    let o = scale(open, t.dead_open, t.full_open);
    let (mag, sign) = if c > o {
        (c, 1)
    } else if o > 0 {
        (o, -1)
    } else {
        (0, 0)
    };
    sign * shaped(mag, t)
}

/// Which site holds the command in the first-wins format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Holder {
    #[default]
    None,
    Close,
    Open,
}

/// The controller: the chosen format, with the state first-wins keeps between samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Controller {
    holder: Holder,
}

impl Controller {
    /// One sample of both inputs (raw, before the swap); the command in per mille.
    pub fn step(&mut self, close: u16, open: u16, t: &EmgTuning) -> i32 {
        match t.format {
            Format::TwoSiteProportional => {
                self.holder = Holder::None;
                command(close, open, t)
            }
            Format::OneSiteThreeState => {
                self.holder = Holder::None;
                let (site, _) = channels(close, open, t);
                if site <= t.dead_close {
                    0
                } else if site < t.full_close {
                    -1000
                } else {
                    1000
                }
            }
            Format::FirstWins => {
                let (close, open) = channels(close, open, t);
                let c = scale(close, t.dead_close, t.full_close);
                let o = scale(open, t.dead_open, t.full_open);
                // The holder keeps the command while its site is out of its dead zone.
                self.holder = match self.holder {
                    Holder::Close if c > 0 => Holder::Close,
                    Holder::Open if o > 0 => Holder::Open,
                    // Free: the site out of its dead zone takes it; both at once, the
                    // stronger (a tie opens, as in the two-site format).
                    _ if c > o => Holder::Close,
                    _ if o > 0 => Holder::Open,
                    _ => Holder::None,
                };
                match self.holder {
                    Holder::Close => shaped(c, t),
                    Holder::Open => -shaped(o, t),
                    Holder::None => 0,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: EmgTuning = EmgTuning {
        dead_close: 80,
        dead_open: 80,
        full_close: 600,
        full_open: 500,
        squared: true,
        swap: false,
        format: Format::TwoSiteProportional,
    };
    const LINEAR: EmgTuning = EmgTuning { squared: false, ..T };

    fn steps(format: Format, samples: &[(u16, u16)]) -> Vec<i32> {
        let t = EmgTuning { format, ..LINEAR };
        let mut c = Controller::default();
        samples.iter().map(|&(close, open)| c.step(close, open, &t)).collect()
    }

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

    #[test]
    fn two_site_edges_of_the_dead_zone_and_the_full_scale() {
        // At the dead zone nothing; one count above, the smallest command; at and past the
        // full scale, the full one.
        assert_eq!(
            steps(Format::TwoSiteProportional, &[(80, 0), (81, 0), (600, 0), (1023, 0)]),
            vec![0, 1, 1000, 1000]
        );
        assert_eq!(steps(Format::TwoSiteProportional, &[(0, 80), (0, 81), (0, 500)]), vec![0, -2, -1000]);
    }

    #[test]
    fn one_site_rest_holds_a_moderate_contraction_opens_a_strong_one_closes() {
        // The close input only; the open input is ignored (a single usable site).
        let got = steps(Format::OneSiteThreeState, &[(80, 900), (81, 0), (599, 0), (600, 0), (1023, 0), (40, 0)]);
        assert_eq!(got, vec![0, -1000, -1000, 1000, 1000, 0]);
    }

    #[test]
    fn one_site_uses_the_swapped_input_when_the_electrodes_are_swapped() {
        let t = EmgTuning { format: Format::OneSiteThreeState, swap: true, ..LINEAR };
        assert_eq!(Controller::default().step(0, 700, &t), 1000, "the site is on the open input");
    }

    #[test]
    fn first_wins_keeps_the_site_that_started_until_it_relaxes() {
        let got = steps(
            Format::FirstWins,
            &[
                (340, 0),   // close starts: +500
                (340, 500), // open stronger now: close keeps it
                (80, 500),  // close back in its dead zone: open takes over
                (600, 500), // close stronger, but open holds it
                (0, 0),     // both relaxed: hold
                (340, 100), // both out at once: the stronger
            ],
        );
        assert_eq!(got, vec![500, 500, -1000, -1000, 0, 500]);
        // The two-site format reverses at the second sample.
        assert_eq!(steps(Format::TwoSiteProportional, &[(340, 0), (340, 500)]), vec![500, -1000]);
    }

    #[test]
    fn a_tie_opens_in_both_two_site_formats() {
        assert_eq!(steps(Format::FirstWins, &[(600, 500)]), vec![-1000]);
        assert_eq!(steps(Format::TwoSiteProportional, &[(600, 500)]), vec![-1000]);
    }

    #[test]
    fn the_format_of_each_raw_value() {
        assert_eq!(
            [0, 1, 2].map(Format::from_raw),
            [Format::TwoSiteProportional, Format::OneSiteThreeState, Format::FirstWins]
        );
    }
}
