//! Scripted scenarios for the simulated hand, from TOML: what the user, the world and a
//! scripted master do, and when. The same file runs on the in-process bus (deterministic,
//! fast) and in real time on SocketCAN (`myohand-sim --bus vcan0 --scenario FILE`); both end
//! with the same summary, compared by a test.
//!
//! ```toml
//! name = "grip a rigid block at 15 N with the battery reading stuck"
//! duration_ms = 2000
//! [plant]                      # a production hand at its tolerances (all default to 1)
//! kt_scale = 1.2
//! resistance_scale = 0.8
//! efficiency_scale = 1.15
//! glove_stiffness_scale = 2.0
//! pack_resistance_scale = 2.0  # the pack's resistance (0.12 ohm), the current sense's noise
//! current_noise_scale = 1.0
//! [[step]]
//! at_ms = 0
//! nmt_start = true
//! sdo_write = { index = 0x2100, sub = 1, value = 150 }   # raw, as the entry stores it
//! [[step]]
//! at_ms = 100
//! object = { size_mm = 40.0, rigid = true }              # or stiffness_n_per_mm = 3.0
//! command = { code = 4, speed_permille = 1000, force_dn = 150 }
//! repeat_every_ms = 50       # a master streams the command
//! until_ms = 2000
//! [[step]]
//! at_ms = 250
//! sensor = { name = "battery", mode = "stuck", value = 0.3 }
//! [[step]]
//! at_ms = 1500
//! sensor_clear = "battery"
//! [[step]]
//! at_ms = 1600
//! emg = { close = 0.6, open = 0.0, ramp_ms = 200 }  # the simulated patient contracts
//! ```
//!
//! A sensor is one of battery (V), current (A), finger (deg), thumb (deg), temperature
//! (degC), emg-close and emg-open (counts): `stuck` at `value` in that unit, `offset` by the
//! fraction `value` (-0.2 reads 20 % low), or `open` (a broken wire). An `sdo_write` is an
//! expedited download from the scripted master, after the factory access key when the entry
//! is locked.

use serde::{Deserialize, Serialize};

use myohand_device::CanFrame;
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_od::table::{FACTORY_KEY, MANUFACTURER_FACTORY_KEY};
use myohand_od::Lock;

use crate::patient::{Patient, PatientParams};
use crate::plant::{Object, Plant, PlantParams, Sensor, SensorFault};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub size_mm: f64,
    pub stiffness_n_per_mm: Option<f64>,
    #[serde(default)]
    pub rigid: bool,
}

