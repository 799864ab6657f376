//! CAN frames as the node sees them: 11-bit data frames of 0-8 bytes. Parsed once here from
//! any `embedded-can` frame; extended and remote frames are not CANopen traffic for us.

use embedded_can::{Id, StandardId};

/// A classic CAN data frame with a standard identifier.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A frame, or `None` for an identifier above 0x7FF or more than 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<CanFrame> {
        if id > 0x7FF || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(CanFrame { id, len: data.len() as u8, data: d })
    }

    /// An 8-byte frame (SDO, most PDOs).
    pub fn full(id: u16, data: [u8; 8]) -> CanFrame {
        CanFrame { id: id & 0x7FF, len: 8, data }
    }

    /// A frame of `N` bytes (`N` at most 8, checked when built).
    pub const fn full_len<const N: usize>(id: u16, data: [u8; N]) -> CanFrame {
        const { assert!(N <= 8) };
        let mut d = [0u8; 8];
        let mut i = 0;
        while i < N {
            d[i] = data[i];
            i += 1;
        }
        CanFrame { id: id & 0x7FF, len: N as u8, data: d }
    }

    pub fn id(&self) -> u16 {
        self.id
    }
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
    pub fn len(&self) -> usize {
        self.len as usize
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// From any `embedded-can` frame; `None` for extended-id and remote frames.
    pub fn from_frame<F: embedded_can::Frame>(f: &F) -> Option<CanFrame> {
        if f.is_remote_frame() {
            return None;
        }
        match f.id() {
            Id::Standard(s) => CanFrame::new(s.as_raw(), f.data()),
            Id::Extended(_) => None,
        }
    }

    /// Into any `embedded-can` frame type.
    pub fn to_frame<F: embedded_can::Frame>(&self) -> Option<F> {
        F::new(StandardId::new(self.id)?, self.data())
    }
}
