//! Non-volatile storage of the parameters (0x1010/0x1011), the unit's calibration (0x1010
//! sub 4), the usage statistics and the LSS configuration: power-loss safe, wear-levelled, and never on the control path.
//!
//! - **On NOR flash semantics** ([`NvmDevice`]): pages are erased (all ones) and programmed
//!   in double words (8 bytes, once each between erases, as the STM32G4 requires). A read of
//!   a double word whose programming a power cut tore fails its ECC ([`NvmError::Ecc`]).
//! - **A log per group** ([`Group`], [`pages`]): each save appends a record
//!   (`magic, length, sequence, payload, CRC-32`, padded to double words) after the last one;
//!   a full page makes the next save erase the following page of the group's ring and start
//!   there. The newest record that reads back and checks is the group's value: a power cut
//!   at any moment of a save leaves the previous record, which is always on another page than
//!   the one being erased. A page with a torn or unreadable record takes no more records.
//! - **Staged, committed while the motor is idle** ([`ParamStore::stage`],
//!   [`ParamStore::step`]): a save takes a snapshot in RAM and returns; the commit runs one
//!   flash operation per control tick, only while the shell says the motor is idle, so no
//!   page erase (which stalls a single-bank flash for tens of milliseconds) ever falls on a
//!   moving drive. A newer save of the same group replaces the snapshot: the last request is
//!   the one kept.
//! - **Rate-limited**: a group commits at most once every [`MIN_INTERVAL_US`], and at most
//!   [`DAILY_COMMITS`] a day (a token bucket), whatever a client asks; what waits stays
//!   staged. With the group sizes of [`pages`] this bounds the wear for any client
//!   (docs/safety.md gives the lifetime computation).
//!
//! "Restore defaults" is an empty record: the defaults win at the next reset.

/// Flash geometry: erase page and program unit.
pub const PAGE_SIZE: usize = 2048;
pub const WRITE_SIZE: usize = 8;
/// Pages in all.
pub const NVM_PAGES: usize = 14;
/// Total size a device must offer.
pub const NVM_SIZE: usize = NVM_PAGES * PAGE_SIZE;
/// The largest payload a record holds (the communication group's ~800 bytes, with room).
pub const MAX_PAYLOAD: usize = 1024;

/// What each group's stage holds (bytes): its payload's size today with room (communication
/// ~800, application ~300, statistics and keys ~90, LSS 2, calibration ~150).
pub const fn stage_capacity(g: Group) -> usize {
    match g {
        Group::Communication => 1024,
        Group::Application => 512,
        Group::Persistent => 128,
        Group::Lss => 8,
        Group::Calibration => 192,
    }
}

const fn stage_start(g: Group) -> usize {
    match g {
        Group::Communication => 0,
        Group::Application => 1024,
        Group::Persistent => 1024 + 512,
        Group::Lss => 1024 + 512 + 128,
        Group::Calibration => 1024 + 512 + 128 + 8,
    }
}
const STAGE_BYTES: usize = 1024 + 512 + 128 + 8 + 192;
/// Bytes of a group's payload the stage holds.
pub const BANK_SIZE: usize = MAX_PAYLOAD;
/// Commits of one group are this far apart at least (us).
pub const MIN_INTERVAL_US: u64 = 10_000_000;
/// Commits a group may make in a day (the bucket's size; it refills evenly over 24 h).
pub const DAILY_COMMITS: u32 = 100;

/// Flash operations are this far apart at least: one a control tick.
const OP_SPACING_US: u64 = 1000;
const MAGIC: u16 = 0x484D;
const HEADER: usize = 8;
const DAY_US: u64 = 86_400_000_000;

/// A storage group.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Group {
    Communication = 0,
    Application = 1,
    Persistent = 2,
    Lss = 3,
    /// The unit's calibration: written at production and at a calibration, rarely after.
    Calibration = 4,
}

impl Group {
    pub const ALL: [Group; 5] =
        [Group::Lss, Group::Calibration, Group::Communication, Group::Application, Group::Persistent];

