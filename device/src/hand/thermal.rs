//! The motor's two-node thermal model (0x2400): the rotor heated by R I^2 and coupled to the
//! stator, the stator to ambient. Stops on stator, rotor, or rotor-stator limits; clears
//! with hysteresis.

/// Thermal tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThermalTuning {
    pub rotor_k_per_w: f32,
    pub rotor_tau_s: f32,
    pub stator_k_per_w: f32,
    pub stator_tau_s: f32,
    pub ambient_c: f32,
    pub stator_limit_c: f32,
    pub rotor_limit_c: f32,
    pub difference_limit_c: f32,
    pub hysteresis_c: f32,
}

/// Which limit is exceeded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Over {
    pub rotor: bool,
    pub stator: bool,
    pub difference: bool,
}

impl Over {
    pub fn any(&self) -> bool {
        self.rotor || self.stator || self.difference
    }
}

/// Rotor and stator temperatures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thermal {
    pub rotor_c: f32,
    pub stator_c: f32,
    pub over: Over,
}

impl Thermal {
    pub fn new(ambient_c: f32) -> Thermal {
        Thermal { rotor_c: ambient_c, stator_c: ambient_c, over: Over::default() }
    }

    /// Integrates `dt_s` with the motor dissipating `power_w`; updates the limit flags.
    pub fn update(&mut self, t: &ThermalTuning, power_w: f32, dt_s: f32) -> Over {
        let c_rotor = t.rotor_tau_s / t.rotor_k_per_w; // J/K
        let c_stator = t.stator_tau_s / t.stator_k_per_w;
        let rotor_to_stator = (self.rotor_c - self.stator_c) / t.rotor_k_per_w;
        let stator_to_air = (self.stator_c - t.ambient_c) / t.stator_k_per_w;
        self.rotor_c += (power_w - rotor_to_stator) / c_rotor * dt_s;
        self.stator_c += (rotor_to_stator - stator_to_air) / c_stator * dt_s;
        let h = t.hysteresis_c;
        let hyst = |on: bool, value: f32, limit: f32| if on { value > limit - h } else { value > limit };
        self.over = Over {
            rotor: hyst(self.over.rotor, self.rotor_c, t.rotor_limit_c),
            stator: hyst(self.over.stator, self.stator_c, t.stator_limit_c),
            difference: hyst(self.over.difference, self.rotor_c - self.stator_c, t.difference_limit_c),
        };
        self.over
    }
}

/// Battery voltage low-pass filter and undervoltage with hysteresis (0x2500).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Battery {
    pub filtered_v: Option<f32>,
    pub under: bool,
}

impl Battery {
    pub fn new() -> Battery {
        Battery { filtered_v: None, under: false }
    }

    /// Filters a reading (first reading initialises); returns the undervoltage flag.
    pub fn update(&mut self, v: f32, tau_s: f32, dt_s: f32, limit_v: f32, hysteresis_v: f32) -> bool {
        let f = match self.filtered_v {
            None => v,
            Some(f) => f + (v - f) * (dt_s / (tau_s + dt_s)),
        };
        self.filtered_v = Some(f);
        self.under = if self.under { f < limit_v + hysteresis_v } else { f < limit_v };
        self.under
    }
}

impl Default for Battery {
    fn default() -> Self {
        Battery::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: ThermalTuning = ThermalTuning {
        rotor_k_per_w: 6.0,
        rotor_tau_s: 9.0,
        stator_k_per_w: 7.0,
        stator_tau_s: 750.0,
        ambient_c: 21.0,
        stator_limit_c: 70.0,
        rotor_limit_c: 90.0,
        difference_limit_c: 40.0,
        hysteresis_c: 5.0,
    };

    #[test]
    fn steady_state_matches_the_thermal_resistances() {
        let mut th = Thermal::new(21.0);
        for _ in 0..(5000 * 100) {
            th.update(&T, 2.0, 0.01);
        }
        // 2 W through 7 K/W (stator) and 6 K/W (rotor): 35 and 47 K above ambient.
        assert!((th.stator_c - 35.0).abs() < 0.5, "{}", th.stator_c);
        assert!((th.rotor_c - 47.0).abs() < 0.5, "{}", th.rotor_c);
    }

    #[test]
    fn a_hard_squeeze_trips_the_rotor_difference_limit_first_and_clears_with_hysteresis() {
        let mut th = Thermal::new(21.0);
        let mut t = 0.0;
        while !th.update(&T, 30.0, 0.01).any() {
            t += 0.01;
            assert!(t < 60.0);
        }
        assert!(th.over.difference, "{:?}", th);
        let mut cleared = false;
        for _ in 0..20_000 {
            if !th.update(&T, 0.0, 0.01).any() {
                cleared = true;
                break;
            }
            assert!(th.rotor_c - th.stator_c > 35.0 - 0.1, "held until 5 K below the limit");
        }
        assert!(cleared);
    }

    #[test]
    fn the_battery_filter_ignores_a_short_sag_and_catches_a_low_battery() {
        let mut b = Battery::new();
        b.update(8.0, 30.0, 0.001, 7.0, 0.3);
        for _ in 0..500 {
            assert!(!b.update(5.0, 30.0, 0.001, 7.0, 0.3), "half a second of sag");
        }
        let mut t = 0.0;
        while !b.update(6.5, 30.0, 0.01, 7.0, 0.3) {
            t += 0.01;
            assert!(t < 200.0);
        }
        assert!(t > 20.0, "a 30 s filter takes time: {t}");
        for _ in 0..1000 {
            assert!(b.update(7.1, 30.0, 0.1, 7.0, 0.3), "7.1 V is within the hysteresis");
        }
    }

    #[test]
    fn any_one_limit_is_over() {
        for o in [
            Over { rotor: true, ..Over::default() },
            Over { stator: true, ..Over::default() },
            Over { difference: true, ..Over::default() },
        ] {
            assert!(o.any(), "{o:?}");
        }
        assert!(!Over::default().any());
    }

    #[test]
    fn the_heat_capacities_set_how_fast_each_body_warms() {
        // tau / R: the rotor 1.5 J/K, the stator 107 J/K. At first nearly all the power
        // warms the rotor: 2 W for 1 s is 1.33 K at most, less what already flows on to the
        // stator (at most its 1.33 K over 6 K/W: 0.22 W).
        let mut th = Thermal::new(21.0);
        for _ in 0..100 {
            th.update(&T, 2.0, 0.01);
        }
        let rise = th.rotor_c - 21.0;
        assert!(((2.0 - 0.23) / 1.5..=2.0 / 1.5).contains(&rise), "rotor {rise} K after 1 s");
        // The stator over 60 s can take at most all of it: 2 W x 60 s / 107 J/K = 1.12 K.
        for _ in 0..5900 {
            th.update(&T, 2.0, 0.01);
        }
        let rise = th.stator_c - 21.0;
        assert!(rise > 0.3 && rise <= 2.0 * 60.0 / (750.0 / 7.0), "stator {rise} K after 60 s");
    }
}
