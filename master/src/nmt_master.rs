//! NMT master and heartbeat monitor, sans-I/O: a live table of the nodes on the bus, events
//! when one comes up, goes silent, changes state or reboots, the master's own heartbeat, and
//! (optionally) starting every node that boots, as the socket electronics must.
//!
//! Verified before operational: a node with an approved configuration is not started when
//! it boots. It is held in pre-operational ([`Hold`]) and a [`MasterEvent::VerifyNeeded`]
//! asks the configuration manager to check it; only [`NmtMaster::verified`] for that very
//! boot starts it. A failed check keeps it held; an NMT start of a held node is refused
//! unless an operator overrides ([`NmtMaster::override_hold`]); a held node seen
//! operational is sent back to pre-operational.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use myohand_wire::nmt::{Heartbeat, NmtState};
use myohand_wire::CanFrame;

/// A node's NMT state as its heartbeat reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    Booting,
    Stopped,
    Operational,
    PreOperational,
}

impl State {
    /// The state a heartbeat's byte reports (the toggle bit ignored).
    pub fn from_byte(b: u8) -> Option<State> {
        Some(match b & 0x7F {
            0x00 => State::Booting,
            0x04 => State::Stopped,
            0x05 => State::Operational,
            0x7F => State::PreOperational,
            _ => return None,
        })
    }

    /// The state in words, as the 309-3 `_nodes` command, the API and the CLI show it.
    pub const fn name(self) -> &'static str {
        match self {
            State::Booting => "booting",
            State::Stopped => "stopped",
            State::Operational => "operational",
            State::PreOperational => "pre-operational",
        }
    }
}

/// What the master saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MasterEvent {
    Up {
        node: u8,
    },
    Down {
        node: u8,
    },
    StateChanged {
        node: u8,
        from: State,
        to: State,
    },
    Rebooted {
        node: u8,
    },
    /// A node with an approved configuration booted (its `boot`-th boot, or first heard):
    /// it is held in pre-operational until a check of that boot passes.
    VerifyNeeded {
        node: u8,
        boot: u32,
    },
}

/// Why a node is held in pre-operational.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Hold {
    /// Its configuration is being checked against the approved one (for boot `boot`).
    Verifying { boot: u32 },
    /// The check of boot `boot` failed: held until a check passes or an operator overrides.
    Failed { boot: u32, reason: String },
}

impl std::fmt::Display for Hold {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Hold::Verifying { .. } => write!(f, "verifying its approved configuration"),
            Hold::Failed { reason, .. } => write!(f, "its approved configuration failed: {reason}"),
        }
    }
}

/// An NMT start refused: the node (or, for a broadcast, one of the nodes) is held.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("node {node} is held in pre-operational ({hold}); an operator override starts it anyway")]
pub struct Held {
    pub node: u8,
    pub hold: Hold,
}

/// One node of the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeInfo {
    pub state: State,
    pub last_seen_us: u64,
    pub alive: bool,
    pub boots: u32,
}

/// The master.
#[derive(Debug)]
pub struct NmtMaster {
    pub node_id: u8,
    pub heartbeat_ms: u16,
    /// A node silent this long is down (CANopen practice: 3 of its periods; the hand beats
    /// every 1,000 ms by default).
    pub timeout_ms: u64,
    pub autostart: bool,
    nodes: BTreeMap<u8, NodeInfo>,
    /// Nodes with an approved configuration: verified before they are started.
    verify: BTreeSet<u8>,
    holds: BTreeMap<u8, Hold>,
    next_hb_us: u64,
    tx: VecDeque<CanFrame>,
    events: VecDeque<MasterEvent>,
}

