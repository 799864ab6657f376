//! PDOs (CiA 301 7.2.2): mapping validation, packing, and the per-PDO runtime state of the
//! transmission types (synchronous acyclic, every n-th SYNC, event-driven with event timer
//! and inhibit time) and the RPDO reception timeout.

use myohand_od::EntryRef;

use crate::abort::AbortCode;
use crate::values::Values;

pub const COUNT: usize = 4;
pub const RPDO_COMM: u16 = 0x1400;
pub const RPDO_MAP: u16 = 0x1600;
pub const TPDO_COMM: u16 = 0x1800;
pub const TPDO_MAP: u16 = 0x1A00;
/// COB-ID bit 31: the PDO does not exist (disabled).
pub const INVALID: u32 = 0x8000_0000;
/// COB-ID bit 29: 29-bit identifier (not supported).
pub const EXTENDED: u32 = 0x2000_0000;

/// A PDO's direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dir {
    Rx,
    Tx,
}

/// Checks one mapping word for a PDO of direction `dir`; returns the entry (None for 0).
pub fn check_mapping_word(word: u32, dir: Dir) -> Result<Option<EntryRef>, AbortCode> {
    if word == 0 {
        return Ok(None);
    }
    let e = myohand_od::entry((word >> 16) as u16, (word >> 8) as u8).map_err(|_| AbortCode::NOT_MAPPABLE)?;
    if !e.sub.pdo_mappable {
        return Err(AbortCode::NOT_MAPPABLE);
    }
    let ok_dir = match dir {
        Dir::Rx => e.sub.access.writable(),
        Dir::Tx => e.sub.access.readable(),
    };
    if !ok_dir {
        return Err(AbortCode::NOT_MAPPABLE);
    }
    if e.sub.data_type.size_bits() != (word & 0xFF) as u8 {
        return Err(AbortCode::PARAMETER_INCOMPATIBLE);
    }
    Ok(Some(e))
}

/// Checks a whole mapping of `count` entries: each mappable, 64 bits at most.
pub fn check_mapping(values: &Values, map_index: u16, count: u8, dir: Dir) -> Result<(), AbortCode> {
    let mut bits = 0u32;
    for sub in 1..=count {
        let word = values.lookup(map_index, sub).ok_or(AbortCode::PARAMETER_INCOMPATIBLE)?;
        let e = check_mapping_word(word, dir)?.ok_or(AbortCode::PARAMETER_INCOMPATIBLE)?;
        bits += e.sub.data_type.size_bits() as u32;
    }
    if bits > 64 {
        return Err(AbortCode::PDO_TOO_LONG);
    }
    Ok(())
}

/// A write of `raw` to sub `sub` of the communication record `index` (0x1400-0x1403,
/// 0x1800-0x1803): an 11-bit identifier not reserved for NMT, error control or LSS, changed
/// only while the PDO is disabled; no reserved transmission type (241-253).
pub fn check_comm_write(values: &Values, index: u16, sub: u8, raw: u32) -> Result<(), AbortCode> {
    match sub {
        1 => {
            let old = values.lookup(index, 1).ok_or(AbortCode::NO_OBJECT)?;
            if raw & EXTENDED != 0 {
                return Err(AbortCode::INVALID_VALUE);
            }
            let both_valid = old & INVALID == 0 && raw & INVALID == 0;
            if both_valid && (old & 0x7FF) != (raw & 0x7FF) {
                return Err(AbortCode::INVALID_VALUE); // disable the PDO first
            }
            let id = raw & 0x7FF;
            if raw & INVALID == 0 && (id == 0 || (0x701..=0x77F).contains(&id) || id == 0x7E4 || id == 0x7E5) {
                return Err(AbortCode::INVALID_VALUE);
            }
            Ok(())
        }
        2 if (241..=253).contains(&raw) => Err(AbortCode::INVALID_VALUE),
        _ => Ok(()),
    }
}

