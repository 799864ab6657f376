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
        let node = myohand_wire::cob::emcy_node(id)?;
        let e = myohand_wire::emcy::Emergency::decode(data)?;
        Some(Emcy { node, code: e.code, register: e.register, info: e.info })
    }

    /// The error in words.
    pub fn meaning(&self) -> &'static str {
        use myohand_od::emcy_code as h;
        use myohand_wire::emcy::code as c;
        match self.code {
            0x0000 => "error reset: no error active",
            c::HEARTBEAT => "heartbeat of a watched node lost",
            c::PDO_LENGTH => "PDO not processed: too short",
            c::PDO_LENGTH_EXCEEDED => "PDO longer than its mapping",
            c::RPDO_TIMEOUT => "RPDO timeout",
            h::STALL => "motor blocked (stall)",
            h::TEMPERATURE => "motor too hot",
            h::UNDERVOLTAGE => "battery undervoltage",
            h::SENSOR => "finger position sensor fault",
            h::COMMAND_TIMEOUT => "no command within the command timeout",
            h::THUMB_INVALID => "closing refused: thumb between its positions",
            h::THUMB_SNAPPED => "thumb left the lateral position while gripping",
            h::ACCESS_THROTTLED => "wrong access keys in a row: each try now waits longer",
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
