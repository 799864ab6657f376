//! The hand's CANopen node: NMT, heartbeat, SDO server, PDOs, SYNC, EMCY, store/restore,
//! access key, LSS. Sans-I/O: fed frames and time ([`Node::handle_frame`],
//! [`Node::handle_timeout`]), drained of frames ([`Node::poll_transmit`]) and events
//! ([`Node::poll_event`]); [`Node::poll_timeout`] says when to call again.

use canopen_rs::lss::LssAddress;
use canopen_rs::nmt::{NmtCommand, NmtState};
use heapless::Deque;
use myohand_od::table::{FACTORY_KEY, RESTORE_SIGNATURE, STORE_SIGNATURE};
use myohand_od::{EntryRef, Storage};

use crate::abort::AbortCode;
use crate::emcy::{self, Emcy};
use crate::frame::CanFrame;
use crate::heartbeat::{Consumer, ConsumerEvent, Producer};
use crate::lss::Lss;
pub use crate::lss::{BIT_RATES as LSS_BIT_RATES, UNCONFIGURED};
use crate::pdo::{self, Dir, Rpdo, Tpdo};
use crate::sdo::{SdoDictionary, SdoServer, MAX_OBJECT};
use crate::storage::{Group, NvmDevice, ParamStore, Step, BANK_SIZE};
use crate::values::{Values, LABEL_INDEX};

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
    consumers: [Consumer; 4],
    tpdo: [Tpdo; pdo::COUNT],
    rpdo: [Rpdo; pdo::COUNT],
    tcfg: [pdo::Config; pdo::COUNT],
    rcfg: [pdo::Config; pdo::COUNT],
    emcy: Emcy,
    lss: Lss,
    unlocked_until_us: Option<u64>,
    /// The motor moves (the application's say): no flash operation then.
    motor_busy: bool,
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
            revision_number: myohand_od::table::REVISION,
            serial_number: 0,
        };
        let mut node = Node {
            node_id: id,
            state: NmtState::Initialising,
            values: Values::defaults(id),
            sdo: SdoServer::new(),
            store,
            producer: Producer::default(),
            consumers: [Consumer::default(); 4],
            tpdo: [Tpdo::default(); pdo::COUNT],
            rpdo: [Rpdo::default(); pdo::COUNT],
            tcfg: [pdo::Config::default(); pdo::COUNT],
            rcfg: [pdo::Config::default(); pdo::COUNT],
            emcy: Emcy::default(),
            lss: Lss::new(address, id, bit_rate_kbit),
            unlocked_until_us: None,
            motor_busy: false,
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
            vendor_id: self.values.at(0x1018, 1),
            product_code: self.values.at(0x1018, 2),
            revision_number: self.values.at(0x1018, 3),
            serial_number: self.values.at(0x1018, 4),
        }
    }

    fn load_all(&mut self) {
        for (g, s) in [
            (Group::Communication, Storage::Communication),
            (Group::Application, Storage::Application),
            (Group::Persistent, Storage::Persistent),
        ] {
            self.load_group(g, s);
        }
    }

    fn load_group(&mut self, g: Group, s: Storage) {
        let mut buf = [0u8; BANK_SIZE];
        self.values.reset_group(s);
        if let Some(n) = self.store.load(g, &mut buf) {
            self.values.deserialize(s, &buf[..n]);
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
    /// The device's own write (status, statistics): no access checks, PDOs see the change.
    pub fn set(&mut self, index: u16, sub: u8, raw: u32) {
        self.values.set_at(index, sub, raw);
    }
    /// The device's own write at a value slot (see `myohand_od::ordinal`).
    pub fn set_slot(&mut self, slot: usize, raw: u32) {
        self.values.set_slot(slot, raw);
    }
    pub fn get(&self, index: u16, sub: u8) -> u32 {
        self.values.at(index, sub)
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
        self.unlocked_until_us.is_some()
    }
    /// Sets the identity serial number (production data: 0x1018:4).
    pub fn set_serial(&mut self, serial: u32) {
        self.values.set_at(0x1018, 4, serial);
        self.lss.readdress(self.lss_address());
    }

    // ------------------------------------------------------------------ queues

    fn send(&mut self, id: u16, data: &[u8]) {
        if let Some(f) = CanFrame::new(id, data) {
            if self.tx.push_back(f).is_err() {
                self.overflows += 1;
            }
        }
    }

    fn event(&mut self, e: Event) {
        if self.events.push_back(e).is_err() {
            self.overflows += 1;
        }
    }

    /// The next frame to put on the bus: the queued ones, then the segments of a block
    /// upload's sub-block, pulled one at a time.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front().or_else(|| {
            let data = self.sdo.poll_transmit()?;
            CanFrame::new(0x580 + self.node_id as u16, &data)
        })
    }

    /// The next event for the application.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Node::handle_timeout`] must run next (absolute, microseconds).
    pub fn poll_timeout(&self) -> Option<u64> {
        let mut t = [
            self.producer.deadline_us(),
            self.sdo.deadline_us(),
            self.emcy.deadline_us(),
            self.unlocked_until_us,
            self.consumers[0].deadline_us(),
            self.consumers[1].deadline_us(),
            self.consumers[2].deadline_us(),
            self.consumers[3].deadline_us(),
        ]
        .into_iter()
        .flatten()
        .min();
        for n in 0..pdo::COUNT {
            let c = [self.tpdo_deadline(n), self.rpdo_deadline(n)];
            for d in c.into_iter().flatten() {
                t = Some(t.map_or(d, |x: u64| x.min(d)));
            }
        }
        t
    }

    // ------------------------------------------------------------------ NMT

    fn set_state(&mut self, s: NmtState) {
        if self.state != s {
            self.state = s;
            self.event(Event::State(s));
            if s == NmtState::Operational {
                self.tpdo = [Tpdo::default(); pdo::COUNT];
            }
        }
    }

    /// Resolves every PDO's parameters (after boot, reset, or a change to them).
    fn configure_pdos(&mut self) {
        for n in 0..pdo::COUNT {
            let k = n as u16;
            self.tcfg[n] = pdo::Config::resolve(&self.values, pdo::TPDO_COMM + k, pdo::TPDO_MAP + k, Dir::Tx);
            self.rcfg[n] = pdo::Config::resolve(&self.values, pdo::RPDO_COMM + k, pdo::RPDO_MAP + k, Dir::Rx);
        }
    }

    fn boot(&mut self, now_us: u64) {
        self.configure_pdos();
        self.sdo.reset();
        self.tpdo = [Tpdo::default(); pdo::COUNT];
        self.rpdo = [Rpdo::default(); pdo::COUNT];
        for i in 0..4 {
            self.consumers[i] = Consumer::from_word(self.values.at(0x1016, i as u8 + 1));
        }
        self.producer.configure(now_us, self.values.at(0x1017, 0) as u16);
        self.state = NmtState::Initialising;
        self.send(0x700 + self.node_id as u16, &[0x00]);
        self.set_state(NmtState::PreOperational);
    }

    fn nmt(&mut self, now_us: u64, data: &[u8]) {
        // Exactly two bytes; anything else is not an NMT command (CiA 301 7.2.8.3.1).
        let [cs, target] = data else { return };
        if *target != 0 && *target != self.node_id {
            return;
        }
        let Ok(cmd) = NmtCommand::from_byte(*cs) else { return };
        if self.node_id == UNCONFIGURED && !matches!(cmd, NmtCommand::ResetNode | NmtCommand::ResetCommunication) {
            return; // an unconfigured node only leaves its LSS state through a reset
        }
        match cmd {
            NmtCommand::StartRemoteNode => self.set_state(NmtState::Operational),
            NmtCommand::StopRemoteNode => self.set_state(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.set_state(NmtState::PreOperational),
            NmtCommand::ResetNode => {
                // What is staged is committed first (the reset stops the motor): the reload
                // below reads it.
                let _ = self.store.flush(now_us);
                self.values = Values::defaults(self.node_id);
                self.load_all();
                self.emcy.reset();
                self.unlocked_until_us = None;
                self.event(Event::ResetApplication);
                self.adopt_lss_id();
                self.boot(now_us);
            }
            NmtCommand::ResetCommunication => {
                let _ = self.store.flush(now_us);
                self.load_group(Group::Communication, Storage::Communication);
                self.emcy.reset();
                self.adopt_lss_id();
                self.boot(now_us);
            }
        }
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

    /// Handles one received frame.
    pub fn handle_frame(&mut self, now_us: u64, frame: &CanFrame, hooks: &mut impl Hooks) {
        let id = frame.id();
        let data = frame.data();
        if id == crate::lss::MASTER_COB {
            return self.lss_frame(now_us, data);
        }
        if id == 0 {
            return self.nmt(now_us, data);
        }
        if self.node_id == UNCONFIGURED || self.state == NmtState::Initialising {
            return;
        }
        if (0x701..=0x77F).contains(&id) {
            if let [state] = data {
                self.heartbeat_in(now_us, (id - 0x700) as u8, *state);
            }
            return;
        }
        if self.state == NmtState::Stopped {
            return; // only NMT and error control while stopped
        }
        if id == 0x600 + self.node_id as u16 {
            let mut sdo = core::mem::take(&mut self.sdo);
            // One answer per request (a block upload's segments are pulled later).
            let mut out: heapless::Vec<[u8; 8], 2> = heapless::Vec::new();
            sdo.handle(now_us, data, &mut Dict { node: self, hooks, now_us }, &mut |f| {
                let _ = out.push(f);
            });
            self.sdo = sdo;
            for f in out {
                self.send(0x580 + self.node_id as u16, &f);
            }
            return;
        }
        if id == (self.values.slot(SYNC_COB) & 0x7FF) as u16 && data.len() <= 1 {
            return self.sync(now_us, data.first().copied(), hooks);
        }
        if self.state == NmtState::Operational {
            for n in 0..pdo::COUNT {
                if self.rcfg[n].enabled && self.rcfg[n].cob == id {
                    return self.rpdo_in(now_us, n, data, hooks);
                }
            }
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

    fn heartbeat_in(&mut self, now_us: u64, node: u8, state: u8) {
        for i in 0..4 {
            if let Some(ev) = self.consumers[i].on_heartbeat(now_us, node, state) {
                self.consumer_event(ev);
            }
        }
    }

    fn consumer_event(&mut self, ev: ConsumerEvent) {
        match ev {
            ConsumerEvent::Lost { node } => {
                self.event(Event::HeartbeatLost { node });
                self.emcy.raise(emcy::code::HEARTBEAT, emcy::register::COMMUNICATION, [node, 0, 0, 0, 0]);
                self.history_push(emcy::code::HEARTBEAT as u32 | (node as u32) << 16);
                match self.values.at(0x1029, 1) {
                    0 if self.state == NmtState::Operational => self.set_state(NmtState::PreOperational),
                    2 => self.set_state(NmtState::Stopped),
                    _ => {}
                }
            }
            ConsumerEvent::Resumed { node } => {
                self.event(Event::HeartbeatResumed { node });
                if !self.consumers.iter().any(|c| c.watch == crate::heartbeat::Watch::Lost) {
                    self.emcy.clear(emcy::code::HEARTBEAT);
                }
            }
            ConsumerEvent::Boot { node } => {
                self.event(Event::RemoteBoot { node });
                if !self.consumers.iter().any(|c| c.watch == crate::heartbeat::Watch::Lost) {
                    self.emcy.clear(emcy::code::HEARTBEAT);
                }
            }
        }
    }

    // ------------------------------------------------------------------ EMCY (application side)

    /// Raises an application error: EMCY, error register, history. Idempotent.
    pub fn raise_error(&mut self, code: u16, register_bits: u8, info: [u8; 5]) {
        if self.emcy.raise(code, register_bits, info) {
            self.history_push(code as u32 | (u16::from_le_bytes([info[0], info[1]]) as u32) << 16);
        }
    }

    /// Clears an application error (the "error reset" EMCY goes out when none remains).
    pub fn clear_error(&mut self, code: u16) {
        self.emcy.clear(code);
    }

    pub fn error_active(&self, code: u16) -> bool {
        self.emcy.is_active(code)
    }

    fn history_push(&mut self, word: u32) {
        for sub in (2..=8u8).rev() {
            let v = self.values.at(0x1003, sub - 1);
            self.values.set_at(0x1003, sub, v);
        }
        self.values.set_at(0x1003, 1, word);
        let n = (self.values.at(0x1003, 0) + 1).min(8);
        self.values.set_at(0x1003, 0, n);
    }

    // ------------------------------------------------------------------ time

    /// Runs everything due at `now_us`: heartbeat, consumers, SDO timeout, TPDO timers,
    /// RPDO timeouts, EMCY inhibit, access timeout.
    pub fn handle_timeout(&mut self, now_us: u64) {
        self.values.set_slot(ERROR_REGISTER, self.emcy.register() as u32);
        self.values.set_slot(UNLOCKED, self.unlocked() as u32);
        self.storage_step(now_us);
        if self.node_id == UNCONFIGURED || self.state == NmtState::Initialising {
            return;
        }
        if self.producer.due(now_us) {
            let s = self.state as u8;
            self.send(0x700 + self.node_id as u16, &[s]);
        }
        for i in 0..4 {
            if let Some(ev) = self.consumers[i].check(now_us) {
                self.consumer_event(ev);
            }
        }
        if let Some(f) = self.sdo.handle_timeout(now_us) {
            self.send(0x580 + self.node_id as u16, &f);
        }
        if self.unlocked_until_us.is_some_and(|t| now_us >= t) {
            self.unlocked_until_us = None;
        }
        if self.state == NmtState::Operational {
            for n in 0..pdo::COUNT {
                self.tpdo_tick(now_us, n);
                self.rpdo_tick(now_us, n);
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

    // ------------------------------------------------------------------ PDOs

    fn tpdo_send(&mut self, now_us: u64, n: usize) {
        let c = &self.tcfg[n];
        let (cob, len) = (c.cob, c.len as usize);
        let data = c.pack(&self.values);
        let t = &mut self.tpdo[n];
        t.last_sent_us = Some(now_us);
        t.last_data = data;
        t.last_len = len;
        t.pending = false;
        self.send(cob, &data[..len]);
    }

    fn tpdo_tick(&mut self, now_us: u64, n: usize) {
        let c = &self.tcfg[n];
        if !c.enabled || c.ttype < 254 {
            return; // synchronous ones are sent at SYNC
        }
        let data = c.pack(&self.values);
        let t = self.tpdo[n];
        let changed = t.last_sent_us.is_none() || data[..c.len as usize] != t.last_data[..t.last_len];
        let since = t.last_sent_us.map(|s| now_us.saturating_sub(s));
        let inhibited = since.is_some_and(|d| d < c.inhibit_us);
        let timer = c.timer_us > 0 && since.is_some_and(|d| d >= c.timer_us);
        if (changed || t.pending || timer) && !inhibited {
            self.tpdo_send(now_us, n);
        } else if changed && inhibited {
            self.tpdo[n].pending = true;
        }
    }

    fn tpdo_deadline(&self, n: usize) -> Option<u64> {
        let c = &self.tcfg[n];
        if self.state != NmtState::Operational || !c.enabled || c.ttype < 254 {
            return None;
        }
        let last = self.tpdo[n].last_sent_us?;
        let mut d = (c.timer_us > 0).then_some(last + c.timer_us);
        if self.tpdo[n].pending {
            d = Some(d.map_or(last + c.inhibit_us, |x| x.min(last + c.inhibit_us)));
        }
        d
    }

    fn sync(&mut self, now_us: u64, counter: Option<u8>, hooks: &mut impl Hooks) {
        self.event(Event::Sync { counter });
        if self.state != NmtState::Operational {
            return;
        }
        for n in 0..pdo::COUNT {
            // Synchronous RPDOs received since the last SYNC take effect now.
            if let Some((data, len)) = self.rpdo[n].sync_data.take() {
                self.rpdo_apply(n, &data[..len], hooks);
            }
            let c = self.tcfg[n];
            if !c.enabled {
                continue;
            }
            match c.ttype {
                0 => {
                    let data = c.pack(&self.values);
                    let t = self.tpdo[n];
                    if t.last_sent_us.is_none() || data[..c.len as usize] != t.last_data[..t.last_len] {
                        self.tpdo_send(now_us, n);
                    }
                }
                1..=240 => {
                    // Every n-th SYNC, counted per PDO (canopen-rs bug 1: it sent on every one).
                    let t = &mut self.tpdo[n];
                    t.sync_count += 1;
                    if t.sync_count >= c.ttype {
                        t.sync_count = 0;
                        self.tpdo_send(now_us, n);
                    }
                }
                _ => {}
            }
        }
    }

    fn rpdo_in(&mut self, now_us: u64, n: usize, data: &[u8], hooks: &mut impl Hooks) {
        let need = self.rcfg[n].len as usize;
        if data.len() < need {
            self.raise_error(emcy::code::PDO_LENGTH, emcy::register::COMMUNICATION, [n as u8 + 1, 0, 0, 0, 0]);
            return;
        }
        if data.len() > need {
            // Processed, and reported (CiA 301: PDO length exceeded).
            self.raise_error(emcy::code::PDO_LENGTH_EXCEEDED, emcy::register::COMMUNICATION, [n as u8 + 1, 0, 0, 0, 0]);
        } else {
            self.clear_error(emcy::code::PDO_LENGTH);
            self.clear_error(emcy::code::PDO_LENGTH_EXCEEDED);
        }
        let r = &mut self.rpdo[n];
        r.last_rx_us = Some(now_us);
        if r.timed_out {
            r.timed_out = false;
            self.event(Event::RpdoResumed { pdo: n as u8 + 1 });
            self.clear_error(emcy::code::RPDO_TIMEOUT);
        }
        if self.rcfg[n].ttype <= 240 {
            let mut d = [0u8; 8];
            d[..need].copy_from_slice(&data[..need]);
            self.rpdo[n].sync_data = Some((d, need));
        } else {
            self.rpdo_apply(n, &data[..need], hooks);
        }
    }

    /// Applies an RPDO all or nothing: every mapped value is checked (range, lock, the
    /// application) before any is kept.
    fn rpdo_apply(&mut self, n: usize, data: &[u8], hooks: &mut impl Hooks) {
        let c = self.rcfg[n];
        let entries: heapless::Vec<EntryRef, 8> =
            c.map[..c.count as usize].iter().filter_map(|&(slot, _)| myohand_od::entry_at(slot as usize)).collect();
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

    fn rpdo_tick(&mut self, now_us: u64, n: usize) {
        let timeout_us = self.rcfg[n].timer_us;
        let r = &mut self.rpdo[n];
        if timeout_us == 0 || r.timed_out {
            return;
        }
        if let Some(last) = r.last_rx_us {
            if now_us > last + timeout_us {
                r.timed_out = true;
                self.event(Event::RpdoTimeout { pdo: n as u8 + 1 });
                self.raise_error(emcy::code::RPDO_TIMEOUT, emcy::register::COMMUNICATION, [n as u8 + 1, 0, 0, 0, 0]);
            }
        }
    }

    fn rpdo_deadline(&self, n: usize) -> Option<u64> {
        let timeout_us = self.rcfg[n].timer_us;
        let r = &self.rpdo[n];
        (timeout_us > 0 && !r.timed_out && self.state == NmtState::Operational)
            .then_some(r.last_rx_us? + timeout_us + 1)
    }

    // ------------------------------------------------------------------ write pipeline

    /// Range and lock checks common to SDO and RPDO writes.
    fn check_value(&self, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        if e.sub.needs_unlock && !self.unlocked() {
            return Err(AbortCode::CANNOT_STORE);
        }
        let v = e.sub.data_type.from_raw_u32(raw);
        e.check_raw(v).map_err(|r| AbortCode(r.abort_code()))
    }

    /// The special semantics of communication objects, checked before a write is kept.
    fn check_special(&self, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        let (index, sub) = (e.index(), e.subindex());
        match index {
            0x1003 if raw != 0 => Err(AbortCode::INVALID_VALUE),
            0x1010 if raw != STORE_SIGNATURE => Err(AbortCode::CANNOT_STORE),
            0x1011 if raw != RESTORE_SIGNATURE => Err(AbortCode::CANNOT_STORE),
            0x1005 | 0x1014 if raw & pdo::EXTENDED != 0 => Err(AbortCode::INVALID_VALUE),
            0x1016 => {
                let c = Consumer::from_word(raw);
                let dup = (1..=4u8).filter(|&s| s != sub).any(|s| {
                    let o = Consumer::from_word(self.values.at(0x1016, s));
                    o.node != 0 && o.time_ms != 0 && o.node == c.node
                });
                if c.node != 0 && c.time_ms != 0 && dup {
                    Err(AbortCode::PARAMETER_INCOMPATIBLE)
                } else {
                    Ok(())
                }
            }
            0x1400..=0x1403 | 0x1800..=0x1803 => self.check_pdo_comm(index, sub, raw),
            0x1600..=0x1603 | 0x1A00..=0x1A03 => self.check_pdo_map(index, sub, raw),
            0x2F00 if sub == 3 && raw == 0 => Err(AbortCode::INVALID_VALUE),
            _ => Ok(()),
        }
    }

    fn check_pdo_comm(&self, index: u16, sub: u8, raw: u32) -> Result<(), AbortCode> {
        match sub {
            1 => {
                let old = self.values.at(index, 1);
                if raw & pdo::EXTENDED != 0 {
                    return Err(AbortCode::INVALID_VALUE);
                }
                let both_valid = old & pdo::INVALID == 0 && raw & pdo::INVALID == 0;
                if both_valid && (old & 0x7FF) != (raw & 0x7FF) {
                    return Err(AbortCode::INVALID_VALUE); // disable the PDO first
                }
                let id = raw & 0x7FF;
                if raw & pdo::INVALID == 0 && (id == 0 || (0x701..=0x77F).contains(&id) || id == 0x7E4 || id == 0x7E5) {
                    return Err(AbortCode::INVALID_VALUE);
                }
                Ok(())
            }
            2 if (241..=253).contains(&raw) => Err(AbortCode::INVALID_VALUE),
            _ => Ok(()),
        }
    }

    fn check_pdo_map(&self, index: u16, sub: u8, raw: u32) -> Result<(), AbortCode> {
        let (comm, dir) = if index < pdo::TPDO_MAP { (index - 0x200, Dir::Rx) } else { (index - 0x200, Dir::Tx) };
        if self.values.at(comm, 1) & pdo::INVALID == 0 {
            return Err(AbortCode::DEVICE_STATE); // the PDO must be disabled to change its mapping
        }
        if sub == 0 {
            return if raw == 0 { Ok(()) } else { pdo::check_mapping(&self.values, index, raw as u8, dir) };
        }
        if self.values.at(index, 0) != 0 {
            return Err(AbortCode::DEVICE_STATE); // set sub 0 to 0 before changing entries
        }
        pdo::check_mapping_word(raw, dir).map(|_| ())
    }

    /// Side effects of a committed write.
    fn apply(&mut self, now_us: u64, e: &EntryRef, raw: u32) -> Result<(), AbortCode> {
        match (e.index(), e.subindex()) {
            (0x1003, _) => {
                for s in 0..=8 {
                    self.values.set_at(0x1003, s, 0);
                }
            }
            (0x1010, s) => {
                self.store_group(s)?;
                self.event(Event::Stored);
            }
            (0x1011, s) => {
                for g in groups_of(s) {
                    self.store.stage(g, &[]).map_err(|_| AbortCode(0x0606_0000))?;
                }
                self.event(Event::DefaultsRestored);
            }
            (0x1400..=0x1403, _) => {
                self.values.set(e, raw);
                self.rpdo[(e.index() - 0x1400) as usize] = Rpdo::default();
                self.configure_pdos();
            }
            (0x1800..=0x1803, _) => {
                self.values.set(e, raw);
                self.tpdo[(e.index() - 0x1800) as usize] = Tpdo::default();
                self.configure_pdos();
            }
            (0x1600..=0x1603, _) | (0x1A00..=0x1A03, _) => {
                self.values.set(e, raw);
                self.configure_pdos();
            }
            (0x1016, s) => {
                self.values.set(e, raw);
                self.consumers[s as usize - 1] = Consumer::from_word(raw);
            }
            (0x1017, _) => {
                self.values.set(e, raw);
                self.producer.configure(now_us, raw as u16);
            }
            (0x2F00, 1) => {
                let stored = self.values.at(0x2F00, 3);
                let key = if stored == 0 { FACTORY_KEY } else { stored };
                if raw == key {
                    let timeout_s = self.values.at(0x2F00, 5) as u64;
                    self.unlocked_until_us = Some(now_us + timeout_s * 1_000_000);
                } else {
                    let n = self.values.at(0x2F00, 4).saturating_add(1);
                    self.values.set_at(0x2F00, 4, n);
                    return Err(AbortCode::CANNOT_STORE);
                }
            }
            (0x2F00, 3) => {
                self.values.set(e, raw);
                self.store_persistent().map_err(|_| AbortCode(0x0606_0000))?;
            }
            (0x2700, 8) => {
                for s in 1..=7 {
                    self.values.set_at(0x2700, s, 0);
                }
                self.store_persistent().map_err(|_| AbortCode(0x0606_0000))?;
            }
            _ => self.values.set(e, raw),
        }
        Ok(())
    }

    fn store_group(&mut self, sub: u8) -> Result<(), AbortCode> {
        let mut buf = [0u8; BANK_SIZE];
        for g in groups_of(sub) {
            let s = match g {
                Group::Communication => Storage::Communication,
                _ => Storage::Application,
            };
            let n = self.values.serialize(s, &mut buf);
            self.store.stage(g, &buf[..n]).map_err(|_| AbortCode(0x0606_0000))?;
        }
        Ok(())
    }

    /// Stages the persistent group (usage statistics, access key) for a commit. Callers
    /// rate-limit it; the store limits it too.
    pub fn store_persistent(&mut self) -> Result<(), crate::storage::NvmError> {
        let mut buf = [0u8; BANK_SIZE];
        let n = self.values.serialize(Storage::Persistent, &mut buf);
        self.store.stage(Group::Persistent, &buf[..n])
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
            if e.sub.needs_unlock && !self.unlocked() {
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

fn groups_of(sub: u8) -> impl Iterator<Item = Group> {
    let comm = sub == 1 || sub == 2;
    let app = sub == 1 || sub == 3;
    [(comm, Group::Communication), (app, Group::Application)].into_iter().filter(|(on, _)| *on).map(|(_, g)| g)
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
        self.node.values.set_at(0x1001, 0, self.node.emcy.register() as u32);
        self.node.values.set_at(0x2F00, 2, self.node.unlocked() as u32);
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
