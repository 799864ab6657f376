//! The dictionary's values: one `u32` slot per entry (in `myohand-od` ordinal order) and the
//! writable text. Built from the declaration; nothing here is listed twice.

use myohand_od::{entries, entry_at, DefaultValue, EntryRef, Storage, ENTRY_COUNT};

use crate::sdo::MAX_OBJECT;

/// Index of the one writable text entry (the hand label).
pub const LABEL_INDEX: u16 = 0x2F01;

/// All values of the dictionary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Values {
    raw: [u32; ENTRY_COUNT],
    label: [u8; MAX_OBJECT],
    label_len: usize,
    node_id: u8,
}

impl Values {
    /// The declared defaults for a node id.
    pub fn defaults(node_id: u8) -> Values {
        let mut v = Values { raw: [0; ENTRY_COUNT], label: [0; MAX_OBJECT], label_len: 0, node_id };
        for e in entries() {
            v.raw[e.ordinal] = e.sub.default.resolve(node_id) as u32;
        }
        v
    }

    pub fn node_id(&self) -> u8 {
        self.node_id
    }

    /// Resets every entry of a storage group to its default.
    pub fn reset_group(&mut self, group: Storage) {
        for e in entries().filter(|e| e.sub.storage == group) {
            self.raw[e.ordinal] = e.sub.default.resolve(self.node_id) as u32;
            if e.index() == LABEL_INDEX {
                self.label_len = 0;
            }
        }
    }

    /// Raw value of an entry (bit pattern of its type, zero-extended).
    pub fn get(&self, e: &EntryRef) -> u32 {
        self.raw[e.ordinal]
    }

    /// Raw value at a slot (see [`myohand_od::ordinal`]).
    #[inline]
    pub fn slot(&self, ordinal: usize) -> u32 {
        self.raw[ordinal]
    }

    #[inline]
    pub fn set_slot(&mut self, ordinal: usize, raw: u32) {
        self.raw[ordinal] = raw;
    }

    /// Raw value at a fixed address: the address is checked when the firmware is built (one
    /// the dictionary lacks does not compile) and its slot found then, not searched for.
    #[inline]
    pub fn of<const INDEX: u16, const SUB: u8>(&self) -> u32 {
        self.raw[const { myohand_od::ordinal(INDEX, SUB) }]
    }

    /// The value at a fixed address in its declared display unit: the raw value, signed as
    /// its data type, times its declared scale (0x2100:1 of 450 is 45.0 N). The scale is the
    /// dictionary's, taken when built.
    #[inline]
    pub fn physical<const INDEX: u16, const SUB: u8>(&self) -> f32 {
        let sub = const { myohand_od::declared(INDEX, SUB) };
        sub.data_type.from_raw_u32(self.of::<INDEX, SUB>()) as f32
            * const { myohand_od::declared(INDEX, SUB).scale as f32 }
    }

    /// The value at a fixed address in its unit's SI base (a current in mA as amperes, a
    /// voltage in mV as volts, a per mille as a ratio; seconds, degrees and newtons as such).
    #[inline]
    pub fn si<const INDEX: u16, const SUB: u8>(&self) -> f32 {
        let sub = const { myohand_od::declared(INDEX, SUB) };
        sub.data_type.from_raw_u32(self.of::<INDEX, SUB>()) as f32
            * const { myohand_od::declared(INDEX, SUB).si_scale() as f32 }
    }

    /// Sets the raw value at a fixed address (checked when built, as [`Values::of`]).
    #[inline]
    pub fn set_of<const INDEX: u16, const SUB: u8>(&mut self, raw: u32) {
        self.raw[const { myohand_od::ordinal(INDEX, SUB) }] = raw;
    }

    /// Raw value at a computed address; `None` where the dictionary has no such entry.
    pub fn lookup(&self, index: u16, sub: u8) -> Option<u32> {
        myohand_od::entry(index, sub).ok().map(|e| self.raw[e.ordinal])
    }

    /// Signed value of an entry, per its data type.
    pub fn signed(&self, e: &EntryRef) -> i64 {
        e.sub.data_type.from_raw_u32(self.raw[e.ordinal])
    }

