//! LSS (CiA 305) frames on 0x7E5 (master) and 0x7E4 (slave): the identity an LSS address
//! names, and the configuration services' requests and answers that a slave handles itself
//! (switch state global, configure and activate bit timing, store configuration). The
//! selection, Fastscan and inquiry services are `canopen-rs`'s, behind the device and
//! master crates.

/// A node's LSS address: its 0x1018 identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LssAddress {
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
}

impl From<LssAddress> for canopen_rs::lss::LssAddress {
    fn from(a: LssAddress) -> Self {
        canopen_rs::lss::LssAddress {
            vendor_id: a.vendor_id,
            product_code: a.product_code,
            revision_number: a.revision,
            serial_number: a.serial,
        }
    }
}

impl From<canopen_rs::lss::LssAddress> for LssAddress {
    fn from(a: canopen_rs::lss::LssAddress) -> Self {
        LssAddress {
            vendor_id: a.vendor_id,
            product_code: a.product_code,
            revision: a.revision_number,
            serial: a.serial_number,
        }
    }
}

/// Command specifiers (CiA 305 table 7).
pub mod cs {
    pub const SWITCH_GLOBAL: u8 = 0x04;
    pub const CONFIGURE_NODE_ID: u8 = 0x11;
    pub const CONFIGURE_BIT_TIMING: u8 = 0x13;
    pub const ACTIVATE_BIT_TIMING: u8 = 0x15;
    pub const STORE_CONFIGURATION: u8 = 0x17;
    pub const INQUIRE_NODE_ID: u8 = 0x5E;
}

/// The configuration requests a slave handles itself; every other LSS frame is
/// [`LssRequest::Other`], for `canopen-rs`'s slave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LssRequest {
    /// Switch every slave to waiting (`false`) or configuration (`true`).
    SwitchGlobal {
        configuration: bool,
    },
    /// Bit timing `index` of table `table` (0: CiA 305's standard table).
    ConfigureBitTiming {
        table: u8,
        index: u8,
    },
    /// Switch to the configured bit timing after `delay_ms`, silent for a delay each side.
    ActivateBitTiming {
        delay_ms: u16,
    },
    StoreConfiguration,
    /// The node id to take at the next reset (1..=127, or 0xFF: none).
    ConfigureNodeId {
        node: u8,
    },
    InquireNodeId,
    Other([u8; 8]),
}

impl LssRequest {
    /// An LSS master frame: exactly 8 bytes, else none.
    pub fn decode(data: &[u8]) -> Option<LssRequest> {
        let f: [u8; 8] = data.try_into().ok()?;
        Some(match f[0] {
            cs::SWITCH_GLOBAL if f[1] <= 1 => LssRequest::SwitchGlobal { configuration: f[1] == 1 },
            cs::CONFIGURE_BIT_TIMING => LssRequest::ConfigureBitTiming { table: f[1], index: f[2] },
            cs::ACTIVATE_BIT_TIMING => LssRequest::ActivateBitTiming { delay_ms: u16::from_le_bytes([f[1], f[2]]) },
            cs::STORE_CONFIGURATION => LssRequest::StoreConfiguration,
            cs::CONFIGURE_NODE_ID => LssRequest::ConfigureNodeId { node: f[1] },
            cs::INQUIRE_NODE_ID => LssRequest::InquireNodeId,
            _ => LssRequest::Other(f),
        })
    }

    pub fn encode(&self) -> [u8; 8] {
        match *self {
            LssRequest::SwitchGlobal { configuration } => {
                [cs::SWITCH_GLOBAL, u8::from(configuration), 0, 0, 0, 0, 0, 0]
            }
            LssRequest::ConfigureBitTiming { table, index } => [cs::CONFIGURE_BIT_TIMING, table, index, 0, 0, 0, 0, 0],
            LssRequest::ActivateBitTiming { delay_ms } => {
                let d = delay_ms.to_le_bytes();
                [cs::ACTIVATE_BIT_TIMING, d[0], d[1], 0, 0, 0, 0, 0]
            }
            LssRequest::StoreConfiguration => [cs::STORE_CONFIGURATION, 0, 0, 0, 0, 0, 0, 0],
            LssRequest::ConfigureNodeId { node } => [cs::CONFIGURE_NODE_ID, node, 0, 0, 0, 0, 0, 0],
            LssRequest::InquireNodeId => [cs::INQUIRE_NODE_ID, 0, 0, 0, 0, 0, 0, 0],
            LssRequest::Other(f) => f,
        }
    }
}

