//! The hand application: what makes the node a hand. Driven at the control rate (1 kHz) by
//! [`Hand::tick`] with the sensor readings, fed the node's events by [`Hand::on_event`];
//! returns the motor drive. Every constant is a dictionary entry (0x2100-0x2800); every
//! fault is a status bit, a state and an EMCY.
//!
//! Safety rules, in order: a sensor fault stops everything; loss of the master, a command
//! timeout, an RPDO timeout or NMT stopped stop and hold at once (the irreversible worm gear
//! keeps the grip with no current) until a fresh command after the cause is gone; thermal,
//! undervoltage, stall and thumb faults forbid closing but let the hand release (open); the
//! grip force never exceeds the tuned maximum of the grip mode: the motor stops when the
//! estimate reaches it, and the drive is current-limited so that even a stalled motor cannot
//! produce more.

pub mod emg;
pub mod force;
pub mod mechanism;
pub mod motion;
pub mod permission;
pub mod stall;
pub mod supervisor;
pub mod thermal;
pub mod trip_test;
pub mod tuning;
pub mod usage;

use myohand_od::ordinal;
use myohand_od::table::{command, fault, grip_mode, state};
use myohand_od::EntryRef;

use crate::abort::AbortCode;
use crate::emcy::register;
use crate::node::{Event, Hooks, Node, Origin};
use crate::storage::NvmDevice;
use crate::values::Values;
use force::{DriveTrain, Estimate, MotorConstant};
use mechanism::{Mechanisms, Table};
use stall::{Stall, StallState};
use supervisor::{sensor, Readings, Supervisor};
use thermal::{Battery, Thermal, ThermalTuning};
use tuning::{BatteryTuning, BusCommand, Calibration, GripTuning};

/// EMCY error codes of the hand's faults, declared with the dictionary.
pub use myohand_od::emcy_code;

/// Why the microcontroller last started, as its reset flags tell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetCause {
    PowerOn,
    /// The independent watchdog: a hang, or a crash whose handler waited for it.
    Watchdog,
    Software,
    BrownOut,
    ResetPin,
}

/// Raw sensor readings of one control tick (ADC counts, 10 bit), as the hardware gives them;
/// the calibration entries (0x2600) turn them into physical values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sensors {
    /// Motor current magnitude (the driver's current sense).
    pub current_counts: u16,
    pub battery_counts: u16,
    pub finger_counts: u16,
    pub thumb_counts: u16,
    /// Temperature sensor near the motor (ambient of the thermal model).
    pub temperature_counts: u16,
    pub emg_close: u16,
    pub emg_open: u16,
    /// The over-current trip fired during the last tick: a comparator on the bridge's own
    /// shunt, independent of the current reading above, broke the drive (TIM1's break, latched
    /// until the drive is next off). See [`Drive::trip_ma`].
    pub tripped: bool,
}

/// The motor drive for this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Drive {
    /// Per mille of the battery voltage; > 0 closes, < 0 opens.
    pub duty_permille: i16,
    /// Short the motor (stop fast) rather than let it coast.
    pub brake: bool,
    /// The over-current trip's threshold (mA) for this tick: above it the hardware brakes the
    /// motor within the PWM period and holds it so until the drive is off. While closing, the
    /// current at which the force estimate shows a contact (approaching) or its stop
    /// (squeezing), the rotor's acceleration current and a drive step on top, so that the
    /// limit holds on the shunt's own comparator when the current reading fails; otherwise
    /// [`Drive::NO_TRIP`].
    pub trip_ma: u16,
}

impl Drive {
    /// No trip: opening, or at rest.
    pub const NO_TRIP: u16 = u16::MAX;
}

impl Default for Drive {
    /// Off and braked, no trip.
    fn default() -> Drive {
        Drive { duty_permille: 0, brake: true, trip_ma: Drive::NO_TRIP }
    }
}

macro_rules! slots {
    ($($name:ident = $i:literal : $s:literal;)*) => { $(const $name: usize = ordinal($i, $s);)* };
}
// What the hand writes: its status (0x2001) and its usage statistics (0x2700).
slots! {
    STATUS_STATE = 0x2001:1; STATUS_MODE = 0x2001:2; STATUS_APERTURE = 0x2001:3; STATUS_FORCE = 0x2001:4;
    STATUS_FINGER = 0x2001:5; STATUS_THUMB = 0x2001:6; STATUS_CURRENT = 0x2001:7; STATUS_BATTERY = 0x2001:8;
    STATUS_FAULTS = 0x2001:9; STATUS_ROTOR = 0x2001:10; STATUS_STATOR = 0x2001:11; STATUS_STALL = 0x2001:12;
    USAGE_CYCLES = 0x2700:1; USAGE_REVERSALS = 0x2700:2; USAGE_POWERED_S = 0x2700:3; USAGE_STALLS = 0x2700:4;
    USAGE_THERMAL = 0x2700:5; USAGE_UNDERVOLTAGE = 0x2700:6; USAGE_PEAK_FORCE = 0x2700:7;
    USAGE_STORE_INTERVAL = 0x2700:9; USAGE_WATCHDOG_RESETS = 0x2700:10;
    EMG_CLOSE_LEVEL = 0x2002:1; EMG_OPEN_LEVEL = 0x2002:2; EMG_COMMAND = 0x2002:3; EMG_FLAGS = 0x2002:4;
}

/// Everything tuned that a tick reads, in its units (tuning.rs).
struct Tuning {
    drive: DriveTrain,
    grip: GripTuning,
    battery: BatteryTuning,
    calibration: Calibration,
    thermal: ThermalTuning,
    emg_active: bool,
    emg: emg::EmgTuning,
}

impl Tuning {
    fn read(v: &Values) -> Tuning {
        let (emg_active, emg) = tuning::emg(v);
        Tuning {
            drive: tuning::drive_train(v),
            grip: GripTuning::read(v),
            battery: BatteryTuning::read(v),
            calibration: Calibration::read(v),
            thermal: tuning::thermal(v),
            emg_active,
            emg,
        }
    }
}

/// A tick's sensors, through the calibration.
struct Sense {
    r: Readings,
    mode: u8,
    /// The mechanism's table for the grip mode.
    table: Table,
    /// What of the current may be the rotor braking (A), not load.
    braking_a: f32,
}

/// A tick's plausibility and protections.
struct Supervision {
    sensor_faults: u8,
    /// The motor constant at the bottom of its tolerance (V.s/rad).
    ke_low: f32,
    /// The motor's speed from the finger's (rad/s, > 0 closing).
    omega_finger: f32,
    under: bool,
    over: thermal::Over,
}

/// A tick's command, after the halts and protections.
struct Commanded {
    code: u8,
    speed: f32,
    /// From the bus (else from the EMG).
    can: bool,
    /// Stop now, not on the deceleration ramp.
    immediate_stop: bool,
    bus: BusCommand,
}

/// A tick's force control.
struct Control {
    /// The target duty (per mille, > 0 closing).
    target: f32,
    limit_n: f32,
    est: Estimate,
    force_n: f32,
    accel_a: f32,
    /// Squeezing: the target is the duty itself, not slewed.
    squeeze_cut: bool,
    /// Stop at once: the limit, an end stop, a trip or a stall.
    stop: bool,
    ends: EndStops,
}