/// A write of `raw` to sub `sub` of the mapping record `index` (0x1600-0x1603,
/// 0x1A00-0x1A03): only while the PDO is disabled, entries only while sub 0 is 0, and a
/// count only over a valid mapping (CiA 301 7.5.2.36).
pub fn check_map_write(values: &Values, index: u16, sub: u8, raw: u32) -> Result<(), AbortCode> {
    let (comm, dir) = (index - 0x200, if index < TPDO_MAP { Dir::Rx } else { Dir::Tx });
    if values.lookup(comm, 1).ok_or(AbortCode::NO_OBJECT)? & INVALID == 0 {
        return Err(AbortCode::DEVICE_STATE); // the PDO must be disabled to change its mapping
    }
    if sub == 0 {
        return if raw == 0 { Ok(()) } else { check_mapping(values, index, raw as u8, dir) };
    }
    if values.lookup(index, 0).ok_or(AbortCode::NO_OBJECT)? != 0 {
        return Err(AbortCode::DEVICE_STATE); // set sub 0 to 0 before changing entries
    }
    check_mapping_word(raw, dir).map(|_| ())
}

/// The mapped entries of a PDO (validated at configuration; invalid words are skipped).
pub fn mapped(values: &Values, map_index: u16) -> heapless::Vec<EntryRef, 8> {
    let count = values.lookup(map_index, 0).unwrap_or(0).min(8) as u8;
    let mut out = heapless::Vec::new();
    for sub in 1..=count {
        let Some(word) = values.lookup(map_index, sub) else { continue };
        if let Ok(e) = myohand_od::entry((word >> 16) as u16, (word >> 8) as u8) {
            if e.sub.pdo_mappable && e.sub.data_type.size_bits() == (word & 0xFF) as u8 {
                let _ = out.push(e);
            }
        }
    }
    out
}

/// A PDO's parameters, resolved once when they change (boot, reset, any write to its
/// communication or mapping record), so the 1 ms tick never searches the dictionary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Config {
    pub enabled: bool,
    pub cob: u16,
    pub ttype: u8,
    pub inhibit_us: u64,
    /// TPDO event timer or RPDO reception timeout.
    pub timer_us: u64,
    /// Mapped entries: value slot and size in bytes.
    pub map: [(u16, u8); 8],
    pub count: u8,
    pub len: u8,
}

impl Config {
    pub fn resolve(values: &Values, comm: u16, map_index: u16, dir: Dir) -> Config {
        // A record the dictionary lacks is a PDO that does not exist; an RPDO has no
        // inhibit time (sub 3).
        let get = |sub| values.lookup(comm, sub).unwrap_or(0);
        let Some(cob) = values.lookup(comm, 1) else { return Config::default() };
        let mut c = Config {
            cob: (cob & 0x7FF) as u16,
            ttype: get(2) as u8,
            inhibit_us: if dir == Dir::Tx { get(3) as u64 * 100 } else { 0 },
            timer_us: get(5) as u64 * 1000,
            ..Config::default()
        };
        for e in mapped(values, map_index) {
            let size = e.sub.data_type.size_bytes().unwrap_or(0) as u8;
            if c.len + size > 8 {
                break;
            }
            c.map[c.count as usize] = (e.ordinal as u16, size);
            c.count += 1;
            c.len += size;
        }
        c.enabled = cob & INVALID == 0 && c.count > 0;
        c
    }

    /// Packs the mapped values (TPDO).
    #[inline]
    pub fn pack(&self, values: &Values) -> [u8; 8] {
        let mut data = [0u8; 8];
        let mut n = 0;
        for &(slot, size) in &self.map[..self.count as usize] {
            let size = size as usize;
            data[n..n + size].copy_from_slice(&values.slot(slot as usize).to_le_bytes()[..size]);
            n += size;
        }
        data
    }
}

/// Runtime state of a TPDO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Tpdo {
    sync_count: u8,
    last_sent_us: Option<u64>,
    last_data: [u8; 8],
    last_len: usize,
    /// Data changed during the inhibit time: send when it ends.
    pending: bool,
}

