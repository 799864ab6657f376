//! EMCY messages decoded for people: the error code's class, the register bits, the hand's
//! own codes.

/// A received EMCY.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emcy {
    pub node: u8,
    pub code: u16,
    pub register: u8,
    pub info: [u8; 5],
}

impl Emcy {
    /// From a frame on 0x080 + node; `None` if it is not an EMCY (wrong id or length).
    pub fn decode(id: u16, data: &[u8]) -> Option<Emcy> {
        if !(0x081..=0x0FF).contains(&id) || data.len() != 8 {
            return None;
        }
        let mut info = [0; 5];
        info.copy_from_slice(&data[3..8]);
        Some(Emcy { node: (id - 0x80) as u8, code: u16::from_le_bytes([data[0], data[1]]), register: data[2], info })
    }

    /// The error in words.
    pub fn meaning(&self) -> &'static str {
        use myohand_device::hand::emcy_code as h;
        match self.code {
            0x0000 => "error reset: no error active",
            0x8130 => "heartbeat of a watched node lost",
            0x8210 => "PDO not processed: too short",
            0x8220 => "PDO longer than its mapping",
            0x8250 => "RPDO timeout",
            h::STALL => "motor blocked (stall)",
            h::TEMPERATURE => "motor too hot",
            h::UNDERVOLTAGE => "battery undervoltage",
            h::SENSOR => "finger position sensor fault",
            h::COMMAND_TIMEOUT => "no command within the command timeout",
            h::THUMB_INVALID => "closing refused: thumb between its positions",
            h::THUMB_SNAPPED => "thumb left the lateral position while gripping",
            h::TRIP_TEST => "over-current trip failed its test: closing refused until a reset",
            c => match c >> 12 {
                0x1 => "generic error",
                0x2 => "current",
                0x3 => "voltage",
                0x4 => "temperature",
                0x5 => "device hardware",
                0x6 => "device software",
                0x7 => "additional modules",
                0x8 => "monitoring / communication",
                0x9 => "external error",
                0xF => "device-specific",
                _ => "unknown error class",
            },
        }
    }
}