    /// The bit of this group in the pending mask (0x2900:1).
    pub const fn bit(self) -> u8 {
        1 << self as u8
    }
}

/// The group's pages: (first page, count). The statistics, saved every few minutes of use,
/// get the most.
pub const fn pages(g: Group) -> (usize, usize) {
    match g {
        Group::Communication => (0, 2),
        Group::Application => (2, 2),
        Group::Lss => (4, 2),
        Group::Persistent => (6, 6),
        Group::Calibration => (12, 2),
    }
}

/// Why storage failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NvmError {
    /// The device refused or lost a program (a power cut, a worn cell, not erased).
    Write,
    /// The device refused or lost an erase.
    Erase,
    /// A double word does not read back (its programming was torn).
    Ecc,
    /// Outside the device.
    OutOfRange,
    /// The record does not fit in a page.
    TooLarge,
}

/// Non-volatile memory with NOR flash semantics, byte-addressed.
pub trait NvmDevice {
    /// Reads `buf.len()` bytes at `offset`; a torn double word is [`NvmError::Ecc`].
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), NvmError>;
    /// Erases page `page` (of [`PAGE_SIZE`] bytes) to all ones.
    fn erase(&mut self, page: usize) -> Result<(), NvmError>;
    /// Programs erased double words at `offset` (both multiples of [`WRITE_SIZE`]).
    fn program(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError>;
}

/// RAM with NOR flash semantics, for tests and the simulator: power cuts that tear the
/// operation they fall on, injected ECC errors, a wear count per page.
#[derive(Clone, Debug)]
pub struct RamNvm {
    pub bytes: [u8; NVM_SIZE],
    /// Double words that fail their ECC on reading (torn programs, injected faults).
    ecc_bad: [u64; NVM_SIZE / WRITE_SIZE / 64],
    /// Flash operations that may still complete before the "power" fails (`None`: never).
    /// The one that meets 0 is torn: half done, its last double word unreadable.
    pub cut_after_ops: Option<usize>,
    /// Every operation fails, doing nothing (a dead or locked flash).
    pub dead: bool,
    /// Bytes programmed and pages erased so far (wear accounting).
    pub written: usize,
    pub erases: [u32; NVM_PAGES],
    /// Operations so far (erase or program).
    pub ops: u64,
}

impl Default for RamNvm {
    fn default() -> Self {
        RamNvm {
            bytes: [0xFF; NVM_SIZE],
            ecc_bad: [0; NVM_SIZE / WRITE_SIZE / 64],
            cut_after_ops: None,
            dead: false,
            written: 0,
            erases: [0; NVM_PAGES],
            ops: 0,
        }
    }
}

impl RamNvm {
    /// Makes the double word at `offset` fail its ECC.
    pub fn inject_ecc(&mut self, offset: usize) {
        let w = offset / WRITE_SIZE;
        self.ecc_bad[w / 64] |= 1 << (w % 64);
    }

    fn set_ecc(&mut self, word: usize, bad: bool) {
        if bad {
            self.ecc_bad[word / 64] |= 1 << (word % 64);
        } else {
            self.ecc_bad[word / 64] &= !(1 << (word % 64));
        }
    }

    fn bad(&self, word: usize) -> bool {
        self.ecc_bad[word / 64] & (1 << (word % 64)) != 0
    }

    /// Counts an operation; `false` if the power fails during this one.
    fn power(&mut self) -> bool {
        self.ops += 1;
        match self.cut_after_ops.as_mut() {
            Some(0) => false,
            Some(n) => {
                *n -= 1;
                true
            }
            None => true,
        }
    }
}

