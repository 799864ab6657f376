//! The hand's CANopen node: the composition of the services and the dispatch between them.
//! Sans-I/O: fed frames and time ([`Node::handle_frame`], [`Node::handle_timeout`]),
//! drained of frames ([`Node::poll_transmit`]) and events ([`Node::poll_event`]);
//! [`Node::poll_timeout`] says when to call again.
//!
//! A frame enters at [`Node::handle_frame`] and goes, by identifier, to [`crate::lss`]
//! (0x7E5), [`crate::nmt`] (0x000), the heartbeat consumers ([`crate::heartbeat`],
//! 0x701-0x77F), the SDO server ([`crate::sdo`], 0x600 + id), SYNC (0x1005) or an RPDO
//! ([`crate::pdo`]). Each service owns its state and returns what it needs done; the node
//! carries it out: frames into the transmit queue, writes through the one write pipeline
//! (range, lock, the service's own check, the application's [`Hooks`], then the side
//! effect), errors into [`crate::emcy`].

use heapless::Deque;
use myohand_od::{EntryRef, WriteHook};

use crate::abort::AbortCode;
use crate::access_key::{self, AccessKey};
use crate::emcy::{self, history, Emcy};
use crate::frame::CanFrame;
use crate::hand::usage;
use crate::heartbeat::{ConsumerEvent, Consumers, Producer, Verdict};
use crate::lss::{Lss, LssAddress};
pub use crate::lss::{BIT_RATES as LSS_BIT_RATES, UNCONFIGURED};
use crate::nmt::{self, Heartbeat, NmtCommand, NmtState, Service};
use crate::pdo::{self, Pdos};
use crate::sdo::{SdoDictionary, SdoServer, MAX_OBJECT};
use crate::storage::parameters;
use crate::storage::{Group, NvmDevice, ParamStore, Step, BANK_SIZE};
use crate::values::{Values, LABEL_INDEX};
use myohand_wire::cob;

const ERROR_REGISTER: usize = myohand_od::ordinal(0x1001, 0);
const SYNC_COB: usize = myohand_od::ordinal(0x1005, 0);
const EMCY_COB: usize = myohand_od::ordinal(0x1014, 0);
const EMCY_INHIBIT: usize = myohand_od::ordinal(0x1015, 0);
const UNLOCKED: usize = myohand_od::ordinal(0x2F00, 2);
const STORAGE_PENDING: usize = myohand_od::ordinal(0x2900, 1);
const STORAGE_COMMITS: usize = myohand_od::ordinal(0x2900, 2);
const STORAGE_FAILED: usize = myohand_od::ordinal(0x2900, 3);
const STORAGE_ERASES: usize = myohand_od::ordinal(0x2900, 4);
/// EMCY of a commit the memory refused (CiA 301: device hardware).
pub const STORAGE_ERROR: u16 = 0x5000;

/// Where a write came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Origin {
    Sdo,
    Rpdo(u8),
}

/// What the node tells the application.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    /// The NMT state changed.
    State(NmtState),
    /// Reset node: the application resets its own state (the dictionary is already reset).
    ResetApplication,
    /// A write took effect.
    Written {
        index: u16,
        sub: u8,
        origin: Origin,
    },
    /// A watched node's heartbeat stopped, came back, or it rebooted.
    HeartbeatLost {
        node: u8,
    },
    HeartbeatResumed {
        node: u8,
    },
    RemoteBoot {
        node: u8,
    },
    /// An RPDO with an event timer stopped arriving / arrives again (PDO number 1-4).
    RpdoTimeout {
        pdo: u8,
    },
    RpdoResumed {
        pdo: u8,
    },
    /// An RPDO was refused (range, lock or the application); nothing of it was applied.
    RpdoRefused {
        pdo: u8,
        code: AbortCode,
    },
    /// A SYNC was received.
    Sync {
        counter: Option<u8>,
    },
    /// Parameters were stored (0x1010) or the defaults scheduled (0x1011).
    Stored,
    DefaultsRestored,
    /// LSS "activate bit timing": the shell switches the controller to this bit rate after
    /// the delay (CiA 305: wait, switch, wait again before sending).
    ActivateBitRate {
        kbit: u16,
        delay_ms: u16,
    },
}