impl NmtMaster {
    pub fn new(node_id: u8) -> NmtMaster {
        NmtMaster {
            node_id,
            heartbeat_ms: 100,
            timeout_ms: 3_000,
            autostart: true,
            nodes: BTreeMap::new(),
            verify: BTreeSet::new(),
            holds: BTreeMap::new(),
            next_hb_us: 0,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn nodes(&self) -> &BTreeMap<u8, NodeInfo> {
        &self.nodes
    }

    /// An NMT command frame (start 0x01, stop 0x02, pre-operational 0x80, reset 0x81, reset
    /// communication 0x82) for a node, or all nodes with 0. A start of a held node (a
    /// broadcast start while any is held) is refused.
    pub fn command(&mut self, cs: u8, node: u8) -> Result<(), Held> {
        if cs == 0x01 {
            let held = if node == 0 { self.holds.iter().next() } else { self.holds.get_key_value(&node) };
            if let Some((&node, hold)) = held {
                return Err(Held { node, hold: hold.clone() });
            }
        }
        self.send_nmt(cs, node);
        Ok(())
    }

    fn send_nmt(&mut self, cs: u8, node: u8) {
        if let Some(f) = CanFrame::new(0, &[cs, node]) {
            self.tx.push_back(f);
        }
    }

    /// Whether `node` has an approved configuration (it is then verified at each boot).
    /// Taking it away releases a hold on it (and starts it, with autostart).
    pub fn require_verification(&mut self, node: u8, on: bool) {
        if on {
            self.verify.insert(node);
        } else {
            self.verify.remove(&node);
            if self.holds.remove(&node).is_some() && self.autostart {
                self.send_nmt(0x01, node);
            }
        }
    }

    /// Why `node` is held in pre-operational, if it is.
    pub fn hold(&self, node: u8) -> Option<&Hold> {
        self.holds.get(&node)
    }

    /// The check of boot `boot` passed: the node is started (with autostart). Returns
    /// whether it was released; a check of an earlier boot (the node rebooted during it)
    /// releases nothing, that boot's own check decides.
    pub fn verified(&mut self, node: u8, boot: u32) -> bool {
        let current = matches!(self.holds.get(&node), Some(Hold::Verifying { boot: b } | Hold::Failed { boot: b, .. }) if *b == boot);
        if !current || self.nodes.get(&node).map(|n| n.boots) != Some(boot) {
            return false;
        }
        self.holds.remove(&node);
        if self.autostart {
            self.send_nmt(0x01, node);
        }
        true
    }

    /// The check of boot `boot` failed: the node stays held, with the reason. (A failure of
    /// an earlier boot's check changes nothing.)
    pub fn verification_failed(&mut self, node: u8, boot: u32, reason: String) {
        if let Some(h @ Hold::Verifying { .. }) = self.holds.get_mut(&node) {
            if *h == (Hold::Verifying { boot }) {
                *h = Hold::Failed { boot, reason };
            }
        }
    }

    /// An operator's override: the hold is lifted and the node started whatever its check
    /// says. Returns the hold lifted (the shell logs it).
    pub fn override_hold(&mut self, node: u8) -> Option<Hold> {
        let h = self.holds.remove(&node)?;
        self.send_nmt(0x01, node);
        Some(h)
    }

    pub fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        let Some(Heartbeat { node, state }) = Heartbeat::decode(frame) else { return };
        if node == self.node_id {
            return;
        }
        let Some(state) = State::from_byte(state) else { return };
        let first_sighting = !self.nodes.contains_key(&node);
        match self.nodes.get_mut(&node) {
            None => {
                self.nodes.insert(
                    node,
                    NodeInfo { state, last_seen_us: now_us, alive: true, boots: u32::from(state == State::Booting) },
                );
                self.events.push_back(MasterEvent::Up { node });
            }
            Some(n) => {
                let was = n.state;
                n.last_seen_us = now_us;
                if !n.alive {
                    n.alive = true;
                    self.events.push_back(MasterEvent::Up { node });
                }
                if state == State::Booting {
                    n.boots += 1;
                    self.events.push_back(MasterEvent::Rebooted { node });
                }
                if state != was {
                    n.state = state;
                    self.events.push_back(MasterEvent::StateChanged { node, from: was, to: state });
                }
            }
        }
        // Start a node that boots, and one found waiting in pre-operational when the master
        // comes up after it (its boot-up was missed); a node put in pre-operational while the
        // master watches stays there. A node with an approved configuration is held instead,
        // and one first heard running too (the master came up after it: it may have been
        // swapped meanwhile), until its check passes.
        let boots = state == State::Booting || first_sighting;
        if boots && self.verify.contains(&node) {
            let boot = self.nodes[&node].boots;
            self.holds.insert(node, Hold::Verifying { boot });
            self.events.push_back(MasterEvent::VerifyNeeded { node, boot });
        } else if self.autostart && (state == State::Booting || (first_sighting && state == State::PreOperational)) {
            self.send_nmt(0x01, node);
        }
        // Held, yet running (started by itself or by a frame not from this master): back to
        // pre-operational.
        if state == State::Operational && self.holds.contains_key(&node) {
            self.send_nmt(0x80, node);
        }
    }

    pub fn handle_timeout(&mut self, now_us: u64) {
        if self.heartbeat_ms > 0 && now_us >= self.next_hb_us {
            self.tx.push_back(Heartbeat::new(self.node_id, NmtState::Operational).to_frame());
            // At a fixed rate, on the schedule rather than from the late wake-up (a timer's
            // millisecond rounding made every period 21 ms of 20); more than a period late
            // (a stalled host), it starts afresh rather than bursting to catch up.
            let period = self.heartbeat_ms as u64 * 1000;
            self.next_hb_us += period;
            if self.next_hb_us <= now_us {
                self.next_hb_us = now_us + period;
            }
        }
        for (&node, n) in self.nodes.iter_mut() {
            if n.alive && now_us > n.last_seen_us + self.timeout_ms * 1000 {
                n.alive = false;
                self.events.push_back(MasterEvent::Down { node });
            }
        }
    }

    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    /// When `handle_timeout` must next be called; `u64::MAX` when nothing is due (no
    /// heartbeat to produce and no node to watch: a heartbeat of 0 left this at 0, and the
    /// gateway's core spun on a deadline always passed).
    pub fn poll_timeout(&self) -> u64 {
        let hb = if self.heartbeat_ms > 0 { self.next_hb_us } else { u64::MAX };
        let down = self.nodes.values().filter(|n| n.alive).map(|n| n.last_seen_us + self.timeout_ms * 1000 + 1).min();
        down.map_or(hb, |d| d.min(hb))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heartbeat(m: &mut NmtMaster, node: u8, state: u8) {
        m.handle_frame(0, &CanFrame::new(0x700 + node as u16, &[state]).unwrap());
    }
    fn sent(m: &mut NmtMaster) -> Vec<Vec<u8>> {
        std::iter::from_fn(|| m.poll_transmit()).filter(|f| f.id() == 0).map(|f| f.data().to_vec()).collect()
    }
    fn events(m: &mut NmtMaster) -> Vec<MasterEvent> {
        std::iter::from_fn(|| m.poll_event()).collect()
    }
    fn master_verifying(node: u8) -> NmtMaster {
        let mut m = NmtMaster::new(1);
        m.heartbeat_ms = 0;
        m.require_verification(node, true);
        m
    }

    /// The master's heartbeat keeps its period on the schedule, whatever the lateness of
    /// each wake-up within a period, and never bursts after a stall.
    #[test]
    fn the_heartbeat_runs_at_a_fixed_rate_and_resynchronises_after_a_stall() {
        let mut m = NmtMaster::new(1);
        m.heartbeat_ms = 20;
        let mut sent_at = vec![];
        let mut now = 0;
        while now < 200_000 {
            // Woken at its deadline plus up to 1.9 ms (a timer's rounding, a busy host).
            now = m.poll_timeout() + (now * 7 % 1900);
            m.handle_timeout(now);
            if std::iter::from_fn(|| m.poll_transmit()).any(|f| f.id() == 0x701) {
                sent_at.push(m.next_hb_us - 20_000);
            }
        }
        let due: Vec<u64> = (0..sent_at.len() as u64).map(|k| k * 20_000).collect();
        assert_eq!(sent_at, due, "each heartbeat due on the 20 ms schedule");
        // Stalled for 95 ms: one heartbeat, then 20 ms on from it (no burst of the missed ones).
        let late = m.poll_timeout() + 95_000;
        m.handle_timeout(late);
        m.handle_timeout(late + 1);
        assert_eq!(std::iter::from_fn(|| m.poll_transmit()).filter(|f| f.id() == 0x701).count(), 1);
        assert_eq!(m.poll_timeout(), late + 20_000);
    }

    /// With no heartbeat (0), nothing is due until a node is heard, then that node's
    /// timeout; and nothing ever goes out.
    #[test]
    fn with_no_heartbeat_only_the_watched_nodes_are_due() {
        let mut m = NmtMaster::new(1);
        m.heartbeat_ms = 0;
        m.timeout_ms = 300;
        assert_eq!(m.poll_timeout(), u64::MAX, "nothing due");
        m.handle_frame(5_000, &CanFrame::new(0x710, &[0x05]).unwrap());
        assert_eq!(m.poll_timeout(), 5_000 + 300_000 + 1, "node 16's timeout");
        m.handle_timeout(m.poll_timeout());
        assert!(events(&mut m).contains(&MasterEvent::Down { node: 16 }));
        assert_eq!(m.poll_timeout(), u64::MAX, "nothing due once it is down");
        assert!(sent(&mut m).is_empty(), "no heartbeat");
    }

    #[test]
    fn a_node_with_an_approved_configuration_is_held_until_that_boot_is_verified() {
        let mut m = master_verifying(16);
        heartbeat(&mut m, 17, 0x00); // another node: started at once
        heartbeat(&mut m, 16, 0x00);
        assert_eq!(sent(&mut m), vec![vec![0x01, 17]], "16 is not started");
        assert!(events(&mut m).contains(&MasterEvent::VerifyNeeded { node: 16, boot: 1 }));
        assert_eq!(m.hold(16), Some(&Hold::Verifying { boot: 1 }));
        let refused = m.command(0x01, 16).unwrap_err();
        assert_eq!(refused.node, 16);
        assert!(m.command(0x01, 0).is_err(), "a broadcast start would start it too");
        assert!(m.command(0x80, 16).is_ok() && m.command(0x81, 16).is_ok(), "other commands pass");
        sent(&mut m);
        assert!(m.verified(16, 1));
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]], "started once verified");
        assert_eq!(m.hold(16), None);
        assert!(m.command(0x01, 16).is_ok());
    }

    #[test]
    fn a_reboot_during_a_check_makes_that_check_void() {
        let mut m = master_verifying(16);
        heartbeat(&mut m, 16, 0x00);
        heartbeat(&mut m, 16, 0x7F);
        heartbeat(&mut m, 16, 0x00); // rebooted in the middle of the check of boot 1
        assert!(events(&mut m).contains(&MasterEvent::VerifyNeeded { node: 16, boot: 2 }));
        assert!(!m.verified(16, 1), "boot 1's check says nothing of boot 2");
        m.verification_failed(16, 1, "stale".into());
        assert_eq!(m.hold(16), Some(&Hold::Verifying { boot: 2 }), "nor does its failure");
        assert!(sent(&mut m).is_empty());
        assert!(m.verified(16, 2));
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]]);
        assert!(!m.verified(16, 2), "once");
    }

    #[test]
    fn a_failed_check_keeps_the_node_held_until_an_override_or_a_check_passes() {
        let mut m = master_verifying(16);
        heartbeat(&mut m, 16, 0x00);
        m.verification_failed(16, 1, "the node refused 0x2100:1".into());
        let held = m.hold(16).cloned().unwrap();
        assert_eq!(held, Hold::Failed { boot: 1, reason: "the node refused 0x2100:1".into() });
        assert!(held.to_string().contains("refused 0x2100:1"), "{held}");
        assert!(m.command(0x01, 16).is_err());
        // Seen operational anyway (started by a frame not from this master): sent back.
        heartbeat(&mut m, 16, 0x05);
        assert_eq!(sent(&mut m), vec![vec![0x80, 16]]);
        assert_eq!(m.override_hold(16), Some(held));
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]], "the operator's start");
        assert_eq!(m.override_hold(16), None, "nothing left to override");
        // A later boot is held again; a retried check that passes releases it.
        heartbeat(&mut m, 16, 0x00);
        m.verification_failed(16, 2, "timeout".into());
        assert!(m.verified(16, 2), "a retry of the same boot that passes");
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]]);
    }

    #[test]
    fn a_node_first_heard_running_is_held_and_sent_to_pre_operational() {
        // The master came up after the hand (a gateway restart): it may have been swapped.
        let mut m = master_verifying(16);
        heartbeat(&mut m, 16, 0x05);
        assert_eq!(sent(&mut m), vec![vec![0x80, 16]]);
        assert_eq!(m.hold(16), Some(&Hold::Verifying { boot: 0 }));
        assert!(m.verified(16, 0));
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]]);
    }

    #[test]
    fn taking_the_approved_configuration_away_releases_the_node() {
        let mut m = master_verifying(16);
        heartbeat(&mut m, 16, 0x00);
        m.require_verification(16, false);
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]]);
        heartbeat(&mut m, 16, 0x00);
        assert_eq!(sent(&mut m), vec![vec![0x01, 16]], "its next boot is started at once");
    }
}
