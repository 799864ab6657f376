//! NMT slave (CiA 301 7.2.8.2): the commands addressed to the node, the states they move
//! to, and what each state lets through (7.3.2.2, table 47). The resets are carried out by
//! the node, which owns what they reload.

pub use myohand_wire::nmt::{Heartbeat, NmtCommand, NmtFrame, NmtState};

/// The command in an NMT frame if it is addressed to `node_id` (0 is every node). Exactly
/// two bytes with a known specifier, else not an NMT command (7.2.8.3.1). A node without an
/// id (LSS unconfigured, `unconfigured`) only leaves that state through a reset.
pub fn addressed(data: &[u8], node_id: u8, unconfigured: bool) -> Option<NmtCommand> {
    let f = NmtFrame::decode(data).filter(|f| f.addresses(node_id))?;
    if unconfigured && !matches!(f.command, NmtCommand::ResetNode | NmtCommand::ResetCommunication) {
        return None;
    }
    Some(f.command)
}

/// The state a state command moves to; `None` for the two resets.
pub fn target_state(cmd: NmtCommand) -> Option<NmtState> {
    match cmd {
        NmtCommand::StartRemoteNode => Some(NmtState::Operational),
        NmtCommand::StopRemoteNode => Some(NmtState::Stopped),
        NmtCommand::EnterPreOperational => Some(NmtState::PreOperational),
        NmtCommand::ResetNode | NmtCommand::ResetCommunication => None,
    }
}

/// The services beyond NMT and error control, which every state but initialisation takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Service {
    /// SDO, SYNC, EMCY: pre-operational and operational.
    Sdo,
    /// PDOs: operational only.
    Pdo,
}

/// Does a node in `state` take frames of `service`?
pub fn accepts(state: NmtState, service: Service) -> bool {
    match service {
        Service::Sdo => matches!(state, NmtState::PreOperational | NmtState::Operational),
        Service::Pdo => state == NmtState::Operational,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_reach_their_node_only_and_exactly_two_bytes_make_one() {
        assert_eq!(addressed(&[0x01, 5], 5, false), Some(NmtCommand::StartRemoteNode));
        assert_eq!(addressed(&[0x01, 0], 5, false), Some(NmtCommand::StartRemoteNode));
        assert_eq!(addressed(&[0x01, 6], 5, false), None);
        assert_eq!(addressed(&[0x01], 5, false), None);
        assert_eq!(addressed(&[0x01, 5, 0], 5, false), None);
        assert_eq!(addressed(&[0x03, 5], 5, false), None, "0x03 is no command");
        // Unconfigured: only the resets.
        assert_eq!(addressed(&[0x01, 0], 0xFF, true), None);
        assert_eq!(addressed(&[0x81, 0], 0xFF, true), Some(NmtCommand::ResetNode));
        assert_eq!(addressed(&[0x82, 0], 0xFF, true), Some(NmtCommand::ResetCommunication));
    }

    #[test]
    fn states_and_what_they_take() {
        assert_eq!(target_state(NmtCommand::StopRemoteNode), Some(NmtState::Stopped));
        assert_eq!(target_state(NmtCommand::ResetNode), None);
        assert!(accepts(NmtState::PreOperational, Service::Sdo));
        assert!(!accepts(NmtState::PreOperational, Service::Pdo));
        assert!(!accepts(NmtState::Stopped, Service::Sdo));
        assert!(accepts(NmtState::Operational, Service::Pdo));
    }
}
