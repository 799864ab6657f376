//! NMT slave (CiA 301 7.2.8.2): the commands addressed to the node, the states they move
//! to, and what each state lets through (7.3.2.2, table 47). The resets are carried out by
//! the node, which owns what they reload.

pub use myohand_wire::nmt::{NmtCommand, NmtState};

/// The NMT command's identifier.
pub const COB: u16 = 0x000;
/// Error control (heartbeat and boot-up): 0x700 + node id.
pub const ERROR_CONTROL: u16 = 0x700;

/// The error-control identifier of `node`.
pub const fn error_control_cob(node: u8) -> u16 {
    ERROR_CONTROL + node as u16
}

/// Is `id` another node's error-control identifier (0x701-0x77F)?
pub fn is_error_control(id: u16) -> bool {
    (ERROR_CONTROL + 1..=ERROR_CONTROL + 0x7F).contains(&id)
}

/// An error-control frame of another node as `(node, state)`: one byte, else none.
pub fn heartbeat_of(id: u16, data: &[u8]) -> Option<(u8, u8)> {
    match data {
        [state] if is_error_control(id) => Some(((id - ERROR_CONTROL) as u8, *state)),
        _ => None,
    }
}

/// The command in an NMT frame if it is addressed to `node_id` (0 is every node). Exactly
/// two bytes, else not an NMT command (7.2.8.3.1). A node without an id (LSS
/// unconfigured, `unconfigured`) only leaves that state through a reset.
pub fn addressed(data: &[u8], node_id: u8, unconfigured: bool) -> Option<NmtCommand> {
    let [cs, target] = data else { return None };
    if *target != 0 && *target != node_id {
        return None;
    }
    let cmd = NmtCommand::from_byte(*cs)?;
    if unconfigured && !matches!(cmd, NmtCommand::ResetNode | NmtCommand::ResetCommunication) {
        return None;
    }
    Some(cmd)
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
        assert_eq!(heartbeat_of(0x705, &[5]), Some((5, 5)));
        assert_eq!(heartbeat_of(0x700, &[5]), None);
        assert_eq!(heartbeat_of(0x705, &[5, 0]), None);
        assert_eq!(heartbeat_of(0x780, &[5]), None);
    }
}
