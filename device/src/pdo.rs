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
        let word = values.at(map_index, sub);
        let e = check_mapping_word(word, dir)?.ok_or(AbortCode::PARAMETER_INCOMPATIBLE)?;
        bits += e.sub.data_type.size_bits() as u32;
    }
    if bits > 64 {
        return Err(AbortCode::PDO_TOO_LONG);
    }
    Ok(())
}

/// The mapped entries of a PDO (validated at configuration; invalid words are skipped).
pub fn mapped(values: &Values, map_index: u16) -> heapless::Vec<EntryRef, 8> {
    let count = values.at(map_index, 0).min(8) as u8;
    let mut out = heapless::Vec::new();
    for sub in 1..=count {
        let word = values.at(map_index, sub);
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
        let cob = values.at(comm, 1);
        let mut c = Config {
            cob: (cob & 0x7FF) as u16,
            ttype: values.at(comm, 2) as u8,
            inhibit_us: if dir == Dir::Tx { values.at(comm, 3) as u64 * 100 } else { 0 },
            timer_us: values.at(comm, 5) as u64 * 1000,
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
pub struct Tpdo {
    pub sync_count: u8,
    pub last_sent_us: Option<u64>,
    pub last_data: [u8; 8],
    pub last_len: usize,
    /// Data changed during the inhibit time: send when it ends.
    pub pending: bool,
}

/// Runtime state of an RPDO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rpdo {
    pub last_rx_us: Option<u64>,
    pub timed_out: bool,
    /// A synchronous RPDO's data, applied at the next SYNC.
    pub sync_data: Option<([u8; 8], usize)>,
}