/// The application's say on every write, before it takes effect (SDO and RPDO alike).
pub trait Hooks {
    /// Return an abort code to refuse `raw` for `entry`; `values` holds the current values
    /// (for an RPDO, with its earlier mapped entries already applied).
    fn check_write(
        &mut self,
        _values: &Values,
        _entry: &EntryRef,
        _raw: u32,
        _origin: Origin,
    ) -> Result<(), AbortCode> {
        Ok(())
    }
}

/// No application: every valid write is accepted.
impl Hooks for () {}

/// The node.
pub struct Node<D: NvmDevice> {
    node_id: u8,
    state: NmtState,
    values: Values,
    sdo: SdoServer,
    store: ParamStore<D>,
    producer: Producer,
    consumers: Consumers,
    pdos: Pdos,
    emcy: Emcy,
    lss: Lss,
    key: AccessKey,
    /// The motor moves (the application's say): no flash operation then.
    motor_busy: bool,
    /// An NMT reset received and not yet carried out: it waits until the application has
    /// stopped and braked the motor ([`Node::reset_pending`]), since the reset commits what
    /// is staged to the memory, and a page erase stalls the control loop.
    reset_pending: Option<NmtCommand>,
    tx: Deque<CanFrame, 48>,
    events: Deque<Event, 32>,
    /// Frames and events dropped because the shell did not drain them.
    pub overflows: u32,
}

impl<D: NvmDevice> Node<D> {
    /// A node with the stored parameters (or the defaults); an LSS-assigned id in storage
    /// overrides `node_id`. Boots at once (boot-up frame) unless the id is [`UNCONFIGURED`].
    pub fn new(node_id: u8, nvm: D, now_us: u64) -> Node<D> {
        let mut store = ParamStore::new(nvm);
        let mut buf = [0u8; BANK_SIZE];
        let stored = store.load(Group::Lss, &mut buf);
        let id = match stored {
            Some(1..) if (1..=127).contains(&buf[0]) => buf[0],
            _ => node_id,
        };
        let bit_rate_kbit = match stored {
            Some(2..) => LSS_BIT_RATES.get(buf[1] as usize).copied().flatten().unwrap_or(1000),
            _ => 1000,
        };
        let address = LssAddress {
            vendor_id: myohand_od::table::VENDOR_ID,
            product_code: myohand_od::table::PRODUCT_CODE,
            revision: myohand_od::table::REVISION,
            serial: 0,
        };
        let mut node = Node {
            node_id: id,
            state: NmtState::Initialising,
            values: Values::defaults(id),
            sdo: SdoServer::new(),
            store,
            producer: Producer::default(),
            consumers: Consumers::default(),
            pdos: Pdos::default(),
            emcy: Emcy::default(),
            lss: Lss::new(address, id, bit_rate_kbit),
            key: AccessKey::default(),
            motor_busy: false,
            reset_pending: None,
            tx: Deque::new(),
            events: Deque::new(),
            overflows: 0,
        };
        node.load_all();
        node.lss.readdress(node.lss_address());
        if id != UNCONFIGURED {
            node.boot(now_us);
        }
        node
    }

    fn lss_address(&self) -> LssAddress {
        LssAddress {
            vendor_id: self.values.of::<0x1018, 1>(),
            product_code: self.values.of::<0x1018, 2>(),
            revision: self.values.of::<0x1018, 3>(),
            serial: self.values.of::<0x1018, 4>(),
        }
    }

    fn load_all(&mut self) {
        for g in [Group::Communication, Group::Application, Group::Persistent, Group::Calibration] {
            self.store.load_values(&mut self.values, g);
        }
    }

    // ------------------------------------------------------------------ accessors