impl ObjectSpec {
    pub fn object(&self) -> Object {
        match self.stiffness_n_per_mm {
            Some(k) if !self.rigid => Object::soft(self.size_mm, k),
            _ => Object::rigid(self.size_mm),
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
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

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    pub name: String,
    pub mode: String,
    pub value: Option<f64>,
}

impl SensorSpec {
    /// The sensor and its fault; an error says what is wrong.
    pub fn fault(&self) -> Result<(Sensor, SensorFault), String> {
        let names = Sensor::ALL.map(Sensor::name).join(", ");
        let sensor = Sensor::from_name(&self.name)
            .ok_or_else(|| format!("sensor \"{}\" does not exist (one of {names})", self.name))?;
        let value = |what: &str| {
            self.value
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("sensor {}: mode \"{}\" needs a finite value ({what})", self.name, self.mode))
        };
        let fault = match self.mode.as_str() {
            "stuck" => SensorFault::Stuck(value(sensor.unit())?),
            "offset" => {
                let f = value("a fraction: -0.2 reads 20 % low")?;
                if !(-1.0..=10.0).contains(&f) {
                    return Err(format!("sensor {}: offset {f} is not a fraction between -1 and 10", self.name));
                }
                SensorFault::Offset(f)
            }
            "open" if self.value.is_none() => SensorFault::Open,
            "open" => return Err(format!("sensor {}: mode \"open\" takes no value", self.name)),
            other => return Err(format!("sensor {}: mode \"{other}\" is not stuck, offset or open", self.name)),
        };
        Ok((sensor, fault))
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SdoWriteSpec {
    pub index: u16,
    pub sub: u8,
    /// The raw value, in the entry's own scale (0x2100:1 in 0.1 N: 150 is 15 N).
    pub value: i64,
}

impl SdoWriteSpec {
    fn check(&self) -> Result<myohand_od::EntryRef, String> {
        let e = myohand_od::entry(self.index, self.sub)
            .map_err(|_| format!("sdo_write: 0x{:04X}:{} is not in the dictionary", self.index, self.sub))?;
        if !e.sub.access.writable() || e.sub.data_type.size_bytes().is_none() {
            return Err(format!("sdo_write: 0x{:04X}:{} is not a writable number", self.index, self.sub));
        }
        let (min, max) = e.limits();
        if !(min..=max).contains(&self.value) {
            return Err(format!(
                "sdo_write: {} is outside 0x{:04X}:{}'s {min}..{max}",
                self.value, self.index, self.sub
            ));
        }
        Ok(e)
    }
}

/// The plant's deviation from nominal (`[plant]`).
pub use crate::plant::Variation as PlantSpec;

/// An NMT command a step sends (`nmt = "reset-node"`): every state of the motion-permission
/// table (docs/safety.md) can be shown with `myohand-sim`.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum NmtStep {
    Start,
    Stop,
    PreOperational,
    ResetNode,
    ResetCommunication,
}

impl NmtStep {
    pub fn command(self) -> myohand_wire::nmt::NmtCommand {
        use myohand_wire::nmt::NmtCommand::*;
        match self {
            NmtStep::Start => StartRemoteNode,
            NmtStep::Stop => StopRemoteNode,
            NmtStep::PreOperational => EnterPreOperational,
            NmtStep::ResetNode => ResetNode,
            NmtStep::ResetCommunication => ResetCommunication,
        }
    }
}

/// One step: at a time, any of the actions.
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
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
    pub sensor: Option<SensorSpec>,
    pub sensor_clear: Option<String>,
    pub sdo_write: Option<SdoWriteSpec>,
    /// An NMT command from the scripted master (after the step's `nmt_start`, if both).
    pub nmt: Option<NmtStep>,
    /// The simulated patient contracts (the first such step puts a patient on the plant).
    pub emg: Option<crate::patient::Effort>,
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub node_id: Option<u8>,
    /// How long the scenario runs (ms).
    pub duration_ms: u64,
    pub plant: Option<PlantSpec>,
    #[serde(rename = "step", default)]
    pub steps: Vec<Step>,
}

impl Scenario {
    /// Parses and checks a scenario (times in order, sane values); errors say where.
    pub fn parse(text: &str) -> Result<Scenario, String> {
        let s: Scenario = toml::from_str(text).map_err(|e| format!("not a scenario: {e}"))?;
        s.check()?;
        Ok(s)
    }

    /// The scenario as a file [`Scenario::parse`] reads back (a test's counterexample, kept).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not representable as TOML: {e}"))
    }