/// The soft end stops: the speed ramps down over the zone before each stop.
#[derive(Clone, Copy)]
struct EndStops {
    table: Table,
    finger_deg: f32,
    zone_deg: f32,
}

impl EndStops {
    /// The factor on a drive in `direction`: 0 at the stop it points to (within the position
    /// sensor's margin: pushing on into a hard stop at the zone's floor speed would stall
    /// the motor for nothing), 1 away from the zone.
    fn factor(&self, direction: f32) -> f32 {
        if direction < 0.0 {
            motion::end_stop_factor(self.table.open_deg - self.finger_deg - END_MARGIN_DEG, self.zone_deg, 0.15)
        } else if direction > 0.0 {
            motion::end_stop_factor(self.finger_deg - self.table.closed_deg - END_MARGIN_DEG, self.zone_deg, 0.15)
        } else {
            1.0
        }
    }
}

/// Position margin at the end stops (deg): three counts of the finger sensor.
const END_MARGIN_DEG: f32 = 0.3;
/// The force estimate takes the kinematics' highest force per N.m this close to the finger
/// reading (deg): its 0.1 deg counts and what the fingers travel in a tick at full speed
/// (0.5 deg; a sensor that jumps further is a fault: supervisor.rs), and what the unit's
/// calibration may be off within its bands (offset 0.5 deg, gain 1 % over the 47 deg
/// stroke: 1 deg; od::table::band).
const FINGER_WINDOW_DEG: f32 = 1.5;
/// The backstop's current cap, as a share of the current at which the estimate's worst-case
/// drive train (the torque constant, the gear ratio and the efficiency at their tops, never
/// below the hardware's whatever the calibration says) makes the limit with the motor at
/// rest: 1.18 of it is 0.85 of the nominal train's (/ 1.2 / 1.15 / 1.01), as before the
/// calibration's bands. It binds if the current sense fails, and holds the force under the
/// limit with room for the rotor's momentum and what the speed bounds over-credit at a slow
/// creep (measured: the worst single-fault cases reach about 1.07 of the limit,
/// BENCHMARKS.md). Otherwise it binds about where the estimate stops the motor (at 0.82 of
/// this current plus the friction current), a little before it for a winding hotter than
/// declared: a weaker grip, never a stronger.
const BACKSTOP: f32 = 1.18;
/// Held at the backstop's cap this long (ms) with the rotor still: a grip.
const BACKSTOP_GRIP_MS: f32 = 20.0;
/// A command from the bus reaches full speed from rest in this long (ms); the tuned
/// acceleration limit (0x2100:6) shapes EMG commands only, and the drive climbing back to
/// the backstop's cap. The rotor follows within a few mechanical time constants (1.3 ms).
const BUS_RAMP_MS: f32 = 100.0;
/// The drive off this long (ms) before the memory may be written: the rotor stopped.
const IDLE_FOR_STORAGE_MS: f32 = 20.0;

/// The hand's runtime state.
pub struct Hand {
    mech: Mechanisms,
    last_us: Option<u64>,
    duty: f32,
    code: u8,
    last_command_us: u64,
    need_fresh: bool,
    /// An open or release command arrived after the last halt: it may run during the halt.
    release_ok: bool,
    master_lost: bool,
    rpdo_timeout: bool,
    command_timeout: bool,
    /// The node's NMT state, as its events told it.
    nmt: crate::nmt::NmtState,
    /// The EMG came back to rest since the last halt: it may close again (a patient
    /// contracting while the master restarts the hand does not make it close at once).
    emg_armed: bool,
    thumb_invalid: bool,
    thumb_snapped: bool,
    /// The finger sensor failed: nothing moves, not even a release.
    sensor_fault: bool,
    supervisor: Supervisor,
    /// The EMG controller's state (the first-wins format's holder).
    emg: emg::Controller,
    motor: MotorConstant,
    /// Time the drive has been held at the backstop's cap with the rotor still (ms).
    backstop_ms: f32,
    /// How long the backstop has held with the motor's equation saying the rotor turns.
    stuck_finger_ms: f32,
    /// The backstop's cap has bound the drive since it last went off or reversed.
    backstop_bound: bool,
    /// The trip was last armed at the stop's current (squeezing), else at the contact's.
    trip_at_stop: bool,
    /// The trip's test before each closing from rest.
    trip_test: trip_test::TripTest,
    /// The voltage ramp of the duty (V/s), as the rotor follows it: its acceleration current
    /// rises with a step of the drive and dies with the mechanical time constant.
    ramp_v_per_s: f32,
    stall: Stall,
    stall_state: StallState,
    thermal: Thermal,
    battery: Battery,
    prev_finger_deg: Option<f32>,
    finger_speed_dps: f32,
    /// The most the rotor's back-EMF can be now (V): the applied voltage, or what an unloaded
    /// rotor keeps of a higher one it ran at.
    emf_upper_v: f32,
    emf_sign: f32,
    /// The finger's last readings (deg), newest first: what it moved lately bounds its speed
    /// at an impact, where the filtered speed lags.
    recent_finger_deg: [f32; 21],
    gripping: bool,
    /// A contact force appeared while closing: squeeze slowly up to the limit.
    squeezing: bool,
    grip_mode_at_grip: u8,
    held_force_n: f32,
    faults: u32,
    closing_seen: bool,
    last_dir: i8,
    powered_ms: f32,
    /// How long the drive has been off (ms): storage commits only once the rotor has stopped.
    idle_ms: f32,
    stats_dirty: bool,
    last_store_us: u64,
}

impl Hand {
    /// The application for the mechanism stored in the node's dictionary.
    pub fn new<D: NvmDevice>(node: &Node<D>) -> Hand {
        let v = node.values();
        let ambient = tuning::thermal(v).ambient_c;
        Hand {
            mech: Mechanisms::new(v.of::<0x2600, 11>() as u8),
            last_us: None,
            duty: 0.0,
            code: command::STOP,
            last_command_us: 0,
            need_fresh: false,
            release_ok: false,
            master_lost: false,
            rpdo_timeout: false,
            command_timeout: false,
            nmt: node.state(),
            emg_armed: false,
            thumb_invalid: false,
            thumb_snapped: false,
            sensor_fault: false,
            supervisor: Supervisor::default(),
            emg: emg::Controller::default(),
            motor: MotorConstant::default(),
            backstop_ms: 0.0,
            stuck_finger_ms: 0.0,
            backstop_bound: false,
            trip_at_stop: false,
            trip_test: trip_test::TripTest::default(),
            ramp_v_per_s: 0.0,
            stall: Stall::default(),
            stall_state: StallState::Running,
            thermal: Thermal::new(ambient),
            battery: Battery::new(),
            prev_finger_deg: None,
            finger_speed_dps: 0.0,
            emf_upper_v: 0.0,
            emf_sign: 0.0,
            recent_finger_deg: [f32::NAN; 21],
            gripping: false,
            squeezing: false,
            grip_mode_at_grip: grip_mode::UNKNOWN,
            held_force_n: 0.0,
            faults: 0,
            closing_seen: false,
            last_dir: 0,
            powered_ms: 0.0,
            idle_ms: 0.0,
            stats_dirty: false,
            last_store_us: 0,
        }
    }

    /// The motor constant measured from the back-EMF (V.s/rad), once measured.
    pub fn measured_motor_constant(&self) -> Option<f32> {
        self.motor.measured()
    }