impl NvmDevice for RamNvm {
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), NvmError> {
        let end = offset.checked_add(buf.len()).filter(|&e| e <= NVM_SIZE).ok_or(NvmError::OutOfRange)?;
        if (offset / WRITE_SIZE..end.div_ceil(WRITE_SIZE)).any(|w| self.bad(w)) {
            return Err(NvmError::Ecc);
        }
        buf.copy_from_slice(&self.bytes[offset..end]);
        Ok(())
    }

    fn erase(&mut self, page: usize) -> Result<(), NvmError> {
        if page >= NVM_PAGES || self.dead {
            return Err(NvmError::Erase);
        }
        let range = page * PAGE_SIZE..(page + 1) * PAGE_SIZE;
        if !self.power() {
            // A torn erase: the first half erased, the rest unreadable.
            let mid = range.start + PAGE_SIZE / 2;
            self.bytes[range.start..mid].fill(0xFF);
            for w in range.start / WRITE_SIZE..mid / WRITE_SIZE {
                self.set_ecc(w, false);
            }
            for w in mid / WRITE_SIZE..range.end / WRITE_SIZE {
                self.set_ecc(w, true);
            }
            return Err(NvmError::Erase);
        }
        self.bytes[range.clone()].fill(0xFF);
        for w in range.start / WRITE_SIZE..range.end / WRITE_SIZE {
            self.set_ecc(w, false);
        }
        self.erases[page] += 1;
        Ok(())
    }

    fn program(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset % WRITE_SIZE != 0 || data.len() % WRITE_SIZE != 0 {
            return Err(NvmError::Write);
        }
        let end = offset.checked_add(data.len()).filter(|&e| e <= NVM_SIZE).ok_or(NvmError::OutOfRange)?;
        if self.dead || self.bytes[offset..end].iter().any(|&b| b != 0xFF) {
            return Err(NvmError::Write); // the STM32G4 refuses to program a word twice
        }
        let words = data.len() / WRITE_SIZE;
        let done = if self.power() { words } else { words / 2 };
        self.bytes[offset..offset + done * WRITE_SIZE].copy_from_slice(&data[..done * WRITE_SIZE]);
        self.written += done * WRITE_SIZE;
        if done < words {
            // The word being programmed when the power failed: some bits, no valid ECC.
            let w = offset / WRITE_SIZE + done;
            self.bytes[w * WRITE_SIZE] &= data[done * WRITE_SIZE];
            self.set_ecc(w, true);
            return Err(NvmError::Write);
        }
        Ok(())
    }
}

/// CRC-32 (IEEE 802.3), the `crc` crate's table-less implementation: small code for a few
/// records a day.
const CRC: crc::Crc<u32, crc::NoTable> = crc::Crc::<u32, crc::NoTable>::new(&crc::CRC_32_ISO_HDLC);

pub fn crc32(data: &[u8]) -> u32 {
    CRC.checksum(data)
}

/// The bytes a record of `len` bytes of values takes in the memory (header, CRC, padding).
pub const fn record_size(len: usize) -> usize {
    (HEADER + len + 4).div_ceil(WRITE_SIZE) * WRITE_SIZE
}

/// Where a group's log stands: its newest record and where the next one goes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Head {
    /// The newest valid record: (absolute offset, sequence, payload length).
    newest: Option<(usize, u32, usize)>,
    /// Free space after the newest record's page's last record, if that page takes more.
    free_at: Option<usize>,
}

/// A commit in progress: what is left to do for the staged record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Erase this page, then program at its start.
    Erase(usize),
    /// Program at this absolute offset.
    Program(usize),
}

/// What one [`ParamStore::step`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    /// Nothing to do, or not now (the motor moves, or the rate limit holds).
    Idle,
    /// One flash operation done; more to come.
    Progress,
    /// The group's staged record is stored.
    Committed(Group),
    /// The operation failed; the record stays staged and is tried again later.
    Failed(Group, NvmError),
}

/// A group's stage (its bytes in [`ParamStore`]'s buffer) and rate limit.
#[derive(Clone, Copy, Debug)]
struct Slot {
    len: usize,
    staged: bool,
    phase: Option<Phase>,
    last_commit_us: Option<u64>,
    tokens: u32,
    tokens_at_us: u64,
}

impl Default for Slot {
    fn default() -> Self {
        Slot { len: 0, staged: false, phase: None, last_commit_us: None, tokens: DAILY_COMMITS, tokens_at_us: 0 }
    }
}