/// Runtime state of an RPDO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Rpdo {
    last_rx_us: Option<u64>,
    timed_out: bool,
    /// A synchronous RPDO's data, applied at the next SYNC.
    sync_data: Option<([u8; 8], usize)>,
}

/// What the PDO service asks of the node. `pdo` numbers are 0-based (PDO 1 is 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Put this TPDO on the bus.
    Send { cob: u16, data: [u8; 8], len: usize },
    /// Apply this RPDO's data now, all or nothing (the node's write pipeline).
    Apply { pdo: usize, data: [u8; 8], len: usize },
    /// An RPDO with a reception timeout stopped arriving.
    Timeout { pdo: usize },
    /// A timed-out RPDO arrives again.
    Resumed { pdo: usize },
    /// An RPDO shorter than its mapping: not processed (CiA 301: PDO not processed).
    TooShort { pdo: usize },
    /// An RPDO longer than its mapping: processed, and reported (PDO length exceeded).
    TooLong { pdo: usize },
    /// An RPDO of the right length (clears the length errors).
    LengthOk { pdo: usize },
}

/// At most two actions per PDO come out of one call.
pub type Actions = heapless::Vec<Action, { 2 * COUNT }>;

/// The PDO runtime: the four TPDOs' transmission types (synchronous acyclic, every n-th
/// SYNC, event-driven with event timer and inhibit time) and the four RPDOs' reception,
/// SYNC deferral and timeout. It owns the resolved parameters and the runtime state, and
/// returns [`Action`]s; the node sends, applies and reports them.
#[derive(Clone, Debug, Default)]
pub struct Pdos {
    tpdo: [Tpdo; COUNT],
    rpdo: [Rpdo; COUNT],
    tcfg: [Config; COUNT],
    rcfg: [Config; COUNT],
}

impl Pdos {
    /// Resolves every PDO's parameters (after boot, reset, or a change to them).
    pub fn configure(&mut self, values: &Values) {
        for n in 0..COUNT {
            let k = n as u16;
            self.tcfg[n] = Config::resolve(values, TPDO_COMM + k, TPDO_MAP + k, Dir::Tx);
            self.rcfg[n] = Config::resolve(values, RPDO_COMM + k, RPDO_MAP + k, Dir::Rx);
        }
    }

    /// Boot: the parameters resolved again, all runtime state cleared.
    pub fn restart(&mut self, values: &Values) {
        self.configure(values);
        self.tpdo = [Tpdo::default(); COUNT];
        self.rpdo = [Rpdo::default(); COUNT];
    }

    /// Entering operational: the TPDOs start afresh (each sends its first value).
    pub fn start(&mut self) {
        self.tpdo = [Tpdo::default(); COUNT];
    }

    /// A PDO's communication or mapping record was written (the value is already kept):
    /// the parameters are resolved again, and a changed communication record restarts its
    /// PDO.
    pub fn written(&mut self, index: u16, values: &Values) {
        match index {
            RPDO_COMM..=0x1403 => self.rpdo[(index - RPDO_COMM) as usize] = Rpdo::default(),
            TPDO_COMM..=0x1803 => self.tpdo[(index - TPDO_COMM) as usize] = Tpdo::default(),
            _ => {}
        }
        self.configure(values);
    }

    /// The entries RPDO `n` maps, in order.
    pub fn rx_entries(&self, n: usize) -> heapless::Vec<EntryRef, 8> {
        let c = &self.rcfg[n];
        c.map[..c.count as usize].iter().filter_map(|&(slot, _)| myohand_od::entry_at(slot as usize)).collect()
    }

    fn send(&mut self, now_us: u64, n: usize, data: [u8; 8]) -> Action {
        let c = &self.tcfg[n];
        let t = &mut self.tpdo[n];
        t.last_sent_us = Some(now_us);
        t.last_data = data;
        t.last_len = c.len as usize;
        t.pending = false;
        Action::Send { cob: c.cob, data, len: c.len as usize }
    }