    /// The fault flags (0x2001:9).
    pub fn faults(&self) -> u32 {
        self.faults
    }

    /// Reports why the hand started, once at boot: after a watchdog restart an EMCY (0x6010),
    /// an entry in the error history (0x1003) and one more in the usage statistics
    /// (0x2700:10, committed at once: the motor is off at boot). The EMCY stays active until the
    /// master starts the node, so a master that comes up later still reads it in 0x1001.
    pub fn report_boot<D: NvmDevice>(&mut self, cause: ResetCause, node: &mut Node<D>) {
        if cause != ResetCause::Watchdog {
            return;
        }
        node.raise_error(emcy_code::WATCHDOG_RESET, register::GENERIC, [1, 0, 0, 0, 0]);
        let n = node.values().slot(USAGE_WATCHDOG_RESETS).saturating_add(1);
        node.set_slot(USAGE_WATCHDOG_RESETS, n);
        // Committed before the loop starts: a crash that recurs at once is still counted.
        if node.store_persistent().is_ok() {
            let _ = node.flush_storage(0);
        }
    }

    /// The monitor the watchdog is fed by: the drive the tick returned, the one the shell
    /// applies to the bridge (not the controller's own duty, which a conversion could
    /// betray), keeps the rules every fault sets (no closing in a fault that forbids it,
    /// nothing at all after a finger sensor fault, within the bridge's range). The control
    /// loop feeds the watchdog only when this holds, and otherwise puts the bridge in its
    /// safe state.
    pub fn drive_is_safe(&self, d: &Drive) -> bool {
        let closing_forbidden = self.faults
            & (fault::MASTER_LOST
                | fault::COMMAND_TIMEOUT
                | fault::ROTOR_HOT
                | fault::STATOR_HOT
                | fault::THERMAL_GRADIENT
                | fault::UNDERVOLTAGE
                | fault::THUMB_INVALID
                | fault::THUMB_SNAPPED
                | fault::RPDO_TIMEOUT
                | fault::TRIP_TEST
                | fault::SENSOR_ANY)
            != 0;
        let duty = d.duty_permille;
        duty.unsigned_abs() <= 1000 && !(closing_forbidden && duty > 0) && !(self.sensor_fault && duty != 0)
    }

    /// Handles one event of the node.
    pub fn on_event<D: NvmDevice>(&mut self, now_us: u64, ev: &Event, node: &mut Node<D>) {
        // The master is the node whose heartbeat the first consumer entry watches.
        let master = ((node.values().of::<0x1016, 1>() >> 16) & 0x7F) as u8;
        match *ev {
            Event::Written { index: 0x2000, .. } => {
                let code = BusCommand::read(node.values()).code;
                if code != self.code {
                    self.gripping = false;
                    self.code = code;
                }
                self.last_command_us = now_us;
                // Fresh only in operational: a command written while held (pre-operational)
                // may release, but does not start the hand once the master starts the node.
                if !self.master_lost && !self.rpdo_timeout && self.nmt == crate::nmt::NmtState::Operational {
                    self.need_fresh = false;
                    self.command_timeout = false;
                }
                self.release_ok = code == command::OPEN || code == command::RELEASE;
                if self.release_ok {
                    self.thumb_snapped = false;
                }
            }
            Event::Written { index: 0x2600, sub: 11, .. } => {
                self.mech = Mechanisms::new(node.values().of::<0x2600, 11>() as u8);
            }
            Event::HeartbeatLost { node: n } if n == master => {
                self.master_lost = true;
                self.need_fresh = true;
                self.release_ok = false;
                self.emg_armed = false;
            }
            Event::HeartbeatResumed { node: n } | Event::RemoteBoot { node: n } if n == master => {
                self.master_lost = false;
            }
            Event::RpdoTimeout { .. } => {
                self.rpdo_timeout = true;
                self.need_fresh = true;
                self.release_ok = false;
            }
            Event::RpdoResumed { .. } => self.rpdo_timeout = false,
            Event::State(s) => {
                if s == crate::nmt::NmtState::Operational {
                    node.clear_error(emcy_code::WATCHDOG_RESET);
                }
                // Every change of state is a halt: the commands from before it do not run on,
                // and the EMG must rest before it closes again (permission.rs).
                if s != self.nmt {
                    self.nmt = s;
                    self.need_fresh = true;
                    self.release_ok = false;
                    self.emg_armed = false;
                }
            }
            Event::ResetApplication => {
                // The motor is as hot as it was and the battery as charged: keep those models.
                let (thermal, battery) = (self.thermal, self.battery);
                *self = Hand::new(node);
                self.thermal = thermal;
                self.battery = battery;
            }
            Event::Stored => {
                let _ = node.store_persistent();
                self.stats_dirty = false;
                self.last_store_us = now_us;
            }
            _ => {}
        }
    }

    /// One control tick: reads the sensors, decides, updates the status, returns the drive.
    /// Its phases, in order: the sensors through the calibration ([`Hand::sense`]), their
    /// plausibility and the power and thermal protections ([`Hand::supervise`]), the command
    /// and what may stop it ([`Hand::command`]), the force control ([`Hand::control`]), the
    /// stall, the duty with its backstop and the trip's test ([`Hand::drive`]), then the
    /// faults, EMCYs, statistics and status.
    pub fn tick<D: NvmDevice>(&mut self, now_us: u64, s: &Sensors, node: &mut Node<D>) -> Drive {
        let dt_ms = match self.last_us {
            Some(t) => (now_us.saturating_sub(t) as f32 / 1000.0).clamp(0.0, 100.0),
            None => 1.0,
        };
        self.last_us = Some(now_us);
        let v = node.values();
        let t = Tuning::read(v);
        let sense = self.sense(&t, s, dt_ms);
        let sup = self.supervise(&t, &sense, dt_ms);
        // The EMG controller steps once a tick, whichever source drives the hand (0x2002
        // shows its command to the fitting tools).
        let emg_command = self.emg.step(s.emg_close, s.emg_open, &t.emg);
        let mut cmd = self.command(now_us, &t, emg_command, v, &sense, &sup);
        if node.reset_pending() {
            // A reset of either kind stops and brakes the motor first; the node resets (and
            // commits what is staged) once the rotor has stood still (IDLE_FOR_STORAGE_MS).
            cmd.code = command::STOP;
            cmd.immediate_stop = true;
        }
        let mut ctl = self.control(&t, s, &sense, &sup, &cmd);

        // ---- stall (on the drive actually applied)
        let st = tuning::stall(v);
        let (stall_state, stalled_now) = self.stall.update(
            &st,
            if self.duty != 0.0 { self.duty } else { ctl.target },
            sense.r.current_a,
            sense.r.vbat,
            dt_ms,
        );
        self.stall_state = stall_state;
        if stalled_now && self.duty > 0.0 {
            // A stall while closing is a grip: the worm gear holds what the motor squeezed.
            self.hold_grip(sense.mode, ctl.est.likely_n(ctl.force_n.min(ctl.limit_n)));
        }
        ctl.stop |= stall_state != StallState::Running;

        let (applied, test_action) = self.drive(&t, s, &sense, &sup, &cmd, &ctl, dt_ms);
        node.set_motor_busy(self.idle_ms < IDLE_FOR_STORAGE_MS);

        // ---- faults, EMCYs, statistics, status
        let faults = self.fault_bits(&sup, stall_state);
        self.emcys(node, faults);
        self.statistics(now_us, node, faults, dt_ms);
        self.faults = faults;
        self.publish_status(node, &sense, &ctl, stall_state, faults);
        publish_emg(node, &t.emg, s, emg_command);

        let trip_ma = self.trip_threshold(&t, &sense, &ctl, applied);
        if let trip_test::Action::Pulse { duty_permille, trip_ma } = test_action {
            return Drive { duty_permille, brake: false, trip_ma };
        }
        // Braked whenever the bridge is not driven, a drive under half a per mille included.
        let duty_permille = libm::roundf(self.duty) as i16;
        Drive { duty_permille, brake: duty_permille == 0, trip_ma }
    }

