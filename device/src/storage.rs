//! Non-volatile parameter storage for 0x1010/0x1011, power-loss safe.
//!
//! Each group (communication, application, persistent, LSS) has two banks. A record is
//! `magic, sequence, length, payload, CRC-32`; a save writes the bank *not* holding the
//! newest record, with the next sequence number. A power cut at any byte of that write
//! leaves a record whose CRC fails, so the load takes the other bank: the last good set.
//! "Restore defaults" is an empty record, so the defaults win at the next reset.

/// Bytes per bank. A group's payload (index, sub, length, value per entry) fits with room.
pub const BANK_SIZE: usize = 1024;
/// Groups kept in storage.
pub const GROUPS: usize = 4;
/// Total size a device must offer.
pub const NVM_SIZE: usize = GROUPS * 2 * BANK_SIZE;

const MAGIC: u32 = 0x4D59_4F48;
const HEADER: usize = 10;

/// A storage group.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Group {
    Communication = 0,
    Application = 1,
    Persistent = 2,
    Lss = 3,
}

/// Why storage failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NvmError {
    /// The device refused or lost a write (power cut, worn cell, out of range).
    Write,
    /// The record does not fit in a bank.
    TooLarge,
}

/// Byte-addressed non-volatile memory.
pub trait NvmDevice {
    fn read(&mut self, offset: usize, buf: &mut [u8]);
    /// Writes `data` at `offset`; may fail part-way (a power cut), returning an error.
    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError>;
}

/// RAM-backed storage, for tests: can simulate a power cut after a number of bytes.
#[derive(Clone, Debug)]
pub struct RamNvm {
    pub bytes: [u8; NVM_SIZE],
    /// Bytes that may still be written before the "power" fails (`None`: never).
    pub cut_after: Option<usize>,
    /// Bytes written so far (wear accounting).
    pub written: usize,
}

impl Default for RamNvm {
    fn default() -> Self {
        RamNvm { bytes: [0xFF; NVM_SIZE], cut_after: None, written: 0 }
    }
}

impl NvmDevice for RamNvm {
    fn read(&mut self, offset: usize, buf: &mut [u8]) {
        let end = (offset + buf.len()).min(NVM_SIZE);
        let n = end.saturating_sub(offset);
        buf[..n].copy_from_slice(&self.bytes[offset..end]);
        buf[n..].fill(0xFF);
    }
    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset + data.len() > NVM_SIZE {
            return Err(NvmError::Write);
        }
        for (i, &b) in data.iter().enumerate() {
            if let Some(left) = self.cut_after.as_mut() {
                if *left == 0 {
                    return Err(NvmError::Write);
                }
                *left -= 1;
            }
            self.bytes[offset + i] = b;
            self.written += 1;
        }
        Ok(())
    }
}

/// CRC-32 (IEEE 802.3, reflected), bitwise: small code, records are short.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// Two-bank records on an [`NvmDevice`].
#[derive(Clone, Debug)]
pub struct ParamStore<D> {
    pub device: D,
}

impl<D: NvmDevice> ParamStore<D> {
    pub fn new(device: D) -> Self {
        ParamStore { device }
    }

    fn offset(group: Group, bank: usize) -> usize {
        (group as usize * 2 + bank) * BANK_SIZE
    }

    /// (sequence, payload length) of a bank's record if its CRC holds.
    fn check(&mut self, group: Group, bank: usize, buf: &mut [u8; BANK_SIZE]) -> Option<(u32, usize)> {
        self.device.read(Self::offset(group, bank), buf);
        let magic = u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]);
        let seq = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]);
        let len = u16::from_le_bytes([buf[8], buf[9]]) as usize;
        if magic != MAGIC || HEADER + len + 4 > BANK_SIZE {
            return None;
        }
        let crc = u32::from_le_bytes(buf[HEADER + len..HEADER + len + 4].try_into().ok()?);
        (crc32(&buf[..HEADER + len]) == crc).then_some((seq, len))
    }

    /// The newest valid record: (bank, sequence, length).
    fn newest(&mut self, group: Group) -> Option<(usize, u32, usize)> {
        let mut buf = [0u8; BANK_SIZE];
        let a = self.check(group, 0, &mut buf).map(|(s, l)| (0, s, l));
        let b = self.check(group, 1, &mut buf).map(|(s, l)| (1, s, l));
        match (a, b) {
            (Some(x), Some(y)) => Some(if y.1.wrapping_sub(x.1) as i32 > 0 { y } else { x }),
            (x, y) => x.or(y),
        }
    }

    /// Reads the newest record's payload into `out`; returns its length, `None` if the
    /// group was never stored (or both banks are corrupt).
    pub fn load(&mut self, group: Group, out: &mut [u8; BANK_SIZE]) -> Option<usize> {
        let (bank, _, len) = self.newest(group)?;
        let mut buf = [0u8; BANK_SIZE];
        self.check(group, bank, &mut buf)?;
        out[..len].copy_from_slice(&buf[HEADER..HEADER + len]);
        Some(len)
    }

    /// Saves a payload as the group's newest record.
    pub fn save(&mut self, group: Group, payload: &[u8]) -> Result<(), NvmError> {
        if HEADER + payload.len() + 4 > BANK_SIZE {
            return Err(NvmError::TooLarge);
        }
        let (bank, seq) = match self.newest(group) {
            Some((b, s, _)) => (1 - b, s.wrapping_add(1)),
            None => (0, 1),
        };
        let mut rec = [0u8; BANK_SIZE];
        rec[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        rec[4..8].copy_from_slice(&seq.to_le_bytes());
        rec[8..10].copy_from_slice(&(payload.len() as u16).to_le_bytes());
        rec[HEADER..HEADER + payload.len()].copy_from_slice(payload);
        let end = HEADER + payload.len();
        let crc = crc32(&rec[..end]);
        rec[end..end + 4].copy_from_slice(&crc.to_le_bytes());
        self.device.write(Self::offset(group, bank), &rec[..end + 4])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_saved_record_loads_back() {
        let mut s = ParamStore::new(RamNvm::default());
        let mut out = [0u8; BANK_SIZE];
        assert_eq!(s.load(Group::Application, &mut out), None);
        s.save(Group::Application, b"hello").unwrap();
        assert_eq!(s.load(Group::Application, &mut out), Some(5));
        assert_eq!(&out[..5], b"hello");
        s.save(Group::Application, b"world!").unwrap();
        assert_eq!(s.load(Group::Application, &mut out), Some(6));
        assert_eq!(&out[..6], b"world!");
        assert_eq!(s.load(Group::Communication, &mut out), None, "groups are independent");
    }

    proptest! {
        /// A power cut at any byte of a save leaves the previous record, or the new one
        /// when the cut came after its last byte: never garbage, never nothing.
        #[test]
        fn a_power_cut_at_any_byte_leaves_the_last_good_record(cut in 0usize..60, saves in 1usize..4) {
            let mut s = ParamStore::new(RamNvm::default());
            for i in 0..saves {
                s.save(Group::Application, &[i as u8; 20]).unwrap();
            }
            s.device.cut_after = Some(cut);
            let new = [0xABu8; 30];
            let ok = s.save(Group::Application, &new).is_ok();
            s.device.cut_after = None;
            let mut out = [0u8; BANK_SIZE];
            let n = s.load(Group::Application, &mut out).unwrap();
            if ok {
                prop_assert_eq!(&out[..n], &new[..]);
            } else {
                prop_assert_eq!(&out[..n], &[(saves - 1) as u8; 20][..]);
            }
        }
    }
}