    /// Operational, at `now_us`: the event-driven TPDOs whose data changed or whose timer
    /// or inhibit time ran out, and the RPDOs whose reception timeout passed.
    pub fn tick(&mut self, now_us: u64, values: &Values) -> Actions {
        let mut out = Actions::new();
        for n in 0..COUNT {
            let c = self.tcfg[n];
            if c.enabled && c.ttype >= 254 {
                let data = c.pack(values);
                let t = self.tpdo[n];
                let changed = t.last_sent_us.is_none() || data[..c.len as usize] != t.last_data[..t.last_len];
                let since = t.last_sent_us.map(|s| now_us.saturating_sub(s));
                let inhibited = since.is_some_and(|d| d < c.inhibit_us);
                let timer = c.timer_us > 0 && since.is_some_and(|d| d >= c.timer_us);
                if (changed || t.pending || timer) && !inhibited {
                    let _ = out.push(self.send(now_us, n, data));
                } else if changed && inhibited {
                    self.tpdo[n].pending = true;
                }
            }
            let timeout_us = self.rcfg[n].timer_us;
            let r = &mut self.rpdo[n];
            if timeout_us > 0 && !r.timed_out && r.last_rx_us.is_some_and(|last| now_us > last + timeout_us) {
                r.timed_out = true;
                let _ = out.push(Action::Timeout { pdo: n });
            }
        }
        out
    }

    /// When [`Pdos::tick`] must run next (operational only).
    pub fn deadline_us(&self) -> Option<u64> {
        let mut t: Option<u64> = None;
        let mut earliest = |d: u64| t = Some(t.map_or(d, |x| x.min(d)));
        for n in 0..COUNT {
            let (c, tp) = (&self.tcfg[n], &self.tpdo[n]);
            if let (true, Some(last)) = (c.enabled && c.ttype >= 254, tp.last_sent_us) {
                if c.timer_us > 0 {
                    earliest(last + c.timer_us);
                }
                if tp.pending {
                    earliest(last + c.inhibit_us);
                }
            }
            let (timeout_us, r) = (self.rcfg[n].timer_us, &self.rpdo[n]);
            if let (true, Some(last)) = (timeout_us > 0 && !r.timed_out, r.last_rx_us) {
                earliest(last + timeout_us + 1);
            }
        }
        t
    }

    /// A SYNC, operational, first step: the synchronous RPDOs received since the last one
    /// take effect (all of them before any synchronous TPDO samples its values).
    pub fn sync_receive(&mut self) -> Actions {
        let mut out = Actions::new();
        for n in 0..COUNT {
            if let Some((data, len)) = self.rpdo[n].sync_data.take() {
                let _ = out.push(Action::Apply { pdo: n, data, len });
            }
        }
        out
    }

    /// A SYNC, operational, second step: the synchronous TPDOs go out (acyclic ones when
    /// their data changed, cyclic ones every n-th SYNC).
    pub fn sync_transmit(&mut self, now_us: u64, values: &Values) -> Actions {
        let mut out = Actions::new();
        for n in 0..COUNT {
            let c = self.tcfg[n];
            if !c.enabled {
                continue;
            }
            match c.ttype {
                0 => {
                    let data = c.pack(values);
                    let t = self.tpdo[n];
                    if t.last_sent_us.is_none() || data[..c.len as usize] != t.last_data[..t.last_len] {
                        let _ = out.push(self.send(now_us, n, data));
                    }
                }
                1..=240 => {
                    // Every n-th SYNC, counted per PDO (canopen-rs bug 1: it sent on every one).
                    let t = &mut self.tpdo[n];
                    t.sync_count += 1;
                    if t.sync_count >= c.ttype {
                        t.sync_count = 0;
                        let data = c.pack(values);
                        let _ = out.push(self.send(now_us, n, data));
                    }
                }
                _ => {}
            }
        }
        out
    }