/// The groups' logs on an [`NvmDevice`], with their stages.
#[derive(Clone, Debug)]
pub struct ParamStore<D> {
    pub device: D,
    slots: [Slot; 5],
    stage: [u8; STAGE_BYTES],
    /// When the last flash operation ran: one a control tick at most, however often the
    /// shell calls [`ParamStore::step`].
    last_op_us: Option<u64>,
    /// Commits done, failed, and pages erased since start-up (0x2900).
    pub commits: u32,
    pub failures: u32,
    pub erases: u32,
}

impl<D: NvmDevice> ParamStore<D> {
    pub fn new(device: D) -> Self {
        ParamStore {
            device,
            slots: Default::default(),
            stage: [0; STAGE_BYTES],
            last_op_us: None,
            commits: 0,
            failures: 0,
            erases: 0,
        }
    }

    /// Reads and checks the record at `offset`: its sequence and payload length.
    fn record_at(&mut self, offset: usize, buf: &mut [u8; MAX_PAYLOAD]) -> Result<Option<(u32, usize)>, ()> {
        let mut h = [0u8; HEADER];
        self.device.read(offset, &mut h).map_err(|_| ())?;
        if h.iter().all(|&b| b == 0xFF) {
            return Ok(None); // erased: the end of the page's records
        }
        let len = u16::from_le_bytes([h[2], h[3]]) as usize;
        if u16::from_le_bytes([h[0], h[1]]) != MAGIC
            || len > MAX_PAYLOAD
            || offset % PAGE_SIZE + record_size(len) > PAGE_SIZE
        {
            return Err(());
        }
        let mut crc = [0u8; 4];
        self.device.read(offset + HEADER, &mut buf[..len]).map_err(|_| ())?;
        self.device.read(offset + HEADER + len, &mut crc).map_err(|_| ())?;
        let mut c = CRC.digest();
        c.update(&h);
        c.update(&buf[..len]);
        if c.finalize() != u32::from_le_bytes(crc) {
            return Err(());
        }
        Ok(Some((u32::from_le_bytes([h[4], h[5], h[6], h[7]]), len)))
    }

    /// Scans a group's pages for its newest record and the free space after it.
    fn head(&mut self, group: Group) -> Head {
        let (first, count) = pages(group);
        let mut buf = [0u8; MAX_PAYLOAD];
        let mut head = Head::default();
        let mut newest_free: Option<Option<usize>> = None;
        for p in first..first + count {
            let start = p * PAGE_SIZE;
            let mut at = start;
            let mut free = None;
            let mut last_in_page: Option<(usize, u32, usize)> = None;
            while at + HEADER <= start + PAGE_SIZE {
                match self.record_at(at, &mut buf) {
                    Ok(Some((seq, len))) => {
                        last_in_page = Some((at, seq, len));
                        at += record_size(len);
                    }
                    Ok(None) => {
                        free = Some(at);
                        break;
                    }
                    Err(()) => break, // torn or unreadable: this page takes no more
                }
            }
            if let Some(r) = last_in_page {
                let newer = head.newest.is_none_or(|(_, s, _)| r.1.wrapping_sub(s) as i32 > 0);
                if newer {
                    head.newest = Some(r);
                    newest_free = Some(free);
                }
            }
        }
        head.free_at = newest_free.flatten();
        head
    }

    /// Reads the group's newest record into `out`; returns its length, `None` if the group
    /// was never stored (or nothing of it reads back).
    pub fn load(&mut self, group: Group, out: &mut [u8; MAX_PAYLOAD]) -> Option<usize> {
        let (offset, _, _) = self.head(group).newest?;
        let (_, len) = self.record_at(offset, out).ok()??;
        Some(len)
    }