    /// The grip is made: the worm gear holds it, at this most likely force.
    fn hold_grip(&mut self, mode: u8, force_n: f32) {
        self.gripping = true;
        self.grip_mode_at_grip = mode;
        self.held_force_n = force_n;
    }

    /// The sensors through the calibration; the finger's speed and recent travel; the grip
    /// mode the thumb makes; the current the rotor may be braking with.
    fn sense(&mut self, t: &Tuning, s: &Sensors, dt_ms: f32) -> Sense {
        let r = t.calibration.readings(s);
        let finger_deg = r.finger_deg;
        if let Some(p) = self.prev_finger_deg {
            let raw = (finger_deg - p) / (dt_ms.max(0.001) / 1000.0);
            self.finger_speed_dps += (raw - self.finger_speed_dps) * (dt_ms / (10.0 + dt_ms));
        }
        self.prev_finger_deg = Some(finger_deg);
        self.recent_finger_deg.rotate_right(1);
        self.recent_finger_deg[0] = finger_deg;
        let mode = t.calibration.grip_mode(r.thumb_deg);
        let table = *self.mech.table(mode);

        // The current sense gives a magnitude: while the rotor brakes (its back-EMF above the
        // voltage, after a cut) it flows backwards and is no load. It can only do so after the
        // voltage fell, and by at most (back-EMF - V) / R; that much is not counted. (Both
        // signed as the drive; a reversal plugs the motor, which is no braking.)
        let dt = &t.drive;
        let v_applied = self.duty.abs() / 1000.0 * r.vbat;
        let decay = libm::expf(-dt_ms / 1000.0 / (1.5 * dt.tau_m_s()));
        if self.duty.signum() != self.emf_sign {
            self.emf_upper_v = 0.0;
            self.emf_sign = self.duty.signum();
        }
        // A trip braked the bridge some time in the tick: the rotor's back-EMF is what it was,
        // and the whole reading may be its braking current.
        let braking_a = if s.tripped {
            self.emf_upper_v = self.emf_upper_v.max(v_applied);
            r.current_a
        } else {
            self.emf_upper_v = v_applied.max(v_applied + (self.emf_upper_v - v_applied) * decay);
            (self.emf_upper_v - v_applied) / (0.8 * dt.resistance)
        };
        Sense { r, mode, table, braking_a }
    }

    /// The sensors' plausibility and the motor constant measured while they hold; the
    /// battery and the motor's temperatures.
    fn supervise(&mut self, t: &Tuning, sense: &Sense, dt_ms: f32) -> Supervision {
        let (dt, r) = (&t.drive, &sense.r);
        let ke_low = self.motor.ke_low(dt);
        let kt_high = self.motor.kt_high(dt);
        let ctx = supervisor::Context {
            duty: self.duty,
            dt_ms,
            finger_range_deg: (sense.table.closed_deg.min(self.mech.opposed.closed_deg), sense.table.open_deg),
            resistance: dt.resistance,
            ke_low,
            ke_high: kt_high,
            ratio: dt.ratio,
            i0: dt.i0,
            v_full: dt.v_full,
            v_min: t.battery.plausible_min_v,
            emg_active: t.emg_active,
            may_brake: sense.braking_a > 0.05,
        };
        let sensor_faults = self.supervisor.check(r, &ctx);
        self.sensor_fault = sensor_faults & sensor::FINGER != 0;
        let omega_finger = -self.finger_speed_dps.to_radians() * dt.ratio; // > 0 closing
        if sensor_faults == 0 {
            self.motor.update(dt, self.duty, r.vbat, r.current_a, r.finger_deg, dt_ms);
        }
        let b = &t.battery;
        let under = self.battery.update(r.vbat, b.filter_s, dt_ms / 1000.0, b.undervoltage_v, b.hysteresis_v);
        let mut tt = t.thermal;
        if sensor_faults & sensor::TEMPERATURE == 0 {
            // A warmer room than tuned is taken into account; a colder one is not trusted.
            tt.ambient_c = tt.ambient_c.max(r.temperature_c);
        }
        let over = self.thermal.update(&tt, dt.resistance * r.current_a * r.current_a, dt_ms / 1000.0);
        Supervision { sensor_faults, ke_low, omega_finger, under, over }
    }

    /// The command, from the bus or the EMG, and what stops it: the halts (master, RPDO,
    /// command timeout, NMT stopped), which a release may pass; the protective faults, which
    /// forbid closing.
    fn command(
        &mut self,
        now_us: u64,
        t: &Tuning,
        emg_command: i32,
        v: &Values,
        sense: &Sense,
        sup: &Supervision,
    ) -> Commanded {
        let can = !t.emg_active;
        let bus = BusCommand::read(v);
        let (mut code, speed) = if can {
            (bus.code, bus.speed_permille)
        } else {
            let c = emg_command;
            let code = match c.signum() {
                1 => command::CLOSE,
                -1 => command::OPEN,
                _ => command::STOP,
            };
            (code, c.unsigned_abs() as f32)
        };
        if !can && code != self.code {
            self.gripping = false;
            self.code = code;
        }
        let moving = self.duty != 0.0;
        let timeout_ms = t.grip.timeout_ms;
        if can
            && moving
            && timeout_ms > 0.0
            && (now_us.saturating_sub(self.last_command_us) as f32) > timeout_ms * 1000.0
        {
            self.command_timeout = true;
            self.need_fresh = true;
        }
        let (finger_deg, mode) = (sense.r.finger_deg, sense.mode);
        let closing_cmd = matches!(code, command::CLOSE | command::FORCE)
            || code == command::APERTURE && finger_deg > sense.table.angle_for_aperture(bus.aperture_mm);
        self.thumb_invalid = closing_cmd && mode == grip_mode::UNKNOWN && self.mech.mechanism != 0;
        if (self.gripping || self.squeezing)
            && self.grip_mode_at_grip == grip_mode::LATERAL
            && mode != grip_mode::LATERAL
        {
            self.thumb_snapped = true;
            self.gripping = false;
            self.squeezing = false;
        }
        let bus_halted = self.need_fresh || self.master_lost || self.rpdo_timeout || self.command_timeout;
        // Any sensor fault forbids closing; the finger's forbids everything.
        let protective = sup.over.any()
            || sup.under
            || self.thumb_invalid
            || self.thumb_snapped
            || sup.sensor_faults != 0
            || self.trip_test.failed();
        let operational = self.nmt == crate::nmt::NmtState::Operational;
        if !can && emg_command == 0 && operational && !self.master_lost {
            self.emg_armed = true;
        }
        use permission::{Conditions, Direction, Source};
        let conditions = Conditions {
            nmt: self.nmt,
            master_lost: self.master_lost,
            bus_halted,
            fresh_release: self.release_ok,
            protective,
            finger_fault: self.sensor_fault,
            emg_armed: self.emg_armed,
        };
        let source = if can { Source::Bus } else { Source::Emg };
        let release = code == command::RELEASE || code == command::OPEN;
        // Only an open or a release counts as a release: an aperture command, either way,
        // needs what closing needs.
        let direction = if release {
            Some(Direction::Open)
        } else if closing_cmd || code == command::APERTURE {
            Some(Direction::Close)
        } else {
            None
        };
        // The one decision (permission.rs); a stop is always allowed.
        let allowed = direction.is_none_or(|d| permission::permitted(&conditions, source, d)) && !self.sensor_fault;
        // A stop forced by the table is immediate (no deceleration ramp), and so is any
        // command but an opening one where closing is not allowed now (a fault, a halt, a
        // state), and a closing drive still running there: a release allowed in a fault state
        // only ever opens, never ramps a drive down through the fault.
        let may_close = permission::permitted(&conditions, source, Direction::Close);
        let forced = !allowed || direction != Some(Direction::Open) && !may_close;
        if forced {
            code = command::STOP;
        }
        let immediate_stop = forced || !may_close && self.duty > 0.0;
        Commanded { code, speed, can, immediate_stop, bus }
    }

