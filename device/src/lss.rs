//! LSS slave (CiA 305): node id and bit timing over the bus, around `canopen-rs`'s
//! [`LssSlave`] (switch, selective switch, Fastscan, configure node id, inquiries), with the
//! services it lacks (configure and activate bit timing) and the rules it leaves to the
//! application:
//!
//! - every configuration service (configure node id, configure bit timing, activate bit
//!   timing, store configuration) acts only in the LSS configuration state, as CiA 305 says;
//!   elsewhere it is ignored, so one stray frame can neither change nor silence the node;
//! - an activated bit timing is consumed: it is pending no more;
//! - storing the configuration needs the access key (entered by SDO before the master
//!   switches the node to configuration), as 0x1010 does: an unconfigured node (id 0xFF, no
//!   SDO server, never operated for a patient) is the one exception, or it could never be
//!   given its first id.
//!
//! Sans-I/O, as the other services: [`Lss::handle`] takes a master frame and returns what
//! the node must do.

use canopen_rs::lss::{LssSlave, LssState};
pub use myohand_wire::lss::LssAddress;
use myohand_wire::lss::{cs, LssAnswer, LssRequest};

/// Node id of a hand that has none yet (configured by LSS).
pub const UNCONFIGURED: u8 = 0xFF;
/// LSS master to slave, slave to master.
pub const MASTER_COB: u16 = myohand_wire::cob::LSS_MASTER;
pub const SLAVE_COB: u16 = myohand_wire::cob::LSS_SLAVE;

/// CiA 305 standard bit timing table (index -> kbit/s); index 5 is reserved.
pub const BIT_RATES: [Option<u16>; 9] =
    [Some(1000), Some(800), Some(500), Some(250), Some(125), None, Some(50), Some(20), Some(10)];

/// Store configuration's specific error (under CiA 305's 255): the access key was not
/// entered.
const STORE_LOCKED: u8 = 1;
/// Store configuration's error: storage media access error.
const STORE_FAILED: u8 = 2;

/// What the node does about one LSS frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Actions {
    /// Answer on [`SLAVE_COB`].
    pub respond: Option<[u8; 8]>,
    /// Store the node id and bit rate index (LSS group of the parameter store); the node
    /// answers the store request with [`Lss::stored`] once it knows the outcome.
    pub store: Option<(u8, u8)>,
    /// Switch the controller to this bit rate after `delay_ms` (CiA 305: silent for one
    /// delay, switch, silent for another).
    pub activate: Option<(u16, u16)>,
    /// An unconfigured node got an id and was sent back to waiting: it boots with it.
    pub boot: bool,
}

/// The LSS service's state.
#[derive(Debug)]
pub struct Lss {
    slave: LssSlave,
    /// The bit rate in force (kbit/s) and the table index configured, not yet activated.
    bit_rate_kbit: u16,
    pending_bit_rate: Option<u8>,
}

impl Lss {
    pub fn new(address: LssAddress, node_id: u8, bit_rate_kbit: u16) -> Lss {
        Lss { slave: LssSlave::new(address.into(), node_id), bit_rate_kbit, pending_bit_rate: None }
    }

    /// The same service with a new identity (the serial number is set at production).
    pub fn readdress(&mut self, address: LssAddress) {
        self.slave = LssSlave::new(address.into(), self.slave.node_id());
    }

    pub fn bit_rate_kbit(&self) -> u16 {
        self.bit_rate_kbit
    }

    pub fn configuring(&self) -> bool {
        self.slave.state() == LssState::Configuration
    }

    /// The id the master configured (applied at the next reset).
    pub fn pending_node_id(&self) -> u8 {
        self.slave.pending_node_id()
    }

    /// Makes the configured id the active one (the reset that follows a configuration).
    pub fn adopt_pending(&mut self) {
        self.slave.adopt_pending();
    }

    /// The answer to a store request, once the store's outcome is known.
    pub fn stored(ok: bool) -> [u8; 8] {
        let answer = if ok {
            LssAnswer::ok(cs::STORE_CONFIGURATION)
        } else {
            LssAnswer::error(cs::STORE_CONFIGURATION, STORE_FAILED)
        };
        answer.encode()
    }

