//! How the CLI reaches a hand: the built-in simulated hand on the in-process bus (simulated
//! time: as fast as the CPU allows), or any real-time bus backend ([`BusLink`]).

use myohand_bus::canbus::{BusErrorKind, BusEvent, CanBus, Received, Reconnecting};
use myohand_bus::socketcand;
use myohand_device::{CanFrame, RamNvm};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::{Master, Sim};
use std::time::Duration;

/// A CAN link as the CLI's master sees it.
pub trait Link {
    fn send(&mut self, frame: CanFrame);
    /// Lets `ms` pass (simulated or real) and returns the frames received meanwhile.
    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)>;
    fn now_us(&self) -> u64;
    /// The simulated hand, when the link is the built-in one (for the demo and tests).
    fn sim_hand(&mut self) -> Option<&mut SimHand<RamNvm>> {
        None
    }
    /// Starts or stops this tool's own heartbeat (a master going silent), where it can.
    fn set_heartbeat(&mut self, _period_ms: Option<u64>) -> bool {
        false
    }
}

/// The built-in simulated hand and this tool as the master (node 1, heartbeat 100 ms).
pub struct SimLink {
    sim: Sim,
    hand: usize,
    master: usize,
    seen: usize,
}

impl SimLink {
    pub fn new(node_id: u8) -> SimLink {
        let mut sim = Sim::new(1_000_000);
        let hand = sim.add(Box::new(SimHand::new(node_id, RamNvm::default(), PlantParams::default(), 1)));
        let master = sim.add(Box::new(Master::new(1, Some(100))));
        let mut l = SimLink { sim, hand, master, seen: 0 };
        l.wait(20); // the hand boots
        l
    }

    fn master(&mut self) -> &mut Master {
        self.sim.get::<Master>(self.master).expect("the master device")
    }
}

impl Link for SimLink {
    fn send(&mut self, frame: CanFrame) {
        let now = self.sim.now_us();
        self.master().send_at(now, frame);
    }
    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        let t = self.sim.now_us() + ms * 1000;
        self.sim.run_until(t);
        let seen = self.seen;
        let m = self.master();
        let out = m.received[seen..].to_vec();
        self.seen = m.received.len();
        out
    }
    fn now_us(&self) -> u64 {
        self.sim.now_us()
    }
    fn sim_hand(&mut self) -> Option<&mut SimHand<RamNvm>> {
        self.sim.get::<SimHand<RamNvm>>(self.hand)
    }
    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.master().heartbeat_us = period_ms.map(|m| m * 1000);
        true
    }
}

/// This tool's heartbeat as the master (node 1, operational) on a real-time link.
struct Heartbeat {
    period_ms: Option<u64>,
    next_us: u64,
}

impl Heartbeat {
    fn every_ms(ms: u64) -> Heartbeat {
        Heartbeat { period_ms: Some(ms), next_us: 0 }
    }
    /// True when one is due at `now_us` (and schedules the next).
    fn due(&mut self, now_us: u64) -> bool {
        match self.period_ms {
            Some(p) if now_us >= self.next_us => {
                self.next_us = now_us + p * 1000;
                true
            }
            _ => false,
        }
    }
    fn frame() -> CanFrame {
        CanFrame::new(0x701, &[0x05]).expect("a valid heartbeat frame")
    }
}

/// A real-time link on any bus backend of `myohand-sim`'s [`CanBus`]: SocketCAN (can0,
/// vcan0; reopened when the interface comes back), a socketcand server (`myohand-sim
/// --socketcand`, or socketcand on a Linux box). This tool is node 1 and sends its heartbeat.
pub struct BusLink<B: CanBus> {
    bus: B,
    heartbeat: Heartbeat,
    /// Bus errors seen (error frames: bus-off, protocol errors...), for `monitor`.
    pub errors: Vec<(u64, BusErrorKind)>,
}

impl BusLink<socketcand::Client> {
    pub fn socketcand(addr: &str, channel: &str) -> anyhow::Result<Self> {
        Ok(BusLink::new(socketcand::Client::connect(addr, channel)?))
    }
}

impl BusLink<myohand_bus::slcan::SlcanBus> {
    /// A USB-CAN adapter speaking SLCAN, opened at 1 Mbit/s.
    pub fn slcan(port: &str, baud: u32) -> anyhow::Result<Self> {
        let p = myohand_bus::slcan::Port::parse(port, baud);
        let bus = myohand_bus::slcan::SlcanBus::open(p, 1_000_000).map_err(|e| {
            anyhow::anyhow!("cannot open the SLCAN adapter {port}: {e} (its device, a pty, or tcp:HOST:PORT)")
        })?;
        Ok(BusLink::new(bus))
    }
}

impl BusLink<Reconnecting> {
    pub fn socketcan(iface: &str) -> anyhow::Result<Self> {
        let bus = Reconnecting::open(iface).map_err(|e| {
            anyhow::anyhow!(
                "cannot open SocketCAN {iface}: {e} (is it up? on a machine without CAN: tools/vcan-vm -- myohand ...)"
            )
        })?;
        Ok(BusLink::new(bus))
    }
}

impl<B: CanBus> BusLink<B> {
    pub fn new(bus: B) -> Self {
        BusLink { bus, heartbeat: Heartbeat::every_ms(100), errors: Vec::new() }
    }

    fn beat(&mut self) {
        if self.heartbeat.due(self.bus.now_us()) {
            // A lost heartbeat is what the hand's consumer is there to notice.
            let _ = self.bus.send(&Heartbeat::frame());
        }
    }
}

impl<B: CanBus> Link for BusLink<B> {
    fn send(&mut self, frame: CanFrame) {
        // A frame that cannot be sent (queue full, interface down) is lost; the SDO client's
        // timeout reports it with a hint.
        let _ = self.bus.send(&frame);
    }

    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        let end = self.bus.now_us() + ms * 1000;
        let mut out = Vec::new();
        loop {
            self.beat();
            let now = self.bus.now_us();
            if now >= end {
                return out;
            }
            let left = (end - now).min(self.heartbeat.next_us.saturating_sub(now).max(100));
            match self.bus.recv(Duration::from_micros(left)) {
                Ok(Some(Received { at_us, event: BusEvent::Frame(f) })) => out.push((at_us, f)),
                Ok(Some(Received { at_us, event: BusEvent::Error(k) })) => self.errors.push((at_us, k)),
                Ok(None) => {}
                Err(_) => std::thread::sleep(Duration::from_millis(1).min(Duration::from_micros(left))),
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.bus.now_us()
    }

    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.heartbeat.period_ms = period_ms;
        true
    }
}