    /// The force control: the target speed of the command, the force the hand can vouch for,
    /// the slow squeeze from a contact up to the limit, the approach speed an impact allows,
    /// the stop at the limit, and the soft end stops.
    fn control(&mut self, t: &Tuning, s: &Sensors, sense: &Sense, sup: &Supervision, cmd: &Commanded) -> Control {
        let (dt, g) = (&t.drive, &t.grip);
        let (r, table, mode) = (&sense.r, &sense.table, sense.mode);
        let (finger_deg, current_a, vbat) = (r.finger_deg, r.current_a, r.vbat);
        let (speed, ke_low) = (cmd.speed, sup.ke_low);
        let max_f = g.max_force_n(mode);
        let (mut target, limit_n) = match cmd.code {
            command::OPEN | command::RELEASE => (-speed * g.max_open_permille / 1000.0, max_f),
            command::CLOSE => (speed * g.max_close_permille / 1000.0, max_f),
            command::FORCE => (speed * g.max_close_permille / 1000.0, cmd.bus.force_n.min(max_f)),
            command::APERTURE => {
                let err = finger_deg - table.angle_for_aperture(cmd.bus.aperture_mm);
                let lim = if err > 0.0 { g.max_close_permille } else { g.max_open_permille };
                let t = if err.abs() < 0.3 { 0.0 } else { (err * 60.0).clamp(-lim, lim) };
                ((t.abs().min(speed * lim / 1000.0)) * t.signum(), max_f)
            }
            _ => (0.0, max_f),
        };

        // ---- the force the hand can vouch for (force::Estimate: every tolerance high)
        let est = Estimate::new(dt, &self.motor, table, finger_deg, FINGER_WINDOW_DEG);
        let accel_a = dt.accel_current_a(self.ramp_v_per_s);
        // Squeezing, the fingers are on the object: a step of the drive raises the current
        // against it, which is load, not a rotor taking up speed (the squeeze's duty steps took
        // 1.10 x off a plant at its tolerance edge so, the estimate low by what it took off).
        let accel_taken = if self.squeezing { 0.0 } else { accel_a };
        let force_n = if self.duty > 0.0 { est.force_n(dt, current_a - sense.braking_a, accel_taken) } else { 0.0 };
        if target > 0.0 && self.gripping {
            target = 0.0; // the grip holds; a new command starts a new one
        }
        // The over-current trip broke a closing drive (Drive::trip_ma): at the contact's current
        // while approaching, at the stop's while squeezing, whatever the current reading says.
        let tripped = s.tripped && self.duty > 0.0;
        let tripped_at_contact = tripped && !self.trip_at_stop;
        // Contact: the rotor's momentum would squeeze past the limit, so slow down at once.
        if self.duty > 0.0 && (force_n > force::contact_n(limit_n) || tripped_at_contact) && !self.squeezing {
            self.squeezing = true;
            self.grip_mode_at_grip = mode;
        }
        if target <= 0.0 {
            self.squeezing = false;
        }
        let rad_per_mm = force::motor_rad_per_mm(dt, table, finger_deg);
        // What a speed limit must assume: a full pack.
        let v_drive = vbat.max(dt.v_full);
        // Squeezing is force control: the duty that drives the current of the force limit, at
        // a motor speed capped so that the stop at the limit overshoots by little.
        let mut squeeze_cut = false;
        if self.squeezing && target > 0.0 {
            let budget = (force::BOUND - force::STOP_FRACTION - 0.03) * limit_n;
            let omega_sq = (g.squeeze_permille / 1000.0 * dt.v_full / dt.kt)
                .min(force::impact_omega(dt, ke_low, budget, rad_per_mm));
            let omega = sup.omega_finger.abs().min(omega_sq);
            let i_max = est.current_for(dt, limit_n);
            let by_current = (i_max * dt.resistance + ke_low * omega) / vbat.max(0.5) * 1000.0;
            let by_speed = (omega_sq * ke_low + current_a * dt.resistance) / v_drive * 1000.0;
            target = by_current.min(by_speed).clamp(0.0, target);
            squeeze_cut = true;
        }
        // Approach: meeting a rigid object with no glove at this speed overshoots, in the
        // reaction time, by at most the budget between the contact and the bound.
        if target > 0.0 && !self.squeezing {
            let budget = force::BOUND * limit_n - force::contact_n(limit_n) - 0.05 * limit_n;
            let omega = force::impact_omega(dt, ke_low, budget, rad_per_mm);
            target = target.min(omega * ke_low / v_drive * 1000.0);
        }
        let mut stop = false;
        // A contact while the drive still closes but the command no longer does (a stop or a
        // release ramping the closing down): stop now rather than ramp on into the object.
        let contact_unwanted = self.duty > 0.0 && target <= 0.0 && force_n > force::contact_n(limit_n);
        let tripped_at_stop = tripped && !tripped_at_contact;
        if self.duty > 0.0 && force_n >= force::STOP_FRACTION * limit_n || contact_unwanted || tripped_at_stop {
            stop = true;
            let at = if tripped_at_stop { force::STOP_FRACTION * limit_n } else { force_n.min(limit_n) };
            self.hold_grip(mode, est.likely_n(at));
            target = 0.0;
        }
        if target < 0.0 {
            self.gripping = false;
            self.held_force_n = 0.0;
        }
        // Soft end stops: at an end stop, stop now, not on the ramp.
        let ends = EndStops { table: *table, finger_deg, zone_deg: g.end_zone_deg };
        let end_factor = ends.factor(target);
        target *= end_factor;
        stop |= end_factor == 0.0 || tripped;
        Control { target, limit_n, est, force_n, accel_a, squeeze_cut, stop, ends }
    }

