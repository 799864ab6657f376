//! NMT (CiA 301 7.2.8): the node-control command frame on 0x000, the states, and the
//! error-control frame (heartbeat and boot-up) on 0x700 + node.

use crate::cob;
use crate::frame::CanFrame;

/// A node's NMT state, as its heartbeat reports it (7.2.8.3.2.1, table 41).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// Boot-up (the one boot-up frame says 0).
    Initialising = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7F,
}

impl NmtState {
    /// The state of a heartbeat's byte (its toggle bit 7 ignored); `None` for other values.
    pub const fn from_wire(byte: u8) -> Option<NmtState> {
        match byte & 0x7F {
            0x00 => Some(NmtState::Initialising),
            0x04 => Some(NmtState::Stopped),
            0x05 => Some(NmtState::Operational),
            0x7F => Some(NmtState::PreOperational),
            _ => None,
        }
    }
    pub const fn to_wire(self) -> u8 {
        self as u8
    }
}

/// An NMT node-control command (7.2.8.3.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    StartRemoteNode = 0x01,
    StopRemoteNode = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// The command of a command specifier; `None` for other values.
    pub const fn from_byte(cs: u8) -> Option<NmtCommand> {
        match cs {
            0x01 => Some(NmtCommand::StartRemoteNode),
            0x02 => Some(NmtCommand::StopRemoteNode),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }
}

/// An NMT frame: a command for one node, or for all (`target` 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NmtFrame {
    pub command: NmtCommand,
    pub target: u8,
}

impl NmtFrame {
    pub const fn new(command: NmtCommand, target: u8) -> NmtFrame {
        NmtFrame { command, target }
    }
    pub fn to_frame(&self) -> CanFrame {
        CanFrame::full_len(cob::NMT, [self.command as u8, self.target])
    }
    /// The command in an NMT frame's data: exactly two bytes with a known specifier, else
    /// none (a node ignores what is not a command).
    pub fn decode(data: &[u8]) -> Option<NmtFrame> {
        let [cs, target] = data else { return None };
        Some(NmtFrame { command: NmtCommand::from_byte(*cs)?, target: *target })
    }
    /// Is `node` addressed (itself, or every node)?
    pub const fn addresses(&self, node: u8) -> bool {
        self.target == 0 || self.target == node
    }
}

/// An error-control frame: a node's heartbeat (or boot-up, state [`NmtState::Initialising`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heartbeat {
    pub node: u8,
    /// The state byte as sent: a state of table 41 for a conforming node.
    pub state: u8,
}

impl Heartbeat {
    pub const fn new(node: u8, state: NmtState) -> Heartbeat {
        Heartbeat { node, state: state as u8 }
    }
    pub fn to_frame(&self) -> CanFrame {
        CanFrame::full_len(cob::error_control(self.node), [self.state])
    }
    /// Another node's error-control frame: on 0x701..=0x77F with exactly one byte.
    pub fn decode(frame: &CanFrame) -> Option<Heartbeat> {
        let node = cob::error_control_node(frame.id())?;
        let [state] = frame.data() else { return None };
        Some(Heartbeat { node, state: *state })
    }
    /// The state it reports, if it is one of table 41.
    pub const fn nmt_state(&self) -> Option<NmtState> {
        NmtState::from_wire(self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_start_of_node_16_is_01_10_on_0x000() {
        let f = NmtFrame::new(NmtCommand::StartRemoteNode, 16).to_frame();
        assert_eq!((f.id(), f.data()), (0x000, &[0x01, 0x10][..]));
        assert_eq!(NmtFrame::decode(&[0x82, 0]), Some(NmtFrame::new(NmtCommand::ResetCommunication, 0)));
        assert!(NmtFrame::decode(&[0x82, 0]).unwrap().addresses(9));
    }

    #[test]
    fn an_nmt_frame_of_another_length_or_specifier_is_no_command() {
        assert_eq!(NmtFrame::decode(&[0x01]), None);
        assert_eq!(NmtFrame::decode(&[0x01, 16, 0]), None);
        assert_eq!(NmtFrame::decode(&[0x03, 16]), None);
        assert!(!NmtFrame::decode(&[0x01, 17]).unwrap().addresses(16));
    }

    #[test]
    fn a_heartbeat_is_one_state_byte_on_0x700_plus_node() {
        let f = Heartbeat::new(16, NmtState::PreOperational).to_frame();
        assert_eq!((f.id(), f.data()), (0x710, &[0x7F][..]));
        let h = Heartbeat::decode(&CanFrame::new(0x710, &[0x85]).unwrap()).unwrap();
        assert_eq!((h.node, h.nmt_state()), (16, Some(NmtState::Operational)), "the toggle bit is ignored");
        assert_eq!(Heartbeat::decode(&CanFrame::new(0x710, &[5, 0]).unwrap()), None);
        assert_eq!(Heartbeat::decode(&CanFrame::new(0x700, &[5]).unwrap()), None);
        assert_eq!(NmtState::from_wire(0x03), None);
    }
}
