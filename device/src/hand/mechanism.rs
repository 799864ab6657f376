//! The mechanism as the firmware uses it: the kinematics of `myohand-kinematics` sampled
//! along the stroke per grip mode at build time (`build.rs`), then interpolated every control
//! tick (a few float operations instead of a loop-closure or a cable solve).

include!(concat!(env!("OUT_DIR"), "/mechanism_tables.rs"));

/// One grip mode's stroke.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table {
    /// Finger angle at contact (closed) and at the open stop (deg).
    pub closed_deg: f32,
    pub open_deg: f32,
    aperture_mm: [f32; SAMPLES],
    force_per_nm: [f32; SAMPLES],
}

impl Table {
    fn pos(&self, deg: f32) -> (usize, f32) {
        let u = ((deg - self.closed_deg) / (self.open_deg - self.closed_deg)).clamp(0.0, 1.0) * (SAMPLES - 1) as f32;
        let i = (u as usize).min(SAMPLES - 2);
        (i, u - i as f32)
    }

    /// Aperture (mm) at a finger angle (deg), clamped to the stroke.
    pub fn aperture_mm(&self, deg: f32) -> f32 {
        let (i, f) = self.pos(deg);
        self.aperture_mm[i] + (self.aperture_mm[i + 1] - self.aperture_mm[i]) * f
    }

    /// Lossless grip force per N.m of finger torque at a finger angle.
    pub fn force_per_nm(&self, deg: f32) -> f32 {
        let (i, f) = self.pos(deg);
        self.force_per_nm[i] + (self.force_per_nm[i + 1] - self.force_per_nm[i]) * f
    }

    /// Finger angle (deg) for an aperture (the aperture grows with the angle).
    pub fn angle_for_aperture(&self, mm: f32) -> f32 {
        if mm <= self.aperture_mm[0] {
            return self.closed_deg;
        }
        for i in 0..SAMPLES - 1 {
            let (a, b) = (self.aperture_mm[i], self.aperture_mm[i + 1]);
            if mm <= b && b > a {
                let f = (mm - a) / (b - a);
                let step = (self.open_deg - self.closed_deg) / (SAMPLES - 1) as f32;
                return self.closed_deg + step * (i as f32 + f);
            }
        }
        self.open_deg
    }
}

/// Both grip modes of the mechanism the hand is built with (0x2600:11).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mechanisms {
    pub mechanism: u8,
    pub opposed: Table,
    pub lateral: Table,
}

impl Mechanisms {
    /// 0: the tridigital four-bar (one grip), 1: the cable hand.
    pub fn new(mechanism: u8) -> Mechanisms {
        if mechanism == 0 {
            Mechanisms { mechanism, opposed: FOUR_BAR, lateral: FOUR_BAR }
        } else {
            Mechanisms { mechanism, opposed: CABLE_OPPOSED, lateral: CABLE_LATERAL }
        }
    }

    /// The table of a grip mode (between positions: the opposed one, for display only).
    pub fn table(&self, grip_mode: u8) -> &Table {
        if grip_mode == myohand_od::table::grip_mode::LATERAL {
            &self.lateral
        } else {
            &self.opposed
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use myohand_kinematics::{CableHand, FourBar, GripMode, Mechanism};

    #[test]
    fn the_four_bar_table_interpolates_its_kinematics() {
        let m = Mechanisms::new(0);
        let f = FourBar::paper();
        let (lo, hi) = f.finger_range();
        for k in 1..10 {
            let a = lo + (hi - lo) * k as f64 / 10.0;
            let s = f.state(a).unwrap();
            let deg = a.to_degrees() as f32;
            assert!((m.opposed.aperture_mm(deg) - s.aperture_mm as f32).abs() < 0.3, "at {deg} deg");
        }
        assert_eq!(m.opposed, m.lateral, "one grip");
    }

    #[test]
    fn the_tables_interpolate_the_kinematics() {
        let m = Mechanisms::new(1);
        let h = CableHand::paper(GripMode::Opposed);
        let (lo, hi) = h.finger_range();
        for k in 1..10 {
            let a = lo + (hi - lo) * k as f64 / 10.0;
            let s = h.state(a).unwrap();
            let deg = a.to_degrees() as f32;
            assert!((m.opposed.aperture_mm(deg) - s.aperture_mm as f32).abs() < 0.2);
            assert!((m.opposed.force_per_nm(deg) - s.grip_force_n(1.0) as f32).abs() < 0.05);
        }
        assert!((m.opposed.aperture_mm(m.opposed.open_deg) - 100.0).abs() < 0.01);
        let target = 50.0;
        let deg = m.opposed.angle_for_aperture(target);
        assert!((m.opposed.aperture_mm(deg) - target).abs() < 0.3);
    }

    #[test]
    fn between_samples_the_tables_follow_the_kinematics_closely() {
        // Midway between two samples, where interpolation is least exact: never under the
        // force per N.m the cable solve gives (the estimate would then read low), and within
        // 1 % of it (a sample step is several times that), except in the first interval,
        // next to the contact, where the force per N.m climbs steeply and the table reads high
        // (the stop then comes earlier).
        let m = Mechanisms::new(1);
        let h = CableHand::paper(GripMode::Opposed);
        let t = &m.opposed;
        let step = (t.open_deg - t.closed_deg) / (SAMPLES - 1) as f32;
        for i in 0..SAMPLES - 1 {
            let deg = t.closed_deg + step * (i as f32 + 0.5);
            let exact =
                h.state((deg as f64).to_radians()).unwrap().grip_force_n(1.0).min(MAX_FORCE_PER_NM as f64) as f32;
            let got = t.force_per_nm(deg);
            assert!(got >= 0.999 * exact, "at {deg} deg: {got} N/N.m, under the kinematics' {exact}");
            assert!(i == 0 || got <= 1.01 * exact, "at {deg} deg: {got} N/N.m, the kinematics {exact}");
        }
    }

    #[test]
    fn the_angle_for_an_aperture_is_the_inverse_of_the_aperture() {
        let m = Mechanisms::new(1);
        for t in [&m.opposed, &m.lateral] {
            for k in 1..100 {
                let target = t.aperture_mm(t.closed_deg)
                    + k as f32 * 0.01 * (t.aperture_mm(t.open_deg) - t.aperture_mm(t.closed_deg));
                let back = t.aperture_mm(t.angle_for_aperture(target));
                assert!((back - target).abs() < 0.01, "{target} mm -> {back} mm");
            }
        }
    }
}
