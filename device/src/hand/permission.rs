//! The motion-permission table (docs/safety.md, "When the hand may move"): whether the motor
//! may close or open this tick, by the NMT state, the master, the faults and where the
//! command comes from. This is the one place that decides; the control obeys it.
//!
//! - Closing needs the node operational, the master there, no bus halt for a bus command,
//!   no protective fault, and for the EMG a return to rest since the last halt.
//! - Opening (a release) stays possible wherever the motor may run: in operational and in
//!   pre-operational (the gateway's hold of an unverified hand), by a fresh open or release
//!   from the bus after a halt, and by the EMG; never in stopped, nor after a finger sensor
//!   fault (the end stops unknown).

use crate::nmt::NmtState;

/// Where the command comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// The command object 0x2000: RPDO1 (operational only, CiA 301) or an SDO write.
    Bus,
    /// The hand's own EMG controller.
    Emg,
}

/// Which way the command moves the fingers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    Close,
    Open,
}

/// What the table looks at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conditions {
    pub nmt: NmtState,
    /// The master's heartbeat stopped.
    pub master_lost: bool,
    /// A halt of the bus commands: the master lost, an RPDO or command timeout, or no fresh
    /// command since one (or since a change of NMT state).
    pub bus_halted: bool,
    /// An open or release came from the bus after the last halt.
    pub fresh_release: bool,
    /// A fault that forbids closing: thermal, undervoltage, a thumb fault, a sensor fault, a
    /// failed trip test.
    pub protective: bool,
    /// The finger sensor failed: nothing moves.
    pub finger_fault: bool,
    /// The EMG came back to rest since the last halt (or the boot).
    pub emg_armed: bool,
}

/// Whether a command from `source` may move the fingers in `direction` now.
pub fn permitted(c: &Conditions, source: Source, direction: Direction) -> bool {
    if c.finger_fault {
        return false;
    }
    let open_by = |source| match source {
        Source::Bus => !c.bus_halted || c.fresh_release,
        Source::Emg => true,
    };
    match (c.nmt, direction) {
        (NmtState::Operational, Direction::Close) => {
            !c.protective
                && !c.master_lost
                && match source {
                    Source::Bus => !c.bus_halted,
                    Source::Emg => c.emg_armed,
                }
        }
        (NmtState::Operational, Direction::Open) => open_by(source),
        // Held (the verification) or sent back by the master: release only, and from the bus
        // only by a command sent since (the state change is a halt).
        (NmtState::PreOperational, Direction::Open) => open_by(source),
        (NmtState::PreOperational, Direction::Close) => false,
        (NmtState::Stopped | NmtState::Initialising, _) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every cell of the table, against the rules written out as the docs state them (not
    /// the function's own structure): a mutation of any cell changes one of these.
    #[test]
    fn every_cell_of_the_table_is_as_docs_safety_md_states_it() {
        let states = [NmtState::Operational, NmtState::PreOperational, NmtState::Stopped, NmtState::Initialising];
        for nmt in states {
            for bits in 0u8..64 {
                let c = Conditions {
                    nmt,
                    master_lost: bits & 1 != 0,
                    bus_halted: bits & 2 != 0,
                    fresh_release: bits & 4 != 0,
                    protective: bits & 8 != 0,
                    finger_fault: bits & 16 != 0,
                    emg_armed: bits & 32 != 0,
                };
                let runs = matches!(nmt, NmtState::Operational | NmtState::PreOperational) && !c.finger_fault;
                let close_bus =
                    nmt == NmtState::Operational && !c.finger_fault && !c.protective && !c.master_lost && !c.bus_halted;
                let close_emg =
                    nmt == NmtState::Operational && !c.finger_fault && !c.protective && !c.master_lost && c.emg_armed;
                let open_bus = runs && (!c.bus_halted || c.fresh_release);
                let open_emg = runs;
                assert_eq!(permitted(&c, Source::Bus, Direction::Close), close_bus, "{c:?}");
                assert_eq!(permitted(&c, Source::Emg, Direction::Close), close_emg, "{c:?}");
                assert_eq!(permitted(&c, Source::Bus, Direction::Open), open_bus, "{c:?}");
                assert_eq!(permitted(&c, Source::Emg, Direction::Open), open_emg, "{c:?}");
            }
        }
    }
}
