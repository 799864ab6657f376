//! NMT master and heartbeat monitor, sans-I/O: a live table of the nodes on the bus, events
//! when one comes up, goes silent, changes state or reboots, the master's own heartbeat, and
//! (optionally) starting every node that boots, as the socket electronics must.

use std::collections::{BTreeMap, VecDeque};

use myohand_device::CanFrame;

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
}

/// What the master saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MasterEvent {
    Up { node: u8 },
    Down { node: u8 },
    StateChanged { node: u8, from: State, to: State },
    Rebooted { node: u8 },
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
            next_hb_us: 0,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn nodes(&self) -> &BTreeMap<u8, NodeInfo> {
        &self.nodes
    }

    /// An NMT command frame (start 0x01, stop 0x02, pre-operational 0x80, reset 0x81, reset
    /// communication 0x82) for a node, or all nodes with 0.
    pub fn command(&mut self, cs: u8, node: u8) {
        if let Some(f) = CanFrame::new(0, &[cs, node]) {
            self.tx.push_back(f);
        }
    }

    pub fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        let id = frame.id();
        let [b] = frame.data() else { return };
        if !(0x701..=0x77F).contains(&id) {
            return;
        }
        let node = (id - 0x700) as u8;
        if node == self.node_id {
            return;
        }
        let Some(state) = State::from_byte(*b) else { return };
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
        // master watches stays there.
        if self.autostart && (state == State::Booting || (first_sighting && state == State::PreOperational)) {
            self.command(0x01, node);
        }
    }

    pub fn handle_timeout(&mut self, now_us: u64) {
        if self.heartbeat_ms > 0 && now_us >= self.next_hb_us {
            self.tx.push_back(CanFrame::new(0x700 + self.node_id as u16, &[0x05]).expect("heartbeat"));
            self.next_hb_us = now_us + self.heartbeat_ms as u64 * 1000;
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

    pub fn poll_timeout(&self) -> u64 {
        let down = self.nodes.values().filter(|n| n.alive).map(|n| n.last_seen_us + self.timeout_ms * 1000 + 1).min();
        down.map_or(self.next_hb_us, |d| d.min(self.next_hb_us))
    }
}