    /// Sets a raw value with no checks (the device's own writes, and committed writes).
    pub fn set(&mut self, e: &EntryRef, raw: u32) {
        self.raw[e.ordinal] = raw;
    }

    /// Sets at a computed address; `Err` (and nothing set) where the dictionary has no such
    /// entry.
    pub fn set_at(&mut self, index: u16, sub: u8, raw: u32) -> Result<(), myohand_od::LookupError> {
        let e = myohand_od::entry(index, sub)?;
        self.raw[e.ordinal] = raw;
        Ok(())
    }

    /// The hand label.
    pub fn label(&self) -> &[u8] {
        &self.label[..self.label_len]
    }

    pub fn set_label(&mut self, text: &[u8]) {
        let n = text.len().min(MAX_OBJECT);
        self.label[..n].copy_from_slice(&text[..n]);
        self.label_len = n;
    }

    /// The bytes an entry reads as (little-endian numbers, text without terminator).
    /// Writes an entry's bytes into `buf` (at least [`MAX_OBJECT`] long); returns their count.
    pub fn read_bytes(&self, e: &EntryRef, buf: &mut [u8]) -> usize {
        match e.sub.data_type.size_bytes() {
            Some(n) => {
                buf[..n].copy_from_slice(&self.raw[e.ordinal].to_le_bytes()[..n]);
                n
            }
            None if e.index() == LABEL_INDEX => {
                buf[..self.label_len].copy_from_slice(self.label());
                self.label_len
            }
            None => match e.sub.default {
                DefaultValue::Text(t) => {
                    let n = t.len().min(MAX_OBJECT).min(buf.len());
                    buf[..n].copy_from_slice(&t.as_bytes()[..n]);
                    n
                }
                _ => 0,
            },
        }
    }

    /// Serialises a storage group: `index u16, sub u8, len u8, bytes` per entry.
    pub fn serialize(&self, group: Storage, out: &mut [u8]) -> usize {
        let mut n = 0;
        let mut buf = [0u8; MAX_OBJECT];
        for e in
            entries().filter(|e| e.sub.storage == group && (e.sub.access.writable() || group == Storage::Persistent))
        {
            let len = self.read_bytes(&e, &mut buf);
            if n + 4 + len > out.len() {
                break;
            }
            out[n..n + 2].copy_from_slice(&e.index().to_le_bytes());
            out[n + 2] = e.subindex();
            out[n + 3] = len as u8;
            out[n + 4..n + 4 + len].copy_from_slice(&buf[..len]);
            n += 4 + len;
        }
        n
    }

    /// Loads a serialised group; entries that no longer exist, changed group or type, or
    /// fall out of their limits are skipped (their defaults stay): a stored set from an
    /// older firmware never brings an invalid value in.
    pub fn deserialize(&mut self, group: Storage, data: &[u8]) {
        let mut i = 0;
        while i + 4 <= data.len() {
            let index = u16::from_le_bytes([data[i], data[i + 1]]);
            let sub = data[i + 2];
            let len = data[i + 3] as usize;
            if i + 4 + len > data.len() {
                break;
            }
            let bytes = &data[i + 4..i + 4 + len];
            i += 4 + len;
            let Ok(e) = myohand_od::entry(index, sub) else { continue };
            if e.sub.storage != group {
                continue;
            }
            match e.sub.data_type.size_bytes() {
                Some(n) if n == len => {
                    let mut b = [0u8; 4];
                    b[..n].copy_from_slice(bytes);
                    let raw = u32::from_le_bytes(b);
                    // A value outside today's limits (stored by a firmware with other ones) is
                    // brought to the nearest limit, not replaced by the default: a patient's
                    // 3 N maximum becomes the lowest allowed, never the factory 40 N.
                    let (min, max) = e.limits();
                    let v = e.sub.data_type.from_raw_u32(raw).clamp(min, max);
                    self.raw[e.ordinal] = v as u32;
                }
                None if index == LABEL_INDEX => self.set_label(bytes),
                _ => {}
            }
        }
    }
}

/// The entry at a slot (for iteration by ordinal).
pub fn entry(ordinal: usize) -> Option<EntryRef> {
    entry_at(ordinal)
}
