//! Scripted scenarios for the simulated hand, from TOML: what the user and a scripted master
//! do, and when. The same file runs on the in-process bus (deterministic, fast) and in real
//! time on SocketCAN (`myohand-sim --bus vcan0 --scenario FILE`); both end with the same
//! summary, compared by a test.
//!
//! ```toml
//! name = "grip a ball at 25 N, then release"
//! [[step]]
//! at_ms = 0
//! nmt_start = true
//! [[step]]
//! at_ms = 100
//! object = { size_mm = 70.0, stiffness_n_per_mm = 3.0 }
//! command = { code = 4, speed_permille = 1000, force_dn = 250 }
//! repeat_every_ms = 100      # a master streams the command
//! until_ms = 1500
//! ```

use serde::Deserialize;

use myohand_device::CanFrame;

use crate::plant::{Object, Plant};

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub size_mm: f64,
    pub stiffness_n_per_mm: f64,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CommandSpec {
    pub code: u8,
    #[serde(default = "full")]
    pub speed_permille: u16,
    #[serde(default)]
    pub aperture_dmm: u16,
    #[serde(default)]
    pub force_dn: u16,
}

fn full() -> u16 {
    1000
}

/// One step: at a time, any of the actions.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Step {
    pub at_ms: u64,
    #[serde(default)]
    pub nmt_start: bool,
    pub object: Option<ObjectSpec>,
    #[serde(default)]
    pub remove_object: bool,
    pub thumb_deg: Option<f64>,
    pub battery_charge_ah: Option<f64>,
    pub command: Option<CommandSpec>,
    pub repeat_every_ms: Option<u64>,
    pub until_ms: Option<u64>,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub node_id: Option<u8>,
    /// How long the scenario runs (ms).
    pub duration_ms: u64,
    #[serde(rename = "step", default)]
    pub steps: Vec<Step>,
}

impl Scenario {
    /// Parses and checks a scenario (times in order, sane values); errors say where.
    pub fn parse(text: &str) -> Result<Scenario, String> {
        let s: Scenario = toml::from_str(text).map_err(|e| format!("not a scenario: {e}"))?;
        for (i, st) in s.steps.iter().enumerate() {
            let n = i + 1;
            if st.at_ms > s.duration_ms {
                return Err(format!("step {n}: at_ms {} is after duration_ms {}", st.at_ms, s.duration_ms));
            }
            if let Some(o) = &st.object {
                if !(o.size_mm > 0.0
                    && o.size_mm <= 120.0
                    && o.stiffness_n_per_mm > 0.0
                    && o.stiffness_n_per_mm.is_finite())
                {
                    return Err(format!("step {n}: an object needs 0 < size_mm <= 120 and a positive stiffness"));
                }
            }
            if let Some(t) = st.thumb_deg {
                if !(0.0..=90.0).contains(&t) {
                    return Err(format!("step {n}: thumb_deg must be 0 (opposed) to 90 (lateral)"));
                }
            }
            if let Some(c) = &st.command {
                if c.code > 5 {
                    return Err(format!("step {n}: command code {} does not exist (0-5)", c.code));
                }
            }
            if st.repeat_every_ms == Some(0) {
                return Err(format!("step {n}: repeat_every_ms must be positive"));
            }
        }
        Ok(s)
    }

    /// Frames the scripted master sends at `t_ms` (start, commands); in order.
    pub fn frames_at(&self, t_ms: u64, node: u8) -> Vec<CanFrame> {
        let mut out = Vec::new();
        for st in &self.steps {
            if st.at_ms == t_ms && st.nmt_start {
                out.push(CanFrame::new(0, &[0x01, node]).expect("NMT"));
            }
            if let Some(c) = &st.command {
                let due = match st.repeat_every_ms {
                    Some(p) => {
                        t_ms >= st.at_ms
                            && t_ms <= st.until_ms.unwrap_or(self.duration_ms)
                            && (t_ms - st.at_ms) % p == 0
                    }
                    None => t_ms == st.at_ms,
                };
                if due {
                    let (s, a, f) =
                        (c.speed_permille.to_le_bytes(), c.aperture_dmm.to_le_bytes(), c.force_dn.to_le_bytes());
                    out.push(
                        CanFrame::new(0x200 + node as u16, &[c.code, s[0], s[1], a[0], a[1], f[0], f[1]])
                            .expect("RPDO1"),
                    );
                }
            }
        }
        out
    }

    /// What the simulated user and world do to the plant at `t_ms`.
    pub fn apply_plant(&self, t_ms: u64, plant: &mut Plant) {
        for st in self.steps.iter().filter(|s| s.at_ms == t_ms) {
            if let Some(o) = &st.object {
                plant.set_object(Some(Object { size_mm: o.size_mm, stiffness_n_per_mm: o.stiffness_n_per_mm }));
            }
            if st.remove_object {
                plant.set_object(None);
            }
            if let Some(t) = st.thumb_deg {
                plant.move_thumb(t);
            }
            if let Some(c) = st.battery_charge_ah {
                plant.charge_ah = c;
            }
        }
    }
}

/// The end of a run, for comparisons: coarse enough that real time and simulated time agree.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    pub state: u32,
    pub grip_mode: u32,
    pub faults: u32,
    pub aperture_mm: f64,
    pub force_n: f64,
    pub grip_cycles: u32,
}

impl Summary {
    pub fn of<D: myohand_device::NvmDevice>(node: &myohand_device::Node<D>) -> Summary {
        Summary {
            state: node.get(0x2001, 1),
            grip_mode: node.get(0x2001, 2),
            faults: node.get(0x2001, 9),
            aperture_mm: node.get(0x2001, 3) as f64 / 10.0,
            force_n: node.get(0x2001, 4) as f64 / 10.0,
            grip_cycles: node.get(0x2700, 1),
        }
    }

    /// The same outcome within the tolerances of a real-time run (1 mm, 1.5 N).
    pub fn agrees(&self, other: &Summary) -> bool {
        self.state == other.state
            && self.grip_mode == other.grip_mode
            && self.faults == other.faults
            && (self.aperture_mm - other.aperture_mm).abs() <= 1.0
            && (self.force_n - other.force_n).abs() <= 1.5
            && self.grip_cycles == other.grip_cycles
    }
}

/// Runs a scenario on the in-process bus (simulated time) and returns its summary.
pub fn run_in_process(s: &Scenario) -> Summary {
    use crate::hand::SimHand;
    use crate::plant::PlantParams;
    use crate::sim::{Master, Sim};
    let node = s.node_id.unwrap_or(16);
    let mut sim = Sim::new(1_000_000);
    let hand = sim.add(Box::new(SimHand::new(node, myohand_device::RamNvm::default(), PlantParams::default(), 1)));
    let master = sim.add(Box::new(Master::new(1, Some(100))));
    for t in 0..=s.duration_ms {
        for f in s.frames_at(t, node) {
            sim.get::<Master>(master).expect("master").send_at(t * 1000, f);
        }
        s.apply_plant(t, &mut sim.get::<SimHand<myohand_device::RamNvm>>(hand).expect("hand").plant);
        sim.run_until((t + 1) * 1000);
    }
    Summary::of(&sim.get::<SimHand<myohand_device::RamNvm>>(hand).expect("hand").node)
}