    /// The duty: slew-limited, safety stops at once, bounded near the end stops and by the
    /// backstop's current cap when closing; the trip's test before a closing from rest.
    /// Returns the duty the tick's current flowed under, and the trip test's action.
    #[allow(clippy::too_many_arguments)]
    fn drive(
        &mut self,
        t: &Tuning,
        s: &Sensors,
        sense: &Sense,
        sup: &Supervision,
        cmd: &Commanded,
        ctl: &Control,
        dt_ms: f32,
    ) -> (f32, trip_test::Action) {
        let (dt, r) = (&t.drive, &sense.r);
        // (After a trip the drive is off for a tick, which re-arms it.)
        let applied = self.duty; // what the current measured this tick flowed under
        if cmd.immediate_stop || ctl.stop {
            self.duty = 0.0;
        } else if ctl.squeeze_cut {
            self.duty = ctl.target; // braking down to the squeeze speed is immediate, not slewed
        } else {
            // The tuned acceleration limit smooths EMG, whose commands are noisy; a command
            // from the bus is deliberate and reaches speed within BUS_RAMP_MS, except once the
            // backstop's cap has bound the drive: climbing back at once onto a cap that
            // jitters with the finger's quantisation, it would sit at the cap's peaks (with
            // the current sense stuck, the force-limit property measured 1.10 of the limit
            // so, 1.00 this way, as with the slow ramp).
            let accel =
                if cmd.can && !self.backstop_bound { 10_000.0 / BUS_RAMP_MS } else { t.grip.accel_permille_per_10ms };
            self.duty = motion::slew(self.duty, ctl.target, accel, t.grip.decel_permille_per_10ms, dt_ms);
        }
        // The zone also bounds the drive itself, whichever way the command points, at once
        // (not on the deceleration slew): at the default slew (5 per mille a ms) a full-speed
        // opening takes 170 ms to slow to the floor, longer than it takes to cross the zone,
        // and a reversal decelerating through zero is still driving into the stop behind it.
        // Both met the open stop at 64 to 87 % and stalled a worn pack into a false battery
        // fault (tests/scenarios/regressions/lateral_release_into_the_open_stop.toml).
        let zone_cap = 1000.0 * ctl.ends.factor(self.duty);
        self.duty = self.duty.clamp(-zone_cap, zone_cap);
        if self.duty > 0.0 {
            self.backstop(dt, sense, sup, ctl, applied, dt_ms);
        } else {
            self.backstop_ms = 0.0;
            self.backstop_bound = false;
        }
        // The trip's test: a closing from rest starts with its pulse, then a tick off.
        let starting = applied == 0.0 && self.duty > 0.0 && self.idle_ms >= IDLE_FOR_STORAGE_MS;
        let test_ma = trip_test::threshold_ma(t.battery.undervoltage_v, dt.resistance);
        let (test_action, _) = self.trip_test.tick(starting, s.tripped, test_ma);
        if test_action != trip_test::Action::Drive {
            self.duty = 0.0;
        }
        // The rotor takes up a step of the drive over tau_m (a hot winding's, the longest):
        // its acceleration current follows the ramp through that lag, not the tick's step.
        let step_ramp = (self.duty - applied).max(0.0) / 1000.0 * r.vbat / (dt_ms.max(0.1) / 1000.0);
        let lag = 1.0 - libm::expf(-dt_ms / 1000.0 / (force::HOT_WINDING * dt.tau_m_s()));
        self.ramp_v_per_s = if step_ramp > self.ramp_v_per_s { step_ramp } else { self.ramp_v_per_s * (1.0 - lag) };
        // Storage waits for the rotor to have stopped (a few mechanical time constants).
        // (A test pulse counts as a drive.)
        let driven = self.duty != 0.0 || test_action != trip_test::Action::Drive;
        self.idle_ms = if driven { 0.0 } else { self.idle_ms + dt_ms };
        (applied, test_action)
    }

    /// The backstop, which does not rest on the current sense: the motor equation's current
    /// cap for the limit (the declared drive train, BACKSTOP over it). The back-EMF credit
    /// from the measured speed, never more than the motor can turn at this voltage (a
    /// glitching position sensor must not unlock a larger current), and never more than the
    /// motor equation says from the current it draws (omega = (V - I R) / ke: zero as soon as
    /// the motor stalls, with no lag).
    fn backstop(&mut self, dt: &DriveTrain, sense: &Sense, sup: &Supervision, ctl: &Control, applied: f32, dt_ms: f32) {
        let (current_a, vbat, ke_low) = (sense.r.current_a, sense.r.vbat, sup.ke_low);
        let from_current = ((applied.max(0.0) / 1000.0 * vbat - current_a * dt.resistance) / dt.kt).max(0.0);
        // What the finger moved in the last 3, 10 and 20 ticks, and a count (two readings'
        // quantisation): bounds on its speed at an impact, before the filtered speed sees it,
        // and at a slow creep, finer than a tick's resolution (0.1 deg a tick is 100 deg/s).
        let bound = |n: usize| {
            let moved = (self.recent_finger_deg[0] - self.recent_finger_deg[n]).abs();
            if moved.is_nan() {
                f32::MAX
            } else {
                (moved + 0.1).to_radians() / (0.001 * n as f32 * dt_ms) * dt.ratio
            }
        };
        let lately = bound(3).min(bound(10)).min(bound(20));
        let omega = sup.omega_finger.abs().min(lately).min(self.duty / 1000.0 * vbat / ke_low).min(from_current);
        let i_cap = ctl.est.backstop_current_for(BACKSTOP * ctl.limit_n);
        // The pack at least full: a battery reading too low must not raise the cap.
        let cap = (i_cap * dt.r_backstop() + ke_low * omega) / vbat.max(dt.v_full) * 1000.0;
        // Held at the cap with the rotor all but still: the motor can push no more, and the
        // grip is made (rather than a stall ground out at the backstop's current). Unless the
        // motor's own equation says the rotor turns (a current seen, and the voltage not
        // spent on it): then the finger that shows it still is stuck, and taking that for a
        // grip would hold a hand that never closed. The finger is blamed (EMCY 0x7300).
        let still = 0.05 * dt.v_full / ke_low;
        let held = cap < self.duty && omega < still;
        // Turning for sure: the voltage left after the current's drop at the highest resistance
        // a winding can have (hot, at its band's top), a count more current, the strongest
        // motor: a stalled motor at any tolerance has none left.
        let sure = (applied.max(0.0) / 1000.0 * vbat - (current_a + 0.035) * dt.r_high()) / dt.kt_top();
        let turning = held && current_a >= 0.5 * dt.i0_low() && sure >= still;
        self.stuck_finger_ms = if turning { self.stuck_finger_ms + dt_ms } else { 0.0 };
        if self.stuck_finger_ms >= BACKSTOP_GRIP_MS {
            self.supervisor.blame(sensor::FINGER);
            self.duty = 0.0;
            return;
        }
        let held = held && !turning;
        self.backstop_ms = if held { self.backstop_ms + dt_ms } else { 0.0 };
        self.backstop_bound |= cap < self.duty;
        self.duty = self.duty.min(cap.max(0.0));
        if self.backstop_ms >= BACKSTOP_GRIP_MS {
            self.duty = 0.0;
            self.hold_grip(sense.mode, ctl.est.likely_n(ctl.force_n.min(ctl.limit_n)));
        }
    }

