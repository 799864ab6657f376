//! The simulated hand as a bus device: the real firmware (node and hand application) driving
//! the plant, ticked at 1 kHz.

use myohand_device::hand::{Drive, Hand, HandHooks};
use myohand_device::{CanFrame, Event, Node, NvmDevice};

use crate::plant::{Plant, PlantParams, SUBSTEPS};
use crate::scenario::Observed;
use crate::sim::Device;

/// Control period (us).
pub const TICK_US: u64 = 1000;

/// One control tick of the simulated hand, as logged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracePoint {
    pub t_us: u64,
    pub aperture_mm: f64,
    /// The true contact force of the plant.
    pub force_n: f64,
    pub current_a: f64,
    pub duty_permille: i16,
    /// The hand's own view: its force estimate (N), state and fault flags (0x2001).
    pub estimated_force_n: f64,
    pub state: u8,
    pub faults: u32,
}

pub struct SimHand<D: NvmDevice> {
    pub node: Node<D>,
    pub hand: Hand,
    pub plant: Plant,
    pub drive: Drive,
    /// Every node event so far (for tests and logs).
    pub events: Vec<(u64, Event)>,
    /// Set to log every tick.
    pub trace: Option<Vec<TracePoint>>,
    /// Set to keep the force peaks and the EMCYs sent (scenarios, the force tests).
    pub observed: Option<Observed>,
    next_tick_us: u64,
    hooks: HandHooks,
    /// Run the physics of a tick in parts ([`SimHand::advance_physics`]) rather than at once:
    /// a real-time shell then answers frames between the parts, as a microcontroller's
    /// interrupts would, instead of after the whole of it.
    pub defer_physics: bool,
    /// The physics still to run for the last tick: its time, the drive, steps left.
    physics: Option<(u64, i16, bool, u32)>,
    /// Drives the plant's simulated patient from another thread ([`SimHand::attach_patient`]).
    patient_remote: Option<crate::patient::Remote>,
}

impl<D: NvmDevice> SimHand<D> {
    pub fn new(node_id: u8, nvm: D, params: PlantParams, seed: u64) -> SimHand<D> {
        let node = Node::new(node_id, nvm, 0);
        let hand = Hand::new(&node);
        let mechanism = node.of::<0x2600, 11>() as u8;
        SimHand {
            node,
            hand,
            plant: Plant::new(params, mechanism, seed),
            drive: Drive::default(),
            events: Vec::new(),
            trace: None,
            observed: None,
            next_tick_us: 0,
            hooks: HandHooks,
            defer_physics: false,
            physics: None,
            patient_remote: None,
        }
    }

    /// Puts a simulated patient (typical parameters, noise seeded by `seed`) on the EMG
    /// inputs, driven through `remote` from now on: at each tick the hand's sensors read
    /// what the patient does after the last effort asked.
    pub fn attach_patient(&mut self, remote: crate::patient::Remote, seed: u64) {
        use crate::patient::{Patient, PatientParams};
        let patient = self.plant.patient.get_or_insert_with(|| Patient::new(PatientParams::default(), seed));
        remote.apply(patient);
        self.patient_remote = Some(remote);
    }

    fn pump_events(&mut self, now_us: u64) {
        while let Some(e) = self.node.poll_event() {
            self.hand.on_event(now_us, &e, &mut self.node);
            self.events.push((now_us, e));
        }
    }

    /// Runs up to `steps` integration steps of the last tick's physics; whether some remain.
    pub fn advance_physics(&mut self, steps: u32) -> bool {
        let Some((t, duty, brake, left)) = self.physics else { return false };
        let n = steps.min(left);
        for _ in 0..n {
            self.plant.substep(TICK_US as f64 * 1e-6 / SUBSTEPS as f64, duty, brake);
        }
        if n < left {
            self.physics = Some((t, duty, brake, left - n));
            return true;
        }
        self.physics = None;
        self.plant.end_step(TICK_US as f64 * 1e-6);
        self.after_physics(t);
        false
    }

    /// The tick at `t` fully stepped: the observations and the trace.
    fn after_physics(&mut self, t: u64) {
        if let Some(o) = self.observed.as_mut() {
            let (peak, lateral) = self.plant.take_peak_force_n();
            if peak > o.peak_true_force_n || o.peak_true_force_n == 0.0 {
                o.peak_true_force_n = peak;
                let setting = if lateral { self.node.of::<0x2100, 2>() } else { self.node.of::<0x2100, 1>() };
                o.max_force_setting_n = setting as f64 / 10.0;
            }
            o.peak_estimated_force_n = o.peak_estimated_force_n.max(self.node.of::<0x2001, 4>() as f64 / 10.0);
        }
        if let Some(tr) = self.trace.as_mut() {
            tr.push(TracePoint {
                t_us: t,
                aperture_mm: self.plant.aperture_mm(),
                force_n: self.plant.grip_force_n,
                current_a: self.plant.current_a,
                duty_permille: self.drive.duty_permille,
                estimated_force_n: self.node.of::<0x2001, 4>() as f64 / 10.0,
                state: self.node.of::<0x2001, 1>() as u8,
                faults: self.node.of::<0x2001, 9>(),
            });
        }
    }

    /// The status record's sub `sub` (0x2001), for tests; panics for a sub the record
    /// lacks (the test's mistake, not the hand's).
    pub fn status(&self, sub: u8) -> u32 {
        self.node.get(0x2001, sub).unwrap_or_else(|| panic!("0x2001 has no sub {sub}"))
    }
}

impl<D: NvmDevice + 'static> Device for SimHand<D> {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.node.handle_frame(now_us, frame, &mut self.hooks);
        self.pump_events(now_us);
    }

    fn handle_timeout(&mut self, now_us: u64) {
        while self.next_tick_us <= now_us {
            // The last tick's physics first: the sensors read its end.
            self.advance_physics(SUBSTEPS);
            let t = self.next_tick_us;
            if let (Some(r), Some(p)) = (&self.patient_remote, self.plant.patient.as_mut()) {
                r.apply(p);
            }
            if let Some(o) = self.patient_remote.as_ref().and_then(|r| r.take_object()) {
                self.plant.set_object(o.map(|(size, k)| crate::plant::Object::soft(size, k)));
            }
            self.node.handle_timeout(t);
            self.pump_events(t);
            let s = self.plant.sensors();
            self.drive = self.hand.tick(t, &s, &mut self.node);
            let trip_a =
                if self.drive.trip_ma == Drive::NO_TRIP { f64::INFINITY } else { self.drive.trip_ma as f64 / 1000.0 };
            self.plant.set_trip(self.drive.duty_permille, trip_a);
            self.physics = Some((t, self.drive.duty_permille, self.drive.brake, SUBSTEPS));
            if !self.defer_physics {
                self.advance_physics(SUBSTEPS);
            }
            self.next_tick_us += TICK_US;
        }
        self.node.handle_timeout(now_us);
        self.pump_events(now_us);
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        let f = self.node.poll_transmit()?;
        if let Some(o) = self.observed.as_mut() {
            let emcy_cob = (self.node.of::<0x1014, 0>() & 0x7FF) as u16;
            if let (true, [lo, hi, ..]) = (f.id() == emcy_cob, f.data()) {
                o.emcy.push(u16::from_le_bytes([*lo, *hi]));
            }
        }
        Some(f)
    }

    fn poll_timeout(&self) -> Option<u64> {
        Some(self.node.poll_timeout().map_or(self.next_tick_us, |t| t.min(self.next_tick_us)))
    }
}