    /// Checks a scenario built in code as [`Scenario::parse`] checks a file.
    pub fn check(&self) -> Result<(), String> {
        if let Some(p) = &self.plant {
            for (name, v) in [
                ("kt_scale", p.kt_scale),
                ("resistance_scale", p.resistance_scale),
                ("efficiency_scale", p.efficiency_scale),
                ("glove_stiffness_scale", p.glove_stiffness_scale),
                ("pack_resistance_scale", p.pack_resistance_scale),
                ("current_noise_scale", p.current_noise_scale),
            ] {
                if !(v > 0.05 && v <= 10.0) {
                    return Err(format!("[plant] {name} = {v}: a scale between 0.05 and 10"));
                }
            }
        }
        for (i, st) in self.steps.iter().enumerate() {
            let n = i + 1;
            if st.at_ms > self.duration_ms {
                return Err(format!("step {n}: at_ms {} is after duration_ms {}", st.at_ms, self.duration_ms));
            }
            if let Some(o) = &st.object {
                let stiff_ok = match (o.rigid, o.stiffness_n_per_mm) {
                    (true, None) => true,
                    (false, Some(k)) => k > 0.0 && k.is_finite(),
                    _ => false,
                };
                if !(o.size_mm > 0.0 && o.size_mm <= 120.0 && stiff_ok) {
                    return Err(format!(
                        "step {n}: an object needs 0 < size_mm <= 120 and either a positive stiffness_n_per_mm or rigid = true"
                    ));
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
            if let Some(s) = &st.sensor {
                s.fault().map_err(|e| format!("step {n}: {e}"))?;
            }
            if let Some(name) = &st.sensor_clear {
                Sensor::from_name(name).ok_or_else(|| format!("step {n}: sensor_clear: no sensor \"{name}\""))?;
            }
            if let Some(w) = &st.sdo_write {
                w.check().map_err(|e| format!("step {n}: {e}"))?;
            }
            if let Some(e) = st.emg {
                e.check().map_err(|e| format!("step {n}: {e}"))?;
            }
        }
        Ok(())
    }

    /// The plant this scenario runs on: nominal, or as `[plant]` varies it.
    pub fn plant_params(&self) -> PlantParams {
        let nominal = PlantParams::default();
        self.plant.map_or(nominal, |p| nominal.varied(p))
    }

    /// Frames the scripted master sends at `t_ms` (start, SDO writes, commands); in order.
    pub fn frames_at(&self, t_ms: u64, node: u8) -> Vec<CanFrame> {
        let mut out = Vec::new();
        for st in &self.steps {
            if st.at_ms == t_ms && st.nmt_start {
                out.push(
                    myohand_wire::nmt::NmtFrame::new(myohand_wire::nmt::NmtCommand::StartRemoteNode, node).to_frame(),
                );
            }
            if let (true, Some(n)) = (st.at_ms == t_ms, st.nmt) {
                out.push(myohand_wire::nmt::NmtFrame::new(n.command(), node).to_frame());
            }
            if let (true, Some(w)) = (st.at_ms == t_ms, &st.sdo_write) {
                if let Ok(e) = w.check() {
                    // The simulated hand has both factory keys: the one the entry needs.
                    let key = match e.sub.lock {
                        Lock::Open => None,
                        Lock::Prosthetist => Some(FACTORY_KEY),
                        Lock::Manufacturer => Some(MANUFACTURER_FACTORY_KEY),
                    };
                    if let Some(key) = key {
                        out.push(sdo_download(node, 0x2F00, 1, &key.to_le_bytes()));
                    }
                    let size = e.sub.data_type.size_bytes().unwrap_or(4);
                    out.push(sdo_download(node, w.index, w.sub, &(w.value as u32).to_le_bytes()[..size]));
                }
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
                    let cmd = GripCommand {
                        code: c.code,
                        speed_permille: c.speed_permille,
                        aperture_dmm: c.aperture_dmm,
                        force_dn: c.force_dn,
                    };
                    out.push(CanFrame::new(rpdo1_cob_id(node), &cmd.encode()).expect("RPDO1"));
                }
            }
        }
        out
    }

    /// What the simulated user and world do to the plant at `t_ms`.
    pub fn apply_plant(&self, t_ms: u64, plant: &mut Plant) {
        for st in self.steps.iter().filter(|s| s.at_ms == t_ms) {
            if let Some(o) = &st.object {
                plant.set_object(Some(o.object()));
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
            if let Some(Ok((sensor, fault))) = st.sensor.as_ref().map(SensorSpec::fault) {
                plant.set_sensor_fault(sensor, Some(fault));
            }
            if let Some(sensor) = st.sensor_clear.as_deref().and_then(Sensor::from_name) {
                plant.set_sensor_fault(sensor, None);
            }
            if let Some(e) = &st.emg {
                let patient = plant.patient.get_or_insert_with(|| Patient::new(PatientParams::default(), 1));
                patient.contract(e.close, e.open, e.ramp_ms);
            }
        }
    }
}

/// An expedited SDO download request of 1 to 4 bytes (longer values are cut to 4).
fn sdo_download(node: u8, index: u16, sub: u8, data: &[u8]) -> CanFrame {
    use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest};
    let e = Expedited::sized(&data[..data.len().min(4)]).unwrap_or(Expedited::without_size([0; 4]));
    let req = SdoRequest::InitiateDownload { at: Address::new(index, sub), download: Download::Expedited(e) };
    CanFrame::full(myohand_wire::cob::sdo_rx(node), req.encode())
}

/// What a run showed beyond its end state: the true and estimated force peaks and the
/// EMCYs the hand sent. [`crate::hand::SimHand`] keeps it when asked to.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Observed {
    /// The plant's true contact force, its highest value over every 100 us sub-step (N).
    pub peak_true_force_n: f64,
    /// The highest force the hand reported (0x2001:4, N).
    pub peak_estimated_force_n: f64,
    /// The tuned maximum of the grip mode the plant was in at the true peak (N).
    pub max_force_setting_n: f64,
    /// The EMCY error codes the hand sent, in order (0 is an error reset).
    pub emcy: Vec<u16>,
    /// The SDO aborts the hand answered with (frames 0x581-0x5FF starting 0x80), as on the
    /// bus: a scenario's write refused.
    pub sdo_aborts: u32,
}