    /// The fault flags of this tick (0x2001:9).
    fn fault_bits(&self, sup: &Supervision, stall_state: StallState) -> u32 {
        let sensor_faults = sup.sensor_faults;
        let flags = [
            (self.master_lost, fault::MASTER_LOST),
            (self.command_timeout, fault::COMMAND_TIMEOUT),
            (stall_state != StallState::Running, fault::STALL),
            (sup.over.rotor, fault::ROTOR_HOT),
            (sup.over.stator, fault::STATOR_HOT),
            (sup.over.difference, fault::THERMAL_GRADIENT),
            (sup.under, fault::UNDERVOLTAGE),
            (self.thumb_invalid, fault::THUMB_INVALID),
            (self.sensor_fault, fault::SENSOR),
            (sensor_faults & sensor::CURRENT != 0, fault::CURRENT_SENSOR),
            (sensor_faults & sensor::BATTERY != 0, fault::BATTERY_SENSOR),
            (sensor_faults & sensor::THUMB != 0, fault::THUMB_SENSOR),
            (sensor_faults & sensor::TEMPERATURE != 0, fault::TEMPERATURE_SENSOR),
            (sensor_faults & sensor::EMG != 0, fault::EMG_SENSOR),
            (self.thumb_snapped, fault::THUMB_SNAPPED),
            (self.rpdo_timeout, fault::RPDO_TIMEOUT),
            (self.trip_test.failed(), fault::TRIP_TEST),
        ];
        flags.iter().filter(|(on, _)| *on).fold(0, |f, (_, bit)| f | bit)
    }

    /// The hand status (0x2001): state, mode, aperture, force, angles, current, battery,
    /// faults, temperatures, stall.
    fn publish_status<D: NvmDevice>(
        &self,
        node: &mut Node<D>,
        sense: &Sense,
        ctl: &Control,
        stall_state: StallState,
        faults: u32,
    ) {
        let st_code = if self.duty < 0.0 {
            state::OPENING
        } else if self.duty > 0.0 {
            state::CLOSING
        } else if faults & !(fault::STALL | fault::MASTER_LOST) != 0 || self.master_lost {
            state::FAULT
        } else if stall_state != StallState::Running {
            state::STALLED
        } else if self.gripping {
            state::GRIPPING
        } else {
            state::HOLDING
        };
        // The status shows the most likely force; the limit acts on the estimate's top.
        let shown_force = if self.gripping { self.held_force_n } else { ctl.est.likely_n(ctl.force_n) };
        let r = &sense.r;
        let aperture_mm = sense.table.aperture_mm(r.finger_deg);
        let clamp16 = |x: f32| x.clamp(i16::MIN as f32, i16::MAX as f32) as i16 as u16 as u32;
        node.set_slot(STATUS_STATE, st_code as u32);
        node.set_slot(STATUS_MODE, sense.mode as u32);
        node.set_slot(STATUS_APERTURE, (aperture_mm * 10.0).clamp(0.0, 65535.0) as u32);
        node.set_slot(STATUS_FORCE, (shown_force * 10.0).clamp(0.0, 65535.0) as u32);
        node.set_slot(STATUS_FINGER, clamp16(r.finger_deg * 100.0));
        node.set_slot(STATUS_THUMB, clamp16(r.thumb_deg * 100.0));
        node.set_slot(STATUS_CURRENT, clamp16(r.current_a * 1000.0 * if self.duty < 0.0 { -1.0 } else { 1.0 }));
        node.set_slot(STATUS_BATTERY, (self.battery.filtered_v.unwrap_or(0.0) * 1000.0).clamp(0.0, 65535.0) as u32);
        node.set_slot(STATUS_FAULTS, faults);
        node.set_slot(STATUS_ROTOR, clamp16(self.thermal.rotor_c * 10.0));
        node.set_slot(STATUS_STATOR, clamp16(self.thermal.stator_c * 10.0));
        let stall = match stall_state {
            StallState::Running => 0,
            StallState::Short => 1,
            StallState::Long => 2,
        };
        node.set_slot(STATUS_STALL, stall);
    }

    /// The over-current trip's threshold for the next tick (mA): where the estimate, its
    /// acceleration current taken off, shows a contact while approaching, and the stop while
    /// squeezing. The comparator sees the current itself, not a tick's sample. On top of the
    /// earlier ramps' acceleration current (at its largest at the tick's start), a step up of
    /// the drive adds its step over the winding (a cold one, 20 % under the declared
    /// resistance) at once, which only dies from there as the rotor takes it up: at no instant
    /// of the tick is the step's own acceleration current above that. (An allowance for the
    /// next tick's ramp current, added here before, counted the same step twice.)
    fn trip_threshold(&mut self, t: &Tuning, sense: &Sense, ctl: &Control, applied: f32) -> u16 {
        if self.duty <= 0.0 {
            return Drive::NO_TRIP;
        }
        let dt = &t.drive;
        let step_a = (self.duty - applied).max(0.0) / 1000.0 * sense.r.vbat / (0.8 * dt.resistance);
        self.trip_at_stop = self.squeezing;
        let at_n = if self.squeezing { force::STOP_FRACTION * ctl.limit_n } else { force::contact_n(ctl.limit_n) };
        let trip_a = ctl.est.current_for(dt, at_n) + ctl.accel_a + step_a;
        (trip_a * 1000.0).clamp(0.0, (Drive::NO_TRIP - 1) as f32) as u16
    }

    fn emcys<D: NvmDevice>(&mut self, node: &mut Node<D>, faults: u32) {
        let rose = faults & !self.faults;
        let fell = self.faults & !faults;
        let table: [(u32, u16, u8); 13] = [
            (fault::COMMAND_TIMEOUT, emcy_code::COMMAND_TIMEOUT, register::COMMUNICATION),
            (fault::STALL, emcy_code::STALL, register::CURRENT),
            (fault::UNDERVOLTAGE, emcy_code::UNDERVOLTAGE, register::VOLTAGE),
            (fault::THUMB_INVALID, emcy_code::THUMB_INVALID, register::MANUFACTURER),
            (fault::SENSOR, emcy_code::SENSOR, register::GENERIC),
            (fault::CURRENT_SENSOR, emcy_code::CURRENT_SENSOR, register::CURRENT),
            (fault::BATTERY_SENSOR, emcy_code::BATTERY_SENSOR, register::VOLTAGE),
            (fault::THUMB_SENSOR, emcy_code::THUMB_SENSOR, register::GENERIC),
            (fault::TEMPERATURE_SENSOR, emcy_code::TEMPERATURE_SENSOR, register::TEMPERATURE),
            (fault::EMG_SENSOR, emcy_code::EMG_SENSOR, register::GENERIC),
            (fault::THUMB_SNAPPED, emcy_code::THUMB_SNAPPED, register::MANUFACTURER),
            (fault::TRIP_TEST, emcy_code::TRIP_TEST, register::CURRENT),
            (
                fault::ROTOR_HOT | fault::STATOR_HOT | fault::THERMAL_GRADIENT,
                emcy_code::TEMPERATURE,
                register::TEMPERATURE,
            ),
        ];
        for (bits, code, reg) in table {
            let (r, t) = (self.thermal.rotor_c as i16, self.thermal.stator_c as i16);
            if rose & bits != 0 && !node.error_active(code) {
                let info = if code == emcy_code::TEMPERATURE {
                    let (a, b) = (r.to_le_bytes(), t.to_le_bytes());
                    [a[0], a[1], b[0], b[1], 0]
                } else {
                    [0; 5]
                };
                node.raise_error(code, reg, info);
            } else if fell & bits != 0 && faults & bits == 0 {
                node.clear_error(code);
            }
        }
    }