    pub fn node_id(&self) -> u8 {
        self.node_id
    }
    pub fn state(&self) -> NmtState {
        self.state
    }
    pub fn values(&self) -> &Values {
        &self.values
    }
    /// The device's own write at a fixed address (status, statistics): no access checks,
    /// PDOs see the change. The address is checked when built ([`Values::of`]).
    pub fn set_of<const INDEX: u16, const SUB: u8>(&mut self, raw: u32) {
        self.values.set_of::<INDEX, SUB>(raw);
    }
    /// The device's own write at a value slot (see `myohand_od::ordinal`).
    pub fn set_slot(&mut self, slot: usize, raw: u32) {
        self.values.set_slot(slot, raw);
    }
    /// The raw value at a fixed address (checked when built, as [`Values::of`]).
    pub fn of<const INDEX: u16, const SUB: u8>(&self) -> u32 {
        self.values.of::<INDEX, SUB>()
    }
    /// The raw value at a computed address; `None` where the dictionary has no such entry.
    pub fn get(&self, index: u16, sub: u8) -> Option<u32> {
        self.values.lookup(index, sub)
    }
    pub fn storage(&mut self) -> &mut ParamStore<D> {
        &mut self.store
    }
    /// The bus bit rate in force (kbit/s): stored by LSS, 1000 by default.
    pub fn bit_rate_kbit(&self) -> u16 {
        self.lss.bit_rate_kbit()
    }
    /// Is an SDO segmented or block transfer in progress?
    pub fn sdo_busy(&self) -> bool {
        self.sdo.busy()
    }
    /// Is the access key entered (0x2F00:2)?
    pub fn unlocked(&self) -> bool {
        self.key.unlocked()
    }
    /// Sets the identity serial number (production data: 0x1018:4).
    pub fn set_serial(&mut self, serial: u32) {
        self.values.set_of::<0x1018, 4>(serial);
        self.lss.readdress(self.lss_address());
    }

    // ------------------------------------------------------------------ queues

    fn send(&mut self, id: u16, data: &[u8]) {
        if let Some(f) = CanFrame::new(id, data) {
            self.send_frame(f);
        }
    }

    fn send_frame(&mut self, f: CanFrame) {
        if self.tx.push_back(f).is_err() {
            self.overflows += 1;
        }
    }

    fn event(&mut self, e: Event) {
        if self.events.push_back(e).is_err() {
            self.overflows += 1;
        }
    }

    fn sdo_cob(&self) -> u16 {
        cob::sdo_tx(self.node_id)
    }