    /// A frame with identifier `cob`, operational: `None` when no enabled RPDO has that
    /// identifier; else its length check, its resumption, and its data (applied now, or
    /// at the next SYNC for a synchronous RPDO).
    pub fn receive(&mut self, now_us: u64, cob: u16, data: &[u8]) -> Option<Actions> {
        let n = (0..COUNT).find(|&n| self.rcfg[n].enabled && self.rcfg[n].cob == cob)?;
        let mut out = Actions::new();
        let need = self.rcfg[n].len as usize;
        if data.len() < need {
            let _ = out.push(Action::TooShort { pdo: n });
            return Some(out);
        }
        let _ = out.push(if data.len() > need { Action::TooLong { pdo: n } } else { Action::LengthOk { pdo: n } });
        let r = &mut self.rpdo[n];
        r.last_rx_us = Some(now_us);
        if r.timed_out {
            r.timed_out = false;
            let _ = out.push(Action::Resumed { pdo: n });
        }
        let mut d = [0u8; 8];
        d[..need].copy_from_slice(&data[..need]);
        if self.rcfg[n].ttype <= 240 {
            r.sync_data = Some((d, need));
        } else {
            let _ = out.push(Action::Apply { pdo: n, data: d, len: need });
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1000;

    fn configured(values: &Values) -> Pdos {
        let mut p = Pdos::default();
        p.restart(values);
        p.start();
        p
    }

    fn sends(a: &Actions) -> usize {
        a.iter().filter(|a| matches!(a, Action::Send { .. })).count()
    }

    #[test]
    fn an_event_driven_tpdo_sends_on_change_within_its_inhibit_time_and_on_its_timer() {
        // TPDO1's defaults: event-driven, inhibit 5 ms, event timer 20 ms.
        let mut v = Values::defaults(5);
        let mut p = configured(&v);
        let slot = p.tcfg[0].map[0].0 as usize;
        let first = p.tick(0, &v);
        assert!(matches!(first[0], Action::Send { cob: 0x185, .. }), "{first:?}");
        assert_eq!(sends(&p.tick(MS, &v)), 0, "nothing changed, the timer not due");
        v.set_slot(slot, v.slot(slot) ^ 1);
        assert_eq!(sends(&p.tick(2 * MS, &v)), 0, "inhibited: 2 ms after the last");
        assert_eq!(p.deadline_us(), Some(5 * MS), "the pending change is due when the inhibit time ends");
        assert_eq!(sends(&p.tick(5 * MS - 1, &v)), 0, "inhibited to the last microsecond");
        let late = p.tick(5 * MS, &v);
        let Action::Send { data, len, .. } = late[0] else { panic!("{late:?}") };
        assert_eq!(data[..len], p.tcfg[0].pack(&v)[..len]);
        assert_eq!(p.deadline_us(), Some(25 * MS), "then the event timer");
        assert_eq!(sends(&p.tick(25 * MS - 1, &v)), 0);
        assert_eq!(sends(&p.tick(25 * MS, &v)), 1);
    }

    #[test]
    fn an_rpdo_is_checked_for_length_timed_out_once_and_resumed() {
        let mut v = Values::defaults(5);
        v.set_at(RPDO_COMM, 5, 100).unwrap(); // 100 ms reception timeout
        let mut p = configured(&v);
        let len = p.rcfg[0].len as usize;
        assert_eq!(p.receive(0, 0x206, &[0; 8]), None, "not an RPDO's identifier");
        let short = p.receive(0, 0x205, &vec![0; len - 1]).unwrap();
        assert_eq!(short.as_slice(), [Action::TooShort { pdo: 0 }]);
        assert_eq!(p.deadline_us(), None, "a short frame is not a reception");
        let ok = p.receive(10 * MS, 0x205, &vec![7; len]).unwrap();
        assert_eq!(ok.as_slice(), [Action::LengthOk { pdo: 0 }, Action::Apply { pdo: 0, data: pad(7, len), len }]);
        let long = p.receive(20 * MS, 0x205, &[7; 8]).unwrap();
        assert_eq!(long.as_slice(), [Action::TooLong { pdo: 0 }, Action::Apply { pdo: 0, data: pad(7, len), len }]);
        assert_eq!(p.deadline_us(), Some(120 * MS + 1));
        let quiet = |p: &mut Pdos, t| {
            p.tick(t, &v).into_iter().filter(|a| !matches!(a, Action::Send { .. })).collect::<Vec<_>>()
        };
        assert_eq!(quiet(&mut p, 120 * MS), []);
        assert_eq!(quiet(&mut p, 120 * MS + 1), [Action::Timeout { pdo: 0 }]);
        assert_eq!(quiet(&mut p, 500 * MS), [], "reported once");
        let back = p.receive(600 * MS, 0x205, &vec![1; len]).unwrap();
        assert_eq!(back[1], Action::Resumed { pdo: 0 });
    }

    fn pad(b: u8, len: usize) -> [u8; 8] {
        let mut d = [0; 8];
        d[..len].fill(b);
        d
    }

    #[test]
    fn synchronous_pdos_wait_for_the_sync_and_cyclic_ones_count_it() {
        let mut v = Values::defaults(5);
        v.set_at(RPDO_COMM, 2, 1).unwrap(); // RPDO1 synchronous
        v.set_at(TPDO_COMM, 2, 3).unwrap(); // TPDO1 every 3rd SYNC
        let mut p = configured(&v);
        let len = p.rcfg[0].len as usize;
        let rx = p.receive(0, 0x205, &vec![9; len]).unwrap();
        assert_eq!(rx.as_slice(), [Action::LengthOk { pdo: 0 }], "deferred to the SYNC");
        let tpdo1 = |a: &Actions| a.iter().filter(|a| matches!(a, Action::Send { cob: 0x185, .. })).count();
        assert_eq!(tpdo1(&p.tick(MS, &v)), 0, "a synchronous TPDO waits for the SYNC");
        assert_eq!(p.sync_receive().as_slice(), [Action::Apply { pdo: 0, data: pad(9, len), len }]);
        assert_eq!(p.sync_receive().as_slice(), [], "applied once");
        let counts: Vec<usize> = (0..6).map(|i| tpdo1(&p.sync_transmit(i * MS, &v))).collect();
        assert_eq!(counts, [0, 0, 1, 0, 0, 1]);
    }

    #[test]
    fn a_communication_record_cannot_take_a_reserved_identifier_nor_move_while_valid() {
        let v = Values::defaults(5);
        assert_eq!(check_comm_write(&v, TPDO_COMM, 1, 0x186), Err(AbortCode::INVALID_VALUE), "valid to valid");
        assert_eq!(check_comm_write(&v, TPDO_COMM, 1, INVALID | 0x185), Ok(()), "disabling");
        let mut off = v.clone();
        off.set_at(TPDO_COMM, 1, INVALID | 0x185).unwrap();
        for id in [0, 0x701, 0x77F, 0x7E4, 0x7E5] {
            assert_eq!(check_comm_write(&off, TPDO_COMM, 1, id), Err(AbortCode::INVALID_VALUE), "{id:#x}");
        }
        assert_eq!(check_comm_write(&off, TPDO_COMM, 1, 0x190), Ok(()));
        assert_eq!(check_comm_write(&off, TPDO_COMM, 1, EXTENDED | 0x190), Err(AbortCode::INVALID_VALUE));
        assert_eq!(check_comm_write(&v, TPDO_COMM, 2, 241), Err(AbortCode::INVALID_VALUE));
        assert_eq!(check_map_write(&v, TPDO_MAP, 0, 0), Err(AbortCode::DEVICE_STATE), "the PDO is valid");
        assert_eq!(check_map_write(&off, TPDO_MAP, 1, 0x2001_0110), Err(AbortCode::DEVICE_STATE), "sub 0 is not 0");
    }
}
