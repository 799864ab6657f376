//! The predefined connection set (CiA 301 7.3.5, table 42): the identifiers of each service
//! for a node id 1..=127.

/// NMT node control (from the master).
pub const NMT: u16 = 0x000;
/// SYNC.
pub const SYNC: u16 = 0x080;
/// EMCY base: 0x080 + node.
pub const EMCY: u16 = 0x080;
/// SDO server to client base: 0x580 + node.
pub const SDO_TX: u16 = 0x580;
/// SDO client to server base: 0x600 + node.
pub const SDO_RX: u16 = 0x600;
/// Error control (heartbeat, boot-up) base: 0x700 + node.
pub const ERROR_CONTROL: u16 = 0x700;
/// LSS master to slave (CiA 305).
pub const LSS_MASTER: u16 = 0x7E5;
/// LSS slave to master (CiA 305).
pub const LSS_SLAVE: u16 = 0x7E4;

/// A node's EMCY identifier.
pub const fn emcy(node: u8) -> u16 {
    EMCY + node as u16
}
/// A node's SDO request identifier (client to server).
pub const fn sdo_rx(node: u8) -> u16 {
    SDO_RX + node as u16
}
/// A node's SDO response identifier (server to client).
pub const fn sdo_tx(node: u8) -> u16 {
    SDO_TX + node as u16
}
/// A node's error-control identifier.
pub const fn error_control(node: u8) -> u16 {
    ERROR_CONTROL + node as u16
}

/// The node of a service's identifier in the range `base + 1 ..= base + 127`.
const fn node_in(id: u16, base: u16) -> Option<u8> {
    if id > base && id <= base + 0x7F {
        Some((id - base) as u8)
    } else {
        None
    }
}

/// The node whose SDO response this identifier is.
pub const fn sdo_tx_node(id: u16) -> Option<u8> {
    node_in(id, SDO_TX)
}
/// The node whose SDO request this identifier is.
pub const fn sdo_rx_node(id: u16) -> Option<u8> {
    node_in(id, SDO_RX)
}
/// The node whose error-control frame this identifier is.
pub const fn error_control_node(id: u16) -> Option<u8> {
    node_in(id, ERROR_CONTROL)
}
/// The node whose EMCY this identifier is.
pub const fn emcy_node(id: u16) -> Option<u8> {
    node_in(id, EMCY)
}

/// What an identifier is in the predefined connection set. PDOs (and anything a node was
/// configured to use elsewhere) are [`Cob::Other`]: their identifiers are the dictionary's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cob {
    Nmt,
    Sync,
    Emcy(u8),
    SdoTx(u8),
    SdoRx(u8),
    ErrorControl(u8),
    LssMaster,
    LssSlave,
    Other(u16),
}

/// The service of an identifier by the predefined connection set.
pub const fn classify(id: u16) -> Cob {
    if id == NMT {
        return Cob::Nmt;
    }
    if id == SYNC {
        return Cob::Sync;
    }
    if id == LSS_MASTER {
        return Cob::LssMaster;
    }
    if id == LSS_SLAVE {
        return Cob::LssSlave;
    }
    if let Some(n) = emcy_node(id) {
        return Cob::Emcy(n);
    }
    if let Some(n) = sdo_tx_node(id) {
        return Cob::SdoTx(n);
    }
    if let Some(n) = sdo_rx_node(id) {
        return Cob::SdoRx(n);
    }
    if let Some(n) = error_control_node(id) {
        return Cob::ErrorControl(n);
    }
    Cob::Other(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifiers_classify_by_table_42() {
        assert_eq!(classify(0x000), Cob::Nmt);
        assert_eq!(classify(0x080), Cob::Sync);
        assert_eq!(classify(0x0FF), Cob::Emcy(127));
        assert_eq!(classify(0x190), Cob::Other(0x190), "TPDO1 of node 16: the dictionary's");
        assert_eq!(classify(0x590), Cob::SdoTx(16));
        assert_eq!(classify(0x610), Cob::SdoRx(16));
        assert_eq!(classify(0x710), Cob::ErrorControl(16));
        assert_eq!((classify(0x7E5), classify(0x7E4)), (Cob::LssMaster, Cob::LssSlave));
        assert_eq!(classify(0x700), Cob::Other(0x700));
    }

    #[test]
    fn each_service_of_node_5_has_the_identifier_of_table_42() {
        assert_eq!((emcy(5), sdo_tx(5), sdo_rx(5), error_control(5)), (0x085, 0x585, 0x605, 0x705));
        assert_eq!(
            (emcy_node(0x085), sdo_tx_node(0x585), sdo_rx_node(0x605), error_control_node(0x705)),
            (Some(5), Some(5), Some(5), Some(5))
        );
    }

    #[test]
    fn the_bases_and_what_lies_past_node_127_belong_to_no_node() {
        assert_eq!(emcy_node(SYNC), None, "0x080 is SYNC");
        assert_eq!(sdo_tx_node(0x580), None);
        assert_eq!(sdo_tx_node(0x600), None, "0x600 is past 0x580 + 127");
        assert_eq!(error_control_node(0x77F), Some(127));
        assert_eq!(error_control_node(0x780), None);
        assert_eq!(sdo_rx_node(0x67F), Some(127));
    }
}