    /// One frame from the LSS master. `node_id` is the node's active id, `unlocked` whether
    /// the access key is entered.
    pub fn handle(&mut self, data: &[u8], node_id: u8, unlocked: bool) -> Actions {
        let mut out = Actions::default();
        let Some(req) = LssRequest::decode(data) else { return out };
        let configuring = self.configuring();
        match req {
            // Configure bit timing (canopen-rs has none): table 0 is CiA 305's standard one.
            LssRequest::ConfigureBitTiming { table, index } if configuring => {
                let ok = table == 0 && BIT_RATES.get(index as usize).copied().flatten().is_some();
                if ok {
                    self.pending_bit_rate = Some(index);
                }
                let c = cs::CONFIGURE_BIT_TIMING;
                out.respond = Some(if ok { LssAnswer::ok(c) } else { LssAnswer::error(c, 1) }.encode());
            }
            // Activate bit timing: no answer; consumed.
            LssRequest::ActivateBitTiming { delay_ms } if configuring => {
                if let Some(kbit) = self.pending_bit_rate.take().and_then(|i| BIT_RATES[i as usize]) {
                    self.bit_rate_kbit = kbit;
                    out.activate = Some((kbit, delay_ms));
                }
            }
            LssRequest::StoreConfiguration if configuring => {
                if unlocked || node_id == UNCONFIGURED {
                    let rate = self.pending_bit_rate.unwrap_or_else(|| {
                        BIT_RATES.iter().position(|r| *r == Some(self.bit_rate_kbit)).unwrap_or(0) as u8
                    });
                    out.store = Some((self.slave.pending_node_id(), rate));
                } else {
                    out.respond = Some(LssAnswer::specific(cs::STORE_CONFIGURATION, STORE_LOCKED).encode());
                }
            }
            LssRequest::ConfigureBitTiming { .. }
            | LssRequest::ActivateBitTiming { .. }
            | LssRequest::StoreConfiguration => {}
            other => {
                let before = self.slave.pending_node_id();
                out.respond = self.slave.handle(&other.encode());
                // Back to waiting with a new id: an unconfigured node starts (CiA 305 8.3.2).
                let to_waiting = other == LssRequest::SwitchGlobal { configuration: false };
                out.boot = to_waiting && node_id == UNCONFIGURED && before != UNCONFIGURED;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ADDRESS: LssAddress = LssAddress { vendor_id: 1, product_code: 2, revision: 3, serial: 4 };

    fn frame(cs: u8, b1: u8, b2: u8) -> [u8; 8] {
        [cs, b1, b2, 0, 0, 0, 0, 0]
    }

    #[test]
    fn configuration_services_are_ignored_outside_the_configuration_state() {
        let mut l = Lss::new(ADDRESS, 16, 1000);
        for req in [frame(0x13, 0, 3), frame(0x15, 100, 0), frame(0x17, 0, 0), frame(0x11, 20, 0)] {
            assert_eq!(l.handle(&req, 16, true), Actions::default(), "{req:02X?}");
        }
        assert_eq!(l.bit_rate_kbit(), 1000);
        assert_eq!(l.pending_node_id(), 16);
    }

    #[test]
    fn an_activated_bit_timing_is_consumed() {
        let mut l = Lss::new(ADDRESS, 16, 1000);
        l.handle(&frame(0x04, 1, 0), 16, true);
        assert_eq!(l.handle(&frame(0x13, 0, 3), 16, true).respond, Some(frame(0x13, 0, 0)));
        assert_eq!(l.handle(&frame(0x15, 50, 0), 16, true).activate, Some((250, 50)));
        assert_eq!(l.handle(&frame(0x15, 50, 0), 16, true).activate, None, "a second activation has nothing to do");
    }

    #[test]
    fn storing_needs_the_key_unless_the_node_is_unconfigured() {
        let mut l = Lss::new(ADDRESS, 16, 1000);
        l.handle(&frame(0x04, 1, 0), 16, false);
        let a = l.handle(&frame(0x17, 0, 0), 16, false);
        assert_eq!((a.store, a.respond), (None, Some(frame(0x17, 255, 1))));
        assert_eq!(l.handle(&frame(0x17, 0, 0), 16, true).store, Some((16, 0)));
        let mut fresh = Lss::new(ADDRESS, UNCONFIGURED, 1000);
        fresh.handle(&frame(0x04, 1, 0), UNCONFIGURED, false);
        fresh.handle(&frame(0x11, 20, 0), UNCONFIGURED, false);
        assert_eq!(fresh.handle(&frame(0x17, 0, 0), UNCONFIGURED, false).store, Some((20, 0)));
    }
}
