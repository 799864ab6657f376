//! The emergency message (CiA 301 7.2.7.3.1): error code, error register, five bytes of the
//! manufacturer's, on 0x080 + node. Code 0 is the error reset ("no error").

/// The communication error codes a CANopen node raises (CiA 301 table 21).
pub mod code {
    /// Heartbeat of a watched node (the master) lost.
    pub const HEARTBEAT: u16 = 0x8130;
    /// RPDO not processed: too short.
    pub const PDO_LENGTH: u16 = 0x8210;
    /// RPDO longer than its mapping.
    pub const PDO_LENGTH_EXCEEDED: u16 = 0x8220;
    /// RPDO timeout.
    pub const RPDO_TIMEOUT: u16 = 0x8250;
    /// Recovered from bus-off / CAN overrun.
    pub const CAN_OVERRUN: u16 = 0x8110;
}

/// An emergency message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emergency {
    pub code: u16,
    /// The error register (0x1001) when it was sent.
    pub register: u8,
    pub info: [u8; 5],
}

impl Emergency {
    pub const fn new(code: u16, register: u8, info: [u8; 5]) -> Emergency {
        Emergency { code, register, info }
    }
    /// The error reset: every error gone.
    pub const fn reset(register: u8) -> Emergency {
        Emergency { code: 0, register, info: [0; 5] }
    }
    pub const fn is_reset(&self) -> bool {
        self.code == 0
    }
    pub fn encode(&self) -> [u8; 8] {
        let c = self.code.to_le_bytes();
        let i = self.info;
        [c[0], c[1], self.register, i[0], i[1], i[2], i[3], i[4]]
    }
    /// An EMCY's data: exactly 8 bytes, else none.
    pub fn decode(data: &[u8]) -> Option<Emergency> {
        let d: &[u8; 8] = data.try_into().ok()?;
        Some(Emergency { code: u16::from_le_bytes([d[0], d[1]]), register: d[2], info: [d[3], d[4], d[5], d[6], d[7]] })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stall_emcy_is_code_le_register_then_info() {
        let e = Emergency::new(0x7121, 0x81, [1, 2, 3, 4, 5]);
        assert_eq!(e.encode(), [0x21, 0x71, 0x81, 1, 2, 3, 4, 5]);
        assert_eq!(Emergency::decode(&e.encode()), Some(e));
        assert_eq!(Emergency::decode(&[0x21, 0x71, 0x81]), None);
        assert!(Emergency::reset(0).is_reset());
        assert_eq!(Emergency::reset(0).encode(), [0; 8]);
    }
}