    /// Takes a snapshot of `payload` to store (replacing one not yet committed).
    pub fn stage(&mut self, group: Group, payload: &[u8]) -> Result<(), NvmError> {
        if payload.len() > stage_capacity(group) {
            return Err(NvmError::TooLarge);
        }
        let at = stage_start(group);
        self.stage[at..at + payload.len()].copy_from_slice(payload);
        let s = &mut self.slots[group as usize];
        s.len = payload.len();
        s.staged = true;
        s.phase = None; // a new record: where it goes is worked out again
        Ok(())
    }

    /// The groups with a record staged and not yet stored ([`Group::bit`]s).
    pub fn pending(&self) -> u8 {
        Group::ALL.iter().filter(|g| self.slots[**g as usize].staged).fold(0, |m, g| m | g.bit())
    }

    fn allowed(&mut self, group: Group, now_us: u64) -> bool {
        let s = &mut self.slots[group as usize];
        let refill = (now_us.saturating_sub(s.tokens_at_us) / (DAY_US / DAILY_COMMITS as u64)) as u32;
        if refill > 0 {
            s.tokens = (s.tokens + refill).min(DAILY_COMMITS);
            s.tokens_at_us = now_us;
        }
        let spaced = s.last_commit_us.is_none_or(|t| now_us.saturating_sub(t) >= MIN_INTERVAL_US);
        spaced && (s.tokens > 0 || s.phase.is_some())
    }

    /// One step of the commit in progress: at most one flash operation, and only when
    /// `idle` (the motor off: the shell's say). Call once per control tick.
    pub fn step(&mut self, now_us: u64, idle: bool) -> Step {
        if !idle || self.last_op_us.is_some_and(|t| now_us < t + OP_SPACING_US) {
            return Step::Idle;
        }
        let Some(group) = Group::ALL.into_iter().find(|g| self.slots[*g as usize].staged && self.allowed(*g, now_us))
        else {
            return Step::Idle;
        };
        let len = self.slots[group as usize].len;
        let phase = match self.slots[group as usize].phase {
            Some(p) => p,
            None => {
                let head = self.head(group);
                let (first, count) = pages(group);
                match (head.newest, head.free_at) {
                    (Some(_), Some(at)) if at % PAGE_SIZE + record_size(len) <= PAGE_SIZE => Phase::Program(at),
                    (Some((at, _, _)), _) => Phase::Erase(first + (at / PAGE_SIZE - first + 1) % count),
                    (None, _) => Phase::Erase(first),
                }
            }
        };
        if self.slots[group as usize].phase.is_none() {
            // A commit starts: it takes one of the day's tokens.
            let s = &mut self.slots[group as usize];
            s.tokens = s.tokens.saturating_sub(1);
        }
        self.last_op_us = Some(now_us);
        match phase {
            Phase::Erase(page) => {
                self.erases += 1;
                match self.device.erase(page) {
                    Ok(()) => {
                        self.slots[group as usize].phase = Some(Phase::Program(page * PAGE_SIZE));
                        Step::Progress
                    }
                    Err(e) => self.failed(group, now_us, e),
                }
            }
            Phase::Program(at) => {
                let seq = self.head(group).newest.map_or(1, |(_, s, _)| s.wrapping_add(1));
                let mut rec = [0xFFu8; record_size(MAX_PAYLOAD)];
                let at_stage = stage_start(group);
                rec[0..2].copy_from_slice(&MAGIC.to_le_bytes());
                rec[2..4].copy_from_slice(&(len as u16).to_le_bytes());
                rec[4..8].copy_from_slice(&seq.to_le_bytes());
                rec[HEADER..HEADER + len].copy_from_slice(&self.stage[at_stage..at_stage + len]);
                let crc = crc32(&rec[..HEADER + len]);
                rec[HEADER + len..HEADER + len + 4].copy_from_slice(&crc.to_le_bytes());
                match self.device.program(at, &rec[..record_size(len)]) {
                    Ok(()) => {
                        let s = &mut self.slots[group as usize];
                        s.staged = false;
                        s.phase = None;
                        s.last_commit_us = Some(now_us);
                        self.commits += 1;
                        Step::Committed(group)
                    }
                    Err(e) => self.failed(group, now_us, e),
                }
            }
        }
    }