    /// The next frame to put on the bus: the queued ones, then the segments of a block
    /// upload's sub-block, pulled one at a time.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front().or_else(|| {
            let data = self.sdo.poll_transmit()?;
            CanFrame::new(self.sdo_cob(), &data)
        })
    }

    /// The next event for the application.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Node::handle_timeout`] must run next (absolute, microseconds).
    pub fn poll_timeout(&self) -> Option<u64> {
        if self.reset_pending.is_some() && !self.motor_busy {
            return Some(0); // the reset is due now
        }
        let pdos = if self.state == NmtState::Operational { self.pdos.deadline_us() } else { None };
        [
            self.producer.deadline_us(),
            self.sdo.deadline_us(),
            self.emcy.deadline_us(),
            self.key.deadline_us(),
            self.consumers.deadline_us(),
            pdos,
        ]
        .into_iter()
        .flatten()
        .min()
    }

    // ------------------------------------------------------------------ NMT

    fn set_state(&mut self, s: NmtState) {
        if self.state != s {
            self.state = s;
            self.event(Event::State(s));
            if s == NmtState::Operational {
                self.pdos.start();
            }
        }
    }

    fn boot(&mut self, now_us: u64) {
        self.pdos.restart(&self.values);
        self.sdo.reset();
        self.consumers.configure(&self.values);
        self.producer.configure(now_us, self.values.of::<0x1017, 0>() as u16);
        self.state = NmtState::Initialising;
        self.send_frame(Heartbeat::new(self.node_id, NmtState::Initialising).to_frame());
        self.set_state(NmtState::PreOperational);
        // Locked; a throttle of wrong keys outlives the reset, and is reported again.
        self.key.boot(now_us, &self.values);
        if AccessKey::throttled(&self.values) {
            self.raise_key_throttle();
        }
    }

    fn raise_key_throttle(&mut self) {
        let streak = self.values.of::<{ access_key::INDEX }, { access_key::SUB_STREAK }>().min(0xFFFF) as u16;
        let [lo, hi] = streak.to_le_bytes();
        self.raise_error(myohand_od::emcy_code::ACCESS_THROTTLED, emcy::register::MANUFACTURER, [lo, hi, 0, 0, 0]);
    }

    fn nmt(&mut self, _now_us: u64, data: &[u8]) {
        let Some(cmd) = nmt::addressed(data, self.node_id, self.node_id == UNCONFIGURED) else { return };
        if let Some(s) = nmt::target_state(cmd) {
            return self.set_state(s);
        }
        // A reset waits for the motor: the application stops and brakes it, then the next
        // `handle_timeout` carries the reset out (a reset node over a reset communication).
        self.reset_pending = match (self.reset_pending, cmd) {
            (Some(NmtCommand::ResetNode), _) => Some(NmtCommand::ResetNode),
            _ => Some(cmd),
        };
    }

    /// A reset was received and waits for the motor to stop: the application stops and
    /// brakes it at once, and lets the node know by [`Node::set_motor_busy`].
    pub fn reset_pending(&self) -> bool {
        self.reset_pending.is_some()
    }

    /// The reset, once the motor is still.
    fn reset(&mut self, now_us: u64, cmd: NmtCommand) {
        // What is staged is committed first, the motor braked: the reload below reads it.
        let _ = self.store.flush(now_us);
        if cmd == NmtCommand::ResetNode {
            self.values = Values::defaults(self.node_id);
            self.load_all();
            self.event(Event::ResetApplication);
        } else {
            self.store.load_values(&mut self.values, Group::Communication);
        }
        self.emcy.reset();
        self.adopt_lss_id();
        self.boot(now_us);
    }

    fn adopt_lss_id(&mut self) {
        let pending = self.lss.pending_node_id();
        if pending != self.node_id && (1..=127).contains(&pending) {
            self.lss.adopt_pending();
            self.node_id = pending;
            let v = self.values.clone();
            self.values = Values::defaults(pending);
            // Keep everything but the node-id-relative defaults, which follow the new id.
            for e in myohand_od::entries() {
                if !matches!(e.sub.default, myohand_od::DefaultValue::NodeIdPlus(_)) {
                    self.values.set(&e, v.get(&e));
                }
            }
            self.values.set_label(v.label());
        }
    }

    // ------------------------------------------------------------------ frames

    /// Handles one received frame (from any `embedded-can` frame type).
    pub fn handle_can<F: embedded_can::Frame>(&mut self, now_us: u64, frame: &F, hooks: &mut impl Hooks) {
        if let Some(f) = CanFrame::from_frame(frame) {
            self.handle_frame(now_us, &f, hooks);
        }
    }

    /// Handles one received frame: the dispatch by identifier and NMT state. While a reset
    /// waits for the motor, nothing is handled: the node is resetting.
    pub fn handle_frame(&mut self, now_us: u64, frame: &CanFrame, hooks: &mut impl Hooks) {
        if self.reset_pending.is_some() {
            return;
        }
        let id = frame.id();
        let data = frame.data();
        if id == crate::lss::MASTER_COB {
            return self.lss_frame(now_us, data);
        }
        if id == cob::NMT {
            return self.nmt(now_us, data);
        }
        if self.node_id == UNCONFIGURED || self.state == NmtState::Initialising {
            return;
        }
        if cob::error_control_node(id).is_some() {
            if let Some(Heartbeat { node, state }) = Heartbeat::decode(frame) {
                let behaviour = self.values.of::<0x1029, 1>();
                for v in self.consumers.on_heartbeat(now_us, node, state, behaviour, self.state) {
                    self.consumer_verdict(v);
                }
            }
            return;
        }
        if !nmt::accepts(self.state, Service::Sdo) {
            return; // only NMT and error control while stopped
        }
        if id == cob::sdo_rx(self.node_id) {
            return self.sdo_frame(now_us, data, hooks);
        }
        if id == (self.values.slot(SYNC_COB) & 0x7FF) as u16 && data.len() <= 1 {
            return self.sync(now_us, data.first().copied(), hooks);
        }
        if nmt::accepts(self.state, Service::Pdo) {
            if let Some(actions) = self.pdos.receive(now_us, id, data) {
                self.pdo_actions(actions, hooks);
            }
        }
    }

    fn sdo_frame(&mut self, now_us: u64, data: &[u8], hooks: &mut impl Hooks) {
        let mut sdo = core::mem::take(&mut self.sdo);
        // One answer per request (a block upload's segments are pulled later).
        let mut out: heapless::Vec<[u8; 8], 2> = heapless::Vec::new();
        sdo.handle(now_us, data, &mut Dict { node: self, hooks, now_us }, &mut |f| {
            let _ = out.push(f);
        });
        self.sdo = sdo;
        for f in out {
            self.send(self.sdo_cob(), &f);
        }
    }

    fn lss_frame(&mut self, now_us: u64, data: &[u8]) {
        let unlocked = self.unlocked();
        let a = self.lss.handle(data, self.node_id, unlocked);
        if let Some((id, rate)) = a.store {
            // Kept across power cycles: the assigned id and bit rate (committed with the
            // motor idle, as every record).
            let ok = self.store.stage(Group::Lss, &[id, rate]).is_ok();
            self.send(crate::lss::SLAVE_COB, &Lss::stored(ok));
        }
        if let Some(resp) = a.respond {
            self.send(crate::lss::SLAVE_COB, &resp);
        }
        if let Some((kbit, delay_ms)) = a.activate {
            self.event(Event::ActivateBitRate { kbit, delay_ms });
        }
        if a.boot {
            self.adopt_lss_id();
            self.boot(now_us);
        }
    }

    fn consumer_verdict(&mut self, v: Verdict) {
        match v.event {
            ConsumerEvent::Lost { node } => {
                self.event(Event::HeartbeatLost { node });
                // Each lost node goes into the history, though the EMCY is raised once.
                self.emcy.raise(emcy::code::HEARTBEAT, emcy::register::COMMUNICATION, [node, 0, 0, 0, 0]);
                history::record(&mut self.values, emcy::code::HEARTBEAT as u32 | (node as u32) << 16);
            }
            ConsumerEvent::Resumed { node } => self.event(Event::HeartbeatResumed { node }),
            ConsumerEvent::Boot { node } => self.event(Event::RemoteBoot { node }),
        }
        if !v.error_active {
            self.emcy.clear(emcy::code::HEARTBEAT);
        }
        if let Some(s) = v.enter {
            self.set_state(s);
        }
    }

    fn sync(&mut self, now_us: u64, counter: Option<u8>, hooks: &mut impl Hooks) {
        self.event(Event::Sync { counter });
        if nmt::accepts(self.state, Service::Pdo) {
            let received = self.pdos.sync_receive();
            self.pdo_actions(received, hooks);
            let sent = self.pdos.sync_transmit(now_us, &self.values);
            self.pdo_actions(sent, hooks);
        }
    }

    /// Carries out what the PDO service asks.
    fn pdo_actions(&mut self, actions: pdo::Actions, hooks: &mut impl Hooks) {
        for a in actions {
            if let Some((pdo, data, len)) = self.pdo_action(a) {
                self.rpdo_apply(pdo, &data[..len], hooks);
            }
        }
    }

    /// Carries out one PDO action but an RPDO's application, which it returns (the one that
    /// needs the application's hooks; apart, so that this is not built once per hook type).
    fn pdo_action(&mut self, a: pdo::Action) -> Option<(usize, [u8; 8], usize)> {
        match a {
            pdo::Action::Send { cob, data, len } => self.send(cob, &data[..len]),
            pdo::Action::Apply { pdo, data, len } => return Some((pdo, data, len)),
            pdo::Action::Timeout { pdo } => {
                self.event(Event::RpdoTimeout { pdo: pdo as u8 + 1 });
                self.raise_comm_error(emcy::code::RPDO_TIMEOUT, pdo as u8 + 1);
            }
            pdo::Action::Resumed { pdo } => {
                self.event(Event::RpdoResumed { pdo: pdo as u8 + 1 });
                self.clear_error(emcy::code::RPDO_TIMEOUT);
            }
            pdo::Action::TooShort { pdo } => self.raise_comm_error(emcy::code::PDO_LENGTH, pdo as u8 + 1),
            pdo::Action::TooLong { pdo } => self.raise_comm_error(emcy::code::PDO_LENGTH_EXCEEDED, pdo as u8 + 1),
            pdo::Action::LengthOk { .. } => {
                self.clear_error(emcy::code::PDO_LENGTH);
                self.clear_error(emcy::code::PDO_LENGTH_EXCEEDED);
            }
        }
        None
    }

    // ------------------------------------------------------------------ EMCY (application side)

    /// Raises an application error: EMCY, error register, history. Idempotent.
    pub fn raise_error(&mut self, code: u16, register_bits: u8, info: [u8; 5]) {
        if self.emcy.raise(code, register_bits, info) {
            history::record(&mut self.values, code as u32 | (u16::from_le_bytes([info[0], info[1]]) as u32) << 16);
        }
    }

    fn raise_comm_error(&mut self, code: u16, info: u8) {
        self.raise_error(code, emcy::register::COMMUNICATION, [info, 0, 0, 0, 0]);
    }

    /// Clears an application error (the "error reset" EMCY goes out when none remains).
    pub fn clear_error(&mut self, code: u16) {
        self.emcy.clear(code);
    }

    pub fn error_active(&self, code: u16) -> bool {
        self.emcy.is_active(code)
    }

    // ------------------------------------------------------------------ time

    /// Runs everything due at `now_us`: heartbeat, consumers, SDO timeout, TPDO timers,
    /// RPDO timeouts, EMCY inhibit, access timeout.
    pub fn handle_timeout(&mut self, now_us: u64) {
        if let Some(cmd) = self.reset_pending {
            if self.motor_busy {
                return; // the application is stopping the motor
            }
            self.reset_pending = None;
            self.reset(now_us, cmd);
        }
        self.values.set_slot(ERROR_REGISTER, self.emcy.register() as u32);
        self.values.set_slot(UNLOCKED, self.key.level() as u32);
        self.storage_step(now_us);
        if self.node_id == UNCONFIGURED || self.state == NmtState::Initialising {
            return;
        }
        if self.producer.due(now_us) {
            self.send_frame(Heartbeat::new(self.node_id, self.state).to_frame());
        }
        let behaviour = self.values.of::<0x1029, 1>();
        for v in self.consumers.check(now_us, behaviour, self.state) {
            self.consumer_verdict(v);
        }
        if let Some(f) = self.sdo.handle_timeout(now_us) {
            self.send(self.sdo_cob(), &f);
        }
        self.key.handle_timeout(now_us);
        if nmt::accepts(self.state, Service::Pdo) {
            for a in self.pdos.tick(now_us, &self.values) {
                let applied = self.pdo_action(a);
                debug_assert!(applied.is_none(), "the timers apply no RPDO");
            }
        }
        if self.state != NmtState::Stopped {
            let cob = self.values.slot(EMCY_COB);
            let inhibit_us = self.values.slot(EMCY_INHIBIT) as u64 * 100;
            while let Some(f) = self.emcy.poll(now_us, inhibit_us) {
                if cob & pdo::INVALID == 0 {
                    self.send((cob & 0x7FF) as u16, &f);
                }
            }
        }
        self.values.set_slot(ERROR_REGISTER, self.emcy.register() as u32);
    }

    // ------------------------------------------------------------------ write pipeline

    /// Applies an RPDO all or nothing: every mapped value is checked (range, lock, the
    /// application) before any is kept.
    fn rpdo_apply(&mut self, n: usize, data: &[u8], hooks: &mut impl Hooks) {
        let entries = self.pdos.rx_entries(n);
        let origin = Origin::Rpdo(n as u8 + 1);
        let mut old: heapless::Vec<(EntryRef, u32), 8> = heapless::Vec::new();
        let mut pos = 0;
        let mut refused = None;
        for e in entries.iter() {
            let size = e.sub.data_type.size_bytes().unwrap_or(0);
            let mut b = [0u8; 4];
            b[..size].copy_from_slice(&data[pos..pos + size]);
            pos += size;
            let raw = u32::from_le_bytes(b);
            let check = self.check_value(e, raw).and_then(|()| hooks.check_write(&self.values, e, raw, origin));
            if let Err(code) = check {
                refused = Some(code);
                break;
            }
            let _ = old.push((*e, self.values.get(e)));
            self.values.set(e, raw);
        }
        if let Some(code) = refused {
            for (e, v) in old.iter().rev() {
                self.values.set(e, *v);
            }
            self.event(Event::RpdoRefused { pdo: n as u8 + 1, code });
            return;
        }
        for (e, _) in old {
            self.event(Event::Written { index: e.index(), sub: e.subindex(), origin });
        }
    }

    /// Range and lock checks common to SDO and RPDO writes.
    fn check_value(&self, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        if !self.key.opens(e.sub.lock) {
            return Err(AbortCode::CANNOT_STORE);
        }
        // A guard is not switched off while the master is watched (docs/safety.md).
        if e.sub.guard && raw == 0 && self.consumers.master_watched() {
            return Err(AbortCode::DEVICE_STATE);
        }
        let v = e.sub.data_type.from_raw_u32(raw);
        e.check_raw(v).map_err(|r| AbortCode(r.abort_code()))
    }

    /// The owning service's check of a write to one of its objects (its hook, declared in
    /// `myohand_od::table`), before it is kept.
    fn check_special(&self, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        let (index, sub) = (e.index(), e.subindex());
        match e.object.hook {
            WriteHook::None | WriteHook::HeartbeatProducer | WriteHook::UsageStatistics => Ok(()),
            WriteHook::ErrorHistory => history::check_write(raw),
            WriteHook::StoreParameters | WriteHook::RestoreDefaults => parameters::check_signature(index, raw),
            WriteHook::CobId if raw & pdo::EXTENDED != 0 => Err(AbortCode::INVALID_VALUE),
            WriteHook::CobId => Ok(()),
            // The master's watch (sub 1) is not turned off nor moved while it is on.
            WriteHook::HeartbeatConsumer
                if sub == 1 && self.consumers.master_watched() && raw != self.values.of::<0x1016, 1>() =>
            {
                let new = crate::heartbeat::Consumer::from_word(raw);
                let old = crate::heartbeat::Consumer::from_word(self.values.of::<0x1016, 1>());
                if new.time_ms == 0 || new.node != old.node {
                    Err(AbortCode::DEVICE_STATE)
                } else {
                    Consumers::check_write(&self.values, sub, raw)
                }
            }
            WriteHook::HeartbeatConsumer => Consumers::check_write(&self.values, sub, raw),
            // "No change" keeps the hand operational when its master is lost.
            WriteHook::ErrorBehaviour if sub == 1 && raw == 1 && self.consumers.master_watched() => {
                Err(AbortCode::DEVICE_STATE)
            }
            WriteHook::ErrorBehaviour => Ok(()),
            WriteHook::PdoCommunication => pdo::check_comm_write(&self.values, index, sub, raw),
            WriteHook::PdoMapping => pdo::check_map_write(&self.values, index, sub, raw),
            WriteHook::AccessKey if sub == access_key::SUB_KEY || sub == access_key::SUB_MANUFACTURER_KEY => {
                AccessKey::check_new_key(raw)
            }
            WriteHook::AccessKey => Ok(()),
        }
    }

    /// A checked write kept, with the owning service's side effect.
    fn apply(&mut self, now_us: u64, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        let (index, sub) = (e.index(), e.subindex());
        match e.object.hook {
            WriteHook::ErrorHistory => history::clear(&mut self.values),
            WriteHook::StoreParameters => {
                self.store.store_parameters(&self.values, sub)?;
                self.event(Event::Stored);
            }
            WriteHook::RestoreDefaults => {
                self.store.restore_defaults(sub)?;
                self.event(Event::DefaultsRestored);
            }
            WriteHook::PdoCommunication | WriteHook::PdoMapping => {
                self.values.set(e, raw);
                self.pdos.written(index, &self.values);
            }
            WriteHook::HeartbeatConsumer => {
                self.values.set(e, raw);
                self.consumers.set(sub, raw);
            }
            WriteHook::HeartbeatProducer => {
                self.values.set(e, raw);
                self.producer.configure(now_us, raw as u16);
            }
            WriteHook::AccessKey if sub == access_key::SUB_ENTER => {
                let (tried, changed) = self.key.enter(now_us, &mut self.values, raw);
                if changed {
                    // The streak survives a reset: staged now, committed by the store's rules
                    // (and before any reset).
                    self.store.stage_persistent(&self.values).map_err(|_| AbortCode::HARDWARE)?;
                }
                match tried {
                    Ok(()) => self.clear_error(myohand_od::emcy_code::ACCESS_THROTTLED),
                    Err(r) => {
                        if AccessKey::throttled(&self.values) {
                            self.raise_key_throttle();
                        }
                        return Err(r.abort());
                    }
                }
            }
            WriteHook::AccessKey if sub == access_key::SUB_KEY || sub == access_key::SUB_MANUFACTURER_KEY => {
                self.values.set(e, raw);
                self.store.stage_persistent(&self.values).map_err(|_| AbortCode::HARDWARE)?;
            }
            WriteHook::UsageStatistics if sub == usage::SUB_RESET => {
                usage::reset(&mut self.values);
                self.store.stage_persistent(&self.values).map_err(|_| AbortCode::HARDWARE)?;
            }
            WriteHook::None
            | WriteHook::CobId
            | WriteHook::AccessKey
            | WriteHook::UsageStatistics
            | WriteHook::ErrorBehaviour => self.values.set(e, raw),
        }
        Ok(())
    }

    /// Stages the persistent group (usage statistics, access key) for a commit. Callers
    /// rate-limit it; the store limits it too.
    pub fn store_persistent(&mut self) -> Result<(), crate::storage::NvmError> {
        self.store.stage_persistent(&self.values)
    }

    /// Commits everything staged now (at boot, before the control loop runs; the motor off).
    pub fn flush_storage(&mut self, now_us: u64) -> Result<(), crate::storage::NvmError> {
        let r = self.store.flush(now_us);
        self.storage_step(now_us);
        r
    }

    /// The application's say on whether the motor moves: while it does, nothing is written
    /// to the memory (a page erase stalls a single-bank flash for tens of ms).
    pub fn set_motor_busy(&mut self, busy: bool) {
        self.motor_busy = busy;
    }

    /// One step of a staged commit (one flash operation at most), the storage status
    /// (0x2900), and its EMCY.
    fn storage_step(&mut self, now_us: u64) {
        match self.store.step(now_us, !self.motor_busy) {
            Step::Failed(g, _) => {
                self.raise_error(STORAGE_ERROR, emcy::register::GENERIC, [g as u8, 0, 0, 0, 0]);
            }
            Step::Committed(_) if self.store.pending() == 0 => self.clear_error(STORAGE_ERROR),
            _ => {}
        }
        self.values.set_slot(STORAGE_PENDING, self.store.pending() as u32);
        self.values.set_slot(STORAGE_COMMITS, self.store.commits);
        self.values.set_slot(STORAGE_FAILED, self.store.failures);
        self.values.set_slot(STORAGE_ERASES, self.store.erases);
    }

    fn write_entry(&mut self, now_us: u64, e: &EntryRef, data: &[u8], hooks: &mut impl Hooks) -> Result<(), AbortCode> {
        if e.index() == LABEL_INDEX {
            if !self.key.opens(e.sub.lock) {
                return Err(AbortCode::CANNOT_STORE);
            }
            self.values.set_label(data);
        } else {
            let mut b = [0u8; 4];
            b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
            let raw = u32::from_le_bytes(b);
            self.check_value(e, raw)?;
            self.check_special(e, raw)?;
            hooks.check_write(&self.values, e, raw, Origin::Sdo)?;
            self.apply(now_us, e, raw)?;
        }
        self.event(Event::Written { index: e.index(), sub: e.subindex(), origin: Origin::Sdo });
        Ok(())
    }
}