    fn statistics<D: NvmDevice>(&mut self, now_us: u64, node: &mut Node<D>, faults: u32, dt_ms: f32) {
        let bump = |slot: usize, node: &mut Node<D>| {
            let n = node.values().slot(slot).saturating_add(1);
            node.set_slot(slot, n);
            true
        };
        let mut dirty = false;
        let rose = faults & !self.faults;
        if rose & fault::STALL != 0 {
            dirty |= bump(USAGE_STALLS, node);
        }
        if rose & (fault::ROTOR_HOT | fault::STATOR_HOT | fault::THERMAL_GRADIENT) != 0
            && self.faults & (fault::ROTOR_HOT | fault::STATOR_HOT | fault::THERMAL_GRADIENT) == 0
        {
            dirty |= bump(USAGE_THERMAL, node);
        }
        if rose & fault::UNDERVOLTAGE != 0 {
            dirty |= bump(USAGE_UNDERVOLTAGE, node);
        }
        let dir = if self.duty > 0.0 {
            1
        } else if self.duty < 0.0 {
            -1
        } else {
            0
        };
        if dir != 0 && self.last_dir != 0 && dir != self.last_dir {
            dirty |= bump(USAGE_REVERSALS, node);
        }
        if dir == 1 {
            self.closing_seen = true;
        }
        if dir == -1 && self.closing_seen {
            self.closing_seen = false;
            dirty |= bump(USAGE_CYCLES, node);
        }
        if dir != 0 {
            self.last_dir = dir;
        }
        self.powered_ms += dt_ms;
        if self.powered_ms >= 1000.0 {
            self.powered_ms -= 1000.0;
            let t = node.values().slot(USAGE_POWERED_S).saturating_add(1);
            node.set_slot(USAGE_POWERED_S, t);
        }
        let f = (self.held_force_n * 10.0) as u32;
        if self.gripping && f > node.values().slot(USAGE_PEAK_FORCE) {
            node.set_slot(USAGE_PEAK_FORCE, f.min(65535));
            dirty = true;
        }
        self.stats_dirty |= dirty;
        let interval_us = node.values().slot(USAGE_STORE_INTERVAL) as u64 * 1_000_000;
        if self.stats_dirty && now_us.saturating_sub(self.last_store_us) >= interval_us {
            // Rate-limited: a day of heavy use writes at most 24 h / interval records. A failing
            // store is tried again one interval later, not on every tick.
            self.last_store_us = now_us;
            if node.store_persistent().is_ok() {
                self.stats_dirty = false;
            }
        }
    }
}

/// The EMG levels (0x2002), for the fitting tools: each channel after the electrode swap,
/// the command they make, and which are above their dead zones. Published whichever source
/// drives the hand, so that a prosthetist can watch the signals before switching to them.
fn publish_emg<D: NvmDevice>(node: &mut Node<D>, t: &emg::EmgTuning, s: &Sensors, command: i32) {
    let (close, open) = emg::channels(s.emg_close, s.emg_open, t);
    let command = command.clamp(-1000, 1000) as i16;
    let (close_on, open_on) = (close > t.dead_close, open > t.dead_open);
    let flags = u32::from(close_on) | u32::from(open_on) << 1 | u32::from(close_on && open_on) << 2;
    node.set_slot(EMG_CLOSE_LEVEL, close as u32);
    node.set_slot(EMG_OPEN_LEVEL, open as u32);
    node.set_slot(EMG_COMMAND, command as u16 as u32);
    node.set_slot(EMG_FLAGS, flags);
}

/// The hand's checks on every write: consistency between entries (beyond each one's range).
#[derive(Clone, Copy, Debug, Default)]
pub struct HandHooks;

impl Hooks for HandHooks {
    fn check_write(&mut self, v: &Values, e: &EntryRef, raw: u32, _origin: Origin) -> Result<(), AbortCode> {
        let inconsistent = AbortCode(0x0609_0036); // "maximum value is less than minimum value"
                                                   // Raw against raw: each pair shares its type and scale.
        let signed = |raw: u32| myohand_od::DataType::Integer16.from_raw_u32(raw);
        let (x, sx) = (raw, signed(raw));
        match (e.index(), e.subindex()) {
            (0x2200, 2) if x >= v.of::<0x2200, 4>() => Err(inconsistent),
            (0x2200, 3) if x >= v.of::<0x2200, 5>() => Err(inconsistent),
            (0x2200, 4) if x <= v.of::<0x2200, 2>() => Err(inconsistent),
            (0x2200, 5) if x <= v.of::<0x2200, 3>() => Err(inconsistent),
            (0x2600, 9) if sx >= signed(v.of::<0x2600, 10>()) => Err(inconsistent),
            (0x2600, 10) if sx <= signed(v.of::<0x2600, 9>()) => Err(inconsistent),
            (0x2400, 7) if sx <= signed(v.of::<0x2400, 5>()) => Err(inconsistent),
            (0x2400, 6) if sx <= signed(v.of::<0x2400, 5>()) => Err(inconsistent),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RamNvm;

    #[test]
    fn the_watchdog_monitor_refuses_a_drive_that_breaks_a_fault_rule() {
        let node = Node::new(16, RamNvm::default(), 0);
        let mut h = Hand::new(&node);
        let drive = |duty_permille| Drive { duty_permille, ..Drive::default() };
        // The drive applied is judged, not the controller's duty.
        h.duty = 0.0;
        assert!(h.drive_is_safe(&drive(500)), "closing with no fault");
        // Every fault that forbids closing (docs/safety.md, "The safe state"), one by one.
        for f in [
            fault::MASTER_LOST,
            fault::COMMAND_TIMEOUT,
            fault::ROTOR_HOT,
            fault::STATOR_HOT,
            fault::THERMAL_GRADIENT,
            fault::UNDERVOLTAGE,
            fault::THUMB_INVALID,
            fault::THUMB_SNAPPED,
            fault::RPDO_TIMEOUT,
            fault::SENSOR,
            fault::CURRENT_SENSOR,
            fault::BATTERY_SENSOR,
            fault::THUMB_SENSOR,
            fault::TEMPERATURE_SENSOR,
            fault::EMG_SENSOR,
            fault::TRIP_TEST,
        ] {
            h.faults = f;
            assert!(!h.drive_is_safe(&drive(500)), "closing in fault {f:x}");
        }
        // A stall does not forbid closing (a stronger command or a reversal restarts).
        h.faults = fault::STALL;
        assert!(h.drive_is_safe(&drive(500)), "closing after a stall");
        h.faults = fault::MASTER_LOST;
        assert!(h.drive_is_safe(&drive(-300)), "a release in a fault that forbids closing");
        h.faults = fault::STALL;
        h.sensor_fault = true;
        assert!(!h.drive_is_safe(&drive(-300)), "nothing moves after a finger sensor fault");
        assert!(h.drive_is_safe(&drive(0)));
        h.sensor_fault = false;
        h.faults = 0;
        assert!(!h.drive_is_safe(&drive(1500)), "beyond the bridge's range");
        assert!(!h.drive_is_safe(&drive(-1001)));
        // A controller that says 0 while the drive closes in a fault: refused.
        h.faults = fault::COMMAND_TIMEOUT;
        h.duty = 0.0;
        assert!(!h.drive_is_safe(&drive(200)));
    }
}