    fn failed(&mut self, group: Group, now_us: u64, e: NvmError) -> Step {
        // The record stays staged; the next try works out its place again (the failed
        // page takes no more records) after the rate limit's interval.
        let s = &mut self.slots[group as usize];
        s.phase = None;
        s.last_commit_us = Some(now_us);
        self.failures += 1;
        Step::Failed(group, e)
    }

    /// Commits everything staged now, whatever the rate limit (an NMT reset or a power-down
    /// warning: the motor is stopped). Returns the first failure.
    pub fn flush(&mut self, now_us: u64) -> Result<(), NvmError> {
        for s in self.slots.iter_mut() {
            s.last_commit_us = None;
            s.tokens = s.tokens.max(1);
        }
        let mut result = Ok(());
        self.last_op_us = None;
        for _ in 0..4 * 3 {
            match self.step(now_us, true) {
                Step::Idle => break,
                Step::Failed(g, e) => {
                    result = result.and(Err(e));
                    self.slots[g as usize].staged = false; // given up: reported, not looped
                }
                _ => {}
            }
            for s in self.slots.iter_mut() {
                s.last_commit_us = None;
            }
            self.last_op_us = None;
        }
        result
    }

    /// Stages and commits at once (tests, and the boot-time report with the motor off).
    pub fn save(&mut self, group: Group, payload: &[u8]) -> Result<(), NvmError> {
        self.stage(group, payload)?;
        self.flush(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Steps a tick at a time from `now_us` until the commit ends (or nothing happens).
    fn commit(s: &mut ParamStore<RamNvm>, now_us: u64) -> Step {
        for k in 0..4 {
            match s.step(now_us + k * OP_SPACING_US, true) {
                Step::Progress => continue,
                other => return other,
            }
        }
        Step::Idle
    }

    #[test]
    fn a_saved_record_loads_back() {
        let mut s = ParamStore::new(RamNvm::default());
        let mut out = [0u8; MAX_PAYLOAD];
        assert_eq!(s.load(Group::Application, &mut out), None);
        s.save(Group::Application, b"hello").unwrap();
        assert_eq!(s.load(Group::Application, &mut out), Some(5));
        assert_eq!(&out[..5], b"hello");
        s.save(Group::Application, b"world!").unwrap();
        assert_eq!(s.load(Group::Application, &mut out), Some(6));
        assert_eq!(&out[..6], b"world!");
        assert_eq!(s.load(Group::Communication, &mut out), None, "groups are independent");
    }

    #[test]
    fn nothing_reaches_the_flash_while_the_motor_moves_and_the_last_request_is_kept() {
        let mut s = ParamStore::new(RamNvm::default());
        s.stage(Group::Application, b"first").unwrap();
        s.stage(Group::Application, b"second").unwrap();
        for t in 0..100 {
            assert_eq!(s.step(t * 1000, false), Step::Idle);
        }
        assert_eq!(s.device.ops, 0);
        assert_eq!(s.pending(), Group::Application.bit());
        // Idle: one operation a tick (an erase, then the program).
        assert_eq!(s.step(100_000, true), Step::Progress);
        assert_eq!(s.device.ops, 1);
        assert_eq!(s.step(101_000, true), Step::Committed(Group::Application));
        let mut out = [0u8; MAX_PAYLOAD];
        assert_eq!(s.load(Group::Application, &mut out), Some(6));
        assert_eq!(&out[..6], b"second");
        assert_eq!(s.pending(), 0);
    }

    #[test]
    fn commits_are_rate_limited_per_group() {
        let mut s = ParamStore::new(RamNvm::default());
        s.stage(Group::Application, b"a").unwrap();
        assert_eq!(commit(&mut s, 0), Step::Committed(Group::Application));
        s.stage(Group::Application, b"b").unwrap();
        // The first commit ended with its program, one tick after its erase.
        assert_eq!(s.step(OP_SPACING_US + MIN_INTERVAL_US - 1, true), Step::Idle, "too soon");
        assert_eq!(commit(&mut s, OP_SPACING_US + MIN_INTERVAL_US), Step::Committed(Group::Application));
        // A day's budget, then one more only as the bucket refills.
        let mut t = 2 * (MIN_INTERVAL_US + OP_SPACING_US);
        let mut n = 2;
        loop {
            s.stage(Group::Application, &[n as u8]).unwrap();
            if commit(&mut s, t) != Step::Committed(Group::Application) {
                break;
            }
            n += 1;
            t += MIN_INTERVAL_US + OP_SPACING_US;
        }
        // The day's hundred, and one more the bucket refilled meanwhile (one per 864 s).
        let refilled = t / (DAY_US / DAILY_COMMITS as u64);
        assert_eq!(n as u64, DAILY_COMMITS as u64 + refilled, "a hundred a day");
        assert_eq!(commit(&mut s, t + DAY_US / DAILY_COMMITS as u64), Step::Committed(Group::Application));
    }

    #[test]
    fn a_page_holds_many_records_and_the_ring_moves_on() {
        let mut s = ParamStore::new(RamNvm::default());
        let mut t = 0;
        for i in 0..200u32 {
            s.stage(Group::Persistent, &[i as u8; 78]).unwrap();
            assert_eq!(s.stage(Group::Persistent, &[0; 129]), Err(NvmError::TooLarge));
            s.stage(Group::Persistent, &[i as u8; 78]).unwrap();
            assert_eq!(commit(&mut s, t), Step::Committed(Group::Persistent));
            t += DAY_US; // past every limit
            let mut out = [0u8; MAX_PAYLOAD];
            assert_eq!(s.load(Group::Persistent, &mut out), Some(78));
            assert_eq!(out[0], i as u8);
        }
        // 78-byte payloads: 96-byte records, 21 to a page; 200 records over the 6 pages.
        let (first, count) = pages(Group::Persistent);
        let erases: u32 = s.device.erases[first..first + count].iter().sum();
        assert_eq!(erases, 200u32.div_ceil(21), "an erase per 21 records");
        assert!(s.device.erases[first..first + count].iter().all(|&e| e <= 2), "{:?}", s.device.erases);
    }

    #[test]
    fn a_torn_record_or_an_ecc_error_falls_back_to_the_last_complete_one() {
        let mut s = ParamStore::new(RamNvm::default());
        s.save(Group::Communication, b"good parameters").unwrap();
        let mut out = [0u8; MAX_PAYLOAD];
        // An ECC error in the newest record: the one before it.
        s.save(Group::Communication, b"newer parameters").unwrap();
        let (at, _, _) = s.head(Group::Communication).newest.unwrap();
        s.device.inject_ecc(at + 8);
        assert_eq!(s.load(Group::Communication, &mut out), Some(15));
        assert_eq!(&out[..15], b"good parameters");
        // And the next save goes elsewhere, then is read.
        s.save(Group::Communication, b"third").unwrap();
        assert_eq!(s.load(Group::Communication, &mut out), Some(5));
        assert_eq!(&out[..5], b"third");
    }

    proptest! {
        /// A power cut at any flash operation of any save, wherever the log stands, leaves
        /// the previous record, or the new one when the cut came after its last operation:
        /// never garbage, never nothing. The next save after the cut works.
        #[test]
        fn a_power_cut_at_any_operation_leaves_the_last_complete_record(
            saves in 1usize..60,
            len in 1usize..900,
            cut in 0usize..3,
        ) {
            let mut s = ParamStore::new(RamNvm::default());
            for i in 0..saves {
                s.save(Group::Communication, &vec![i as u8; len]).unwrap();
            }
            s.device.cut_after_ops = Some(cut);
            let ok = s.save(Group::Communication, &vec![0xAB; len]).is_ok();
            s.device.cut_after_ops = None;
            // The power comes back: a fresh store over the same memory.
            let mut s = ParamStore::new(s.device.clone());
            let mut out = [0u8; MAX_PAYLOAD];
            let n = s.load(Group::Communication, &mut out).unwrap();
            let want = if ok { 0xAB } else { (saves - 1) as u8 };
            prop_assert_eq!(&out[..n], &vec![want; len][..]);
            s.save(Group::Communication, b"after").unwrap();
            prop_assert_eq!(s.load(Group::Communication, &mut out), Some(5));
        }
    }
}

// ---------------------------------------------------------------- the dictionary's objects

/// 0x1010 "store parameters" and 0x1011 "restore default parameters" (CiA 301 7.5.2.13-14):
/// sub 1 all, sub 2 communication, sub 3 application, and 0x1010 sub 4 the unit's calibration
/// (not in "all", and no 0x1011 sub: the defaults never replace it); the persistent group
/// (statistics, keys) and the LSS record are staged by their owners.
pub mod parameters {
    use myohand_od::table::{RESTORE_SIGNATURE, STORE_SIGNATURE};
    use myohand_od::Storage;

    use super::{Group, NvmDevice, NvmError, ParamStore, MAX_PAYLOAD};
    use crate::abort::AbortCode;
    use crate::values::Values;

    pub const STORE: u16 = 0x1010;
    pub const RESTORE: u16 = 0x1011;

    /// The dictionary's values a group holds.
    pub fn storage_of(g: Group) -> Storage {
        match g {
            Group::Communication => Storage::Communication,
            Group::Persistent => Storage::Persistent,
            Group::Calibration => Storage::Calibration,
            Group::Application | Group::Lss => Storage::Application,
        }
    }

    /// The groups sub 1-4 of 0x1010 and sub 1-3 of 0x1011 name (the dictionary has no
    /// 0x1011 sub 4).
    pub fn groups_of(sub: u8) -> impl Iterator<Item = Group> {
        let comm = sub == 1 || sub == 2;
        let app = sub == 1 || sub == 3;
        [(comm, Group::Communication), (app, Group::Application), (sub == 4, Group::Calibration)]
            .into_iter()
            .filter(|(on, _)| *on)
            .map(|(_, g)| g)
    }

    /// Only the signature ("save", "load") triggers a store or a restore.
    pub fn check_signature(index: u16, raw: u32) -> Result<(), AbortCode> {
        let expected = if index == STORE { STORE_SIGNATURE } else { RESTORE_SIGNATURE };
        if raw == expected {
            Ok(())
        } else {
            Err(AbortCode::CANNOT_STORE)
        }
    }

    impl<D: NvmDevice> ParamStore<D> {
        /// 0x1010 sub `sub`: stages a snapshot of the groups it names.
        pub fn store_parameters(&mut self, values: &Values, sub: u8) -> Result<(), AbortCode> {
            let mut buf = [0u8; MAX_PAYLOAD];
            for g in groups_of(sub) {
                let n = values.serialize(storage_of(g), &mut buf);
                self.stage(g, &buf[..n]).map_err(|_| AbortCode::HARDWARE)?;
            }
            Ok(())
        }

        /// 0x1011 sub `sub`: stages an empty record for the groups it names (the defaults
        /// win at the next reset).
        pub fn restore_defaults(&mut self, sub: u8) -> Result<(), AbortCode> {
            for g in groups_of(sub) {
                self.stage(g, &[]).map_err(|_| AbortCode::HARDWARE)?;
            }
            Ok(())
        }

        /// Stages the persistent group (usage statistics, access key).
        pub fn stage_persistent(&mut self, values: &Values) -> Result<(), NvmError> {
            let mut buf = [0u8; MAX_PAYLOAD];
            let n = values.serialize(Storage::Persistent, &mut buf);
            self.stage(Group::Persistent, &buf[..n])
        }

        /// A group's values: its defaults, then its stored record if one reads back.
        pub fn load_values(&mut self, values: &mut Values, g: Group) {
            let mut buf = [0u8; MAX_PAYLOAD];
            let s = storage_of(g);
            values.reset_group(s);
            if let Some(n) = self.load(g, &mut buf) {
                values.deserialize(s, &buf[..n]);
            }
        }
    }
}