/// The node's dictionary as the SDO server sees it.
struct Dict<'a, D: NvmDevice, H: Hooks> {
    node: &'a mut Node<D>,
    hooks: &'a mut H,
    now_us: u64,
}

impl<D: NvmDevice, H: Hooks> SdoDictionary for Dict<'_, D, H> {
    fn read(&mut self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, AbortCode> {
        let e = myohand_od::entry(index, sub).map_err(|l| AbortCode(l.abort_code()))?;
        if !e.sub.access.readable() {
            return Err(AbortCode::WRITE_ONLY);
        }
        self.node.values.set_slot(ERROR_REGISTER, self.node.emcy.register() as u32);
        self.node.values.set_slot(UNLOCKED, self.node.key.level() as u32);
        Ok(self.node.values.read_bytes(&e, buf))
    }

    fn writable(&mut self, index: u16, sub: u8) -> Result<(usize, bool), AbortCode> {
        let e = myohand_od::entry(index, sub).map_err(|l| AbortCode(l.abort_code()))?;
        if !e.sub.access.writable() {
            return Err(AbortCode::READ_ONLY);
        }
        Ok(match e.sub.data_type.size_bytes() {
            Some(n) => (n, true),
            None => (MAX_OBJECT, false),
        })
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        let e = myohand_od::entry(index, sub).map_err(|l| AbortCode(l.abort_code()))?;
        self.node.write_entry(self.now_us, &e, data, self.hooks)
    }
}