/// A configuration service's answer: its command specifier, an error code (0: done) and,
/// for error 255, the implementation's own error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LssAnswer {
    pub cs: u8,
    pub error: u8,
    pub specific: u8,
}

impl LssAnswer {
    pub const fn ok(cs: u8) -> LssAnswer {
        LssAnswer { cs, error: 0, specific: 0 }
    }
    pub const fn error(cs: u8, error: u8) -> LssAnswer {
        LssAnswer { cs, error, specific: 0 }
    }
    /// CiA 305's "implementation-specific error" (255) with this one.
    pub const fn specific(cs: u8, specific: u8) -> LssAnswer {
        LssAnswer { cs, error: 255, specific }
    }
    pub fn encode(&self) -> [u8; 8] {
        [self.cs, self.error, self.specific, 0, 0, 0, 0, 0]
    }
    pub fn decode(data: &[u8]) -> Option<LssAnswer> {
        let f: [u8; 8] = data.try_into().ok()?;
        Some(LssAnswer { cs: f[0], error: f[1], specific: f[2] })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configuration_requests_are_the_bytes_of_cia_305() {
        assert_eq!(
            LssRequest::decode(&[0x04, 1, 0, 0, 0, 0, 0, 0]),
            Some(LssRequest::SwitchGlobal { configuration: true })
        );
        assert_eq!(
            LssRequest::decode(&[0x13, 0, 3, 0, 0, 0, 0, 0]),
            Some(LssRequest::ConfigureBitTiming { table: 0, index: 3 })
        );
        assert_eq!(
            LssRequest::decode(&[0x15, 0xF4, 0x01, 0, 0, 0, 0, 0]),
            Some(LssRequest::ActivateBitTiming { delay_ms: 500 })
        );
        assert_eq!(LssRequest::decode(&[0x17, 0, 0, 0, 0, 0, 0, 0]), Some(LssRequest::StoreConfiguration));
        let select = [0x40, 1, 0, 0, 0, 0, 0, 0];
        assert_eq!(LssRequest::decode(&select), Some(LssRequest::Other(select)));
        assert_eq!(
            LssRequest::decode(&[0x04, 2, 0, 0, 0, 0, 0, 0]).map(|r| r.encode()[1]),
            Some(2),
            "mode 2 is no switch: passed on"
        );
        assert_eq!(LssRequest::decode(&[0x04, 1]), None);
        assert_eq!(LssRequest::ConfigureNodeId { node: 20 }.encode(), [0x11, 20, 0, 0, 0, 0, 0, 0]);
        assert_eq!(LssRequest::InquireNodeId.encode(), [0x5E, 0, 0, 0, 0, 0, 0, 0]);
        for r in [LssRequest::SwitchGlobal { configuration: false }, LssRequest::ActivateBitTiming { delay_ms: 50 }] {
            assert_eq!(LssRequest::decode(&r.encode()), Some(r));
        }
    }

    #[test]
    fn answers_carry_the_error_and_the_specific_error() {
        assert_eq!(LssAnswer::specific(cs::STORE_CONFIGURATION, 1).encode(), [0x17, 255, 1, 0, 0, 0, 0, 0]);
        assert_eq!(LssAnswer::error(cs::CONFIGURE_BIT_TIMING, 1).encode(), [0x13, 1, 0, 0, 0, 0, 0, 0]);
        assert_eq!(LssAnswer::decode(&LssAnswer::ok(0x17).encode()), Some(LssAnswer::ok(0x17)));
    }
}