impl Observed {
    /// Takes in a frame the hand sent: the EMCYs on `emcy_cob`, the SDO aborts.
    pub fn frame(&mut self, f: &CanFrame, emcy_cob: u32) {
        match (f.id() as u32, f.data()) {
            (id, [lo, hi, ..]) if id == emcy_cob & 0x7FF => self.emcy.push(u16::from_le_bytes([*lo, *hi])),
            (0x581..=0x5FF, [0x80, ..]) => self.sdo_aborts += 1,
            _ => {}
        }
    }
}

/// The end of a run, for comparisons: coarse enough that real time and simulated time agree.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub state: u32,
    pub final_state: &'static str,
    pub grip_mode: u32,
    pub faults: u32,
    pub aperture_mm: f64,
    pub force_n: f64,
    pub grip_cycles: u32,
    #[serde(flatten)]
    pub observed: Observed,
}

const STATE_NAMES: [&str; 6] = ["holding", "opening", "closing", "gripping", "stalled", "fault"];

impl Summary {
    pub fn of<D: myohand_device::NvmDevice>(node: &myohand_device::Node<D>, observed: Observed) -> Summary {
        Summary::from_status(&myohand_device::pil::Status::of(node), observed)
    }

    /// The same from the hand's status as a processor-in-the-loop target reports it.
    pub fn from_status(s: &myohand_device::pil::Status, observed: Observed) -> Summary {
        Summary {
            state: s.state,
            final_state: STATE_NAMES.get(s.state as usize).copied().unwrap_or("unknown"),
            grip_mode: s.grip_mode,
            faults: s.faults,
            aperture_mm: s.aperture as f64 / 10.0,
            force_n: s.force as f64 / 10.0,
            grip_cycles: s.grip_cycles,
            observed,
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
    run(s, false).0
}

/// The same, with every control tick of the hand logged.
pub fn run_in_process_traced(s: &Scenario) -> (Summary, Vec<crate::hand::TracePoint>) {
    run(s, true)
}

fn run(s: &Scenario, traced: bool) -> (Summary, Vec<crate::hand::TracePoint>) {
    use crate::hand::SimHand;
    let node = s.node_id.unwrap_or(16);
    let hand = SimHand::new(node, myohand_device::RamNvm::default(), s.plant_params(), 1);
    run_on(s, hand, traced)
}

/// A hand a scenario can run on: the firmware in process ([`crate::hand::SimHand`]) or on
/// the emulated target ([`crate::pil::PilHand`]), on the same plant.
pub trait ScenarioHand: crate::sim::Device + Sized {
    fn plant_mut(&mut self) -> &mut Plant;
    fn observe(&mut self, observed: Observed, traced: bool);
    /// The summary and the trace of the run so far.
    fn finish(&mut self) -> (Summary, Vec<crate::hand::TracePoint>);
}

impl<D: myohand_device::NvmDevice + 'static> ScenarioHand for crate::hand::SimHand<D> {
    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }
    fn observe(&mut self, observed: Observed, traced: bool) {
        self.observed = Some(observed);
        self.trace = traced.then(Vec::new);
    }
    fn finish(&mut self) -> (Summary, Vec<crate::hand::TracePoint>) {
        (Summary::of(&self.node, self.observed.take().unwrap_or_default()), self.trace.take().unwrap_or_default())
    }
}

/// Runs a scenario on `hand`, on the in-process bus (simulated time), with the master.
pub fn run_on<H: ScenarioHand>(s: &Scenario, hand: H, traced: bool) -> (Summary, Vec<crate::hand::TracePoint>) {
    run_on_then(s, hand, traced, |h| h.finish())
}

/// The same, then `then` on the hand at the run's end (its summary, its own figures).
pub fn run_on_then<H: ScenarioHand, R>(s: &Scenario, mut hand: H, traced: bool, then: impl FnOnce(&mut H) -> R) -> R {
    use crate::sim::{Master, Sim};
    let node = s.node_id.unwrap_or(16);
    let mut sim = Sim::new(1_000_000);
    hand.observe(Observed::default(), traced);
    let hand = sim.add(Box::new(hand));
    let master = sim.add(Box::new(Master::new(1, Some(100))));
    for t in 0..=s.duration_ms {
        for f in s.frames_at(t, node) {
            sim.get::<Master>(master).expect("master").send_at(t * 1000, f);
        }
        s.apply_plant(t, sim.get::<H>(hand).expect("hand").plant_mut());
        sim.run_until((t + 1) * 1000);
    }
    then(sim.get::<H>(hand).expect("hand"))
}
