//! # myohand-od: the hand's object dictionary, declared once
//!
//! - [`table`]: the declaration itself, one readable table ([`table::OBJECTS`]).
//! - [`entry`]: descriptors ([`Object`], [`Sub`], [`EntryRef`]) and their `const` builders.
//! - [`types`]: CANopen data types, access, storage groups, units.
//! - [`pdo`]: the grip command RPDO1 carries, typed ([`pdo::GripCommand`]).
//! - [`units`]: parsing `45N`, `300ms`, `60%` into raw values and back, with range checks.
//! - `eds` and `docs` (feature `std`): the CiA 306 EDS file and the Markdown reference.
//!
//! The firmware (`myohand-device`) builds its value store from [`entries`] in order: an
//! entry's [`EntryRef::ordinal`] is its slot. Lookups are binary searches, no allocation.
#![cfg_attr(not(feature = "std"), no_std)]
#![deny(unsafe_code)]

pub mod emcy_code;
pub mod entry;
pub mod pdo;
pub mod table;
pub mod types;
pub mod units;

#[cfg(feature = "std")]
pub mod docs;
#[cfg(feature = "std")]
pub mod eds;

pub use entry::{DefaultValue, EntryRef, Object, Sub};
pub use table::OBJECTS;
pub use types::{Access, DataType, Lock, ObjectKind, Quantity, Storage, Unit, WriteHook};
pub use units::ValueError;

/// Number of objects (indices) in the dictionary.
pub const OBJECT_COUNT: usize = OBJECTS.len();

const fn offsets() -> [u16; OBJECT_COUNT] {
    let mut out = [0u16; OBJECT_COUNT];
    let mut acc = 0usize;
    let mut i = 0;
    while i < OBJECT_COUNT {
        out[i] = acc as u16;
        acc += OBJECTS[i].subs.len();
        i += 1;
    }
    out
}

const fn count_entries() -> usize {
    let mut acc = 0;
    let mut i = 0;
    while i < OBJECT_COUNT {
        acc += OBJECTS[i].subs.len();
        i += 1;
    }
    acc
}

/// First ordinal of each object's sub-entries.
static OFFSETS: [u16; OBJECT_COUNT] = offsets();

/// Number of sub-entries in the dictionary: the size of the firmware's value table.
pub const ENTRY_COUNT: usize = count_entries();

/// Why a lookup failed; each maps to one SDO abort code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LookupError {
    /// No object at this index (abort 0x06020000).
    NoObject(u16),
    /// The object exists, the sub-index does not (abort 0x06090011).
    NoSub(u16, u8),
}

impl LookupError {
    /// The CiA 301 SDO abort code for this failure.
    pub const fn abort_code(self) -> u32 {
        match self {
            LookupError::NoObject(_) => 0x0602_0000,
            LookupError::NoSub(..) => 0x0609_0011,
        }
    }
}

impl core::fmt::Display for LookupError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LookupError::NoObject(i) => write!(f, "object 0x{i:04X} does not exist"),
            LookupError::NoSub(i, s) => write!(f, "object 0x{i:04X} has no sub-index {s}"),
        }
    }
}

/// The object at `index`.
pub fn object(index: u16) -> Option<(usize, &'static Object)> {
    let objects: &'static [Object] = OBJECTS;
    objects.binary_search_by_key(&index, |o| o.index).ok().map(|i| (i, &objects[i]))
}

/// The entry at `index:sub`.
pub fn entry(index: u16, sub: u8) -> Result<EntryRef, LookupError> {
    let (oi, object) = object(index).ok_or(LookupError::NoObject(index))?;
    let pos = object.subs.binary_search_by_key(&sub, |s| s.sub).map_err(|_| LookupError::NoSub(index, sub))?;
    Ok(EntryRef { object, sub: &object.subs[pos], ordinal: OFFSETS[oi] as usize + pos })
}

/// The entry at a value-table slot.
pub fn entry_at(ordinal: usize) -> Option<EntryRef> {
    if ordinal >= ENTRY_COUNT {
        return None;
    }
    let oi = match OFFSETS.binary_search(&(ordinal as u16)) {
        Ok(i) => i,
        Err(i) => i - 1,
    };
    let object = &OBJECTS[oi];
    Some(EntryRef { object, sub: &object.subs[ordinal - OFFSETS[oi] as usize], ordinal })
}

/// Every entry, in index/sub-index order (ordinal order).
pub fn entries() -> impl Iterator<Item = EntryRef> {
    (0..ENTRY_COUNT).filter_map(entry_at)
}

/// The entry with this CLI name (`grip.max-force.opposed`).
pub fn by_name(name: &str) -> Option<EntryRef> {
    entries().find(|e| e.cli_matches(name))
}

/// The entry whose CLI name is nearest to `name` (for "did you mean" hints), by `strsim`'s
/// Levenshtein distance; host tools only (the firmware never suggests).
#[cfg(feature = "std")]
pub fn suggest(name: &str) -> Option<EntryRef> {
    let mut best: Option<(usize, EntryRef)> = None;
    for e in entries() {
        let mut buf = [0u8; 64];
        let d = strsim::levenshtein(name, e.cli_name(&mut buf));
        if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
            best = Some((d, e));
        }
    }
    best.filter(|(d, _)| *d <= name.len().max(3) / 2 + 2).map(|(_, e)| e)
}

#[cfg(test)]
mod tests;

impl core::error::Error for LookupError {}
impl core::error::Error for ValueError {}

/// An integer as people and CANopen tools write one: decimal (with an optional sign) or
/// hexadecimal after `0x`/`0X`. The one parser of that syntax for the CLI, the 309-3 and
/// HTTP servers and the key files; `None` for anything else, or past `i64`.
pub fn parse_integer(text: &str) -> Option<i64> {
    match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(h) if h.bytes().all(|b| b.is_ascii_hexdigit()) => i64::from_str_radix(h, 16).ok(),
        Some(_) => None,
        None => text.parse().ok(),
    }
}

/// The declaration of `index:sub`, found at compile time where used in a `const`; fails the
/// build, as [`ordinal`], for an address that is not in the dictionary.
pub const fn declared(index: u16, sub: u8) -> &'static Sub {
    let mut i = 0;
    while i < OBJECT_COUNT {
        if OBJECTS[i].index == index {
            let subs: &'static [Sub] = OBJECTS[i].subs;
            let mut j = 0;
            while j < subs.len() {
                if subs[j].sub == sub {
                    return &subs[j];
                }
                j += 1;
            }
        }
        i += 1;
    }
    panic!("no such entry in the dictionary")
}

/// The value-table slot of `index:sub`, computed at compile time where used in a `const`
/// (the firmware's hot paths read fixed entries without a lookup). Panics in const
/// evaluation, i.e. fails the build, for an address that is not in the dictionary.
pub const fn ordinal(index: u16, sub: u8) -> usize {
    let mut i = 0;
    while i < OBJECT_COUNT {
        if OBJECTS[i].index == index {
            let subs = OBJECTS[i].subs;
            let mut j = 0;
            while j < subs.len() {
                if subs[j].sub == sub {
                    return offsets()[i] as usize + j;
                }
                j += 1;
            }
        }
        i += 1;
    }
    panic!("no such entry in the dictionary")
}
