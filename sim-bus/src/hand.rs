//! The simulated hand as a bus device: the real firmware (node and hand application) driving
//! the plant, ticked at 1 kHz.

use myohand_device::hand::{Drive, Hand, HandHooks};
use myohand_device::pil::Status;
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
    /// The physics still to run for the last tick.
    physics: Physics,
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
            physics: Physics::default(),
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
        match self.physics.advance(&mut self.plant, steps) {
            Stepped::Pending => true,
            Stepped::Idle => false,
            Stepped::Done(t) => {
                let status = Status::of(&self.node);
                observe(&mut self.plant, &mut self.observed, &mut self.trace, &self.drive, &status, t);
                false
            }
        }
    }

    /// The status record's sub `sub` (0x2001), for tests; panics for a sub the record
    /// lacks (the test's mistake, not the hand's).
    pub fn status(&self, sub: u8) -> u32 {
        self.node.get(0x2001, sub).unwrap_or_else(|| panic!("0x2001 has no sub {sub}"))
    }
}

/// The physics of the last tick, run at once or in parts: its time, the drive, steps left.
#[derive(Debug, Default)]
pub(crate) struct Physics(Option<(u64, i16, bool, u32)>);

pub(crate) enum Stepped {
    /// Nothing to run.
    Idle,
    /// Steps remain.
    Pending,
    /// The tick at this time is fully stepped.
    Done(u64),
}

impl Physics {
    /// The tick at `t` drives the plant with `drive` (its trip threshold armed).
    pub(crate) fn start(&mut self, plant: &mut Plant, t: u64, drive: &Drive) {
        let trip_a = if drive.trip_ma == Drive::NO_TRIP { f64::INFINITY } else { drive.trip_ma as f64 / 1000.0 };
        plant.set_trip(drive.duty_permille, trip_a);
        self.0 = Some((t, drive.duty_permille, drive.brake, SUBSTEPS));
    }

    pub(crate) fn advance(&mut self, plant: &mut Plant, steps: u32) -> Stepped {
        let Some((t, duty, brake, left)) = self.0 else { return Stepped::Idle };
        let n = steps.min(left);
        for _ in 0..n {
            plant.substep(TICK_US as f64 * 1e-6 / SUBSTEPS as f64, duty, brake);
        }
        if n < left {
            self.0 = Some((t, duty, brake, left - n));
            return Stepped::Pending;
        }
        self.0 = None;
        plant.end_step(TICK_US as f64 * 1e-6);
        Stepped::Done(t)
    }
}

/// A tick at `t` fully stepped: the observations (the true force's peak against the tuned
/// maximum of its grip mode, the hand's estimate) and the trace, from the plant and the
/// hand's status.
pub(crate) fn observe(
    plant: &mut Plant,
    observed: &mut Option<Observed>,
    trace: &mut Option<Vec<TracePoint>>,
    drive: &Drive,
    status: &Status,
    t: u64,
) {
    if let Some(o) = observed.as_mut() {
        let (peak, lateral) = plant.take_peak_force_n();
        if peak > o.peak_true_force_n || o.peak_true_force_n == 0.0 {
            o.peak_true_force_n = peak;
            o.max_force_setting_n = status.max_force[lateral as usize] as f64 / 10.0;
        }
        o.peak_estimated_force_n = o.peak_estimated_force_n.max(status.force as f64 / 10.0);
    }
    if let Some(tr) = trace.as_mut() {
        tr.push(TracePoint {
            t_us: t,
            aperture_mm: plant.aperture_mm(),
            force_n: plant.grip_force_n,
            current_a: plant.current_a,
            duty_permille: drive.duty_permille,
            estimated_force_n: status.force as f64 / 10.0,
            state: status.state as u8,
            faults: status.faults,
        });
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
            self.physics.start(&mut self.plant, t, &self.drive);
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
            o.frame(&f, self.node.of::<0x1014, 0>());
        }
        Some(f)
    }

    fn poll_timeout(&self) -> Option<u64> {
        Some(self.node.poll_timeout().map_or(self.next_tick_us, |t| t.min(self.next_tick_us)))
    }
}
