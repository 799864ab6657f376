//! The in-process virtual CAN bus: any number of endpoints, broadcast, arbitration by
//! identifier, a bit-timing model (stuffing included) so that latency and load are those of
//! a real bus, and statistics. Time is the caller's: deterministic and as fast as the CPU
//! allows, or paced to the wall clock by a real-time shell.

use std::collections::VecDeque;

use myohand_wire::CanFrame;

use crate::timing::frame_time_ns;

/// An endpoint (a node's controller) on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EndpointId(pub usize);

#[derive(Debug, Default)]
struct Endpoint {
    tx: VecDeque<CanFrame>,
    rx: VecDeque<(u64, CanFrame)>,
    bus_off: bool,
}

/// Bus statistics since creation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BusStats {
    pub frames: u64,
    pub busy_ns: u64,
    /// Times a frame lost arbitration (waited because a lower id went first).
    pub arbitration_losses: u64,
}

/// The virtual bus.
#[derive(Debug)]
pub struct VirtualBus {
    bitrate: u32,
    now_ns: u64,
    endpoints: Vec<Endpoint>,
    in_flight: Option<(u64, usize, CanFrame)>,
    stats: BusStats,
    /// Receive queue bound per endpoint: a node that never reads loses the oldest frames.
    pub rx_capacity: usize,
    pub rx_overruns: u64,
}

impl VirtualBus {
    /// A bus at `bitrate` bit/s (1 Mbit/s is CANopen's usual for prostheses).
    pub fn new(bitrate: u32) -> VirtualBus {
        VirtualBus {
            bitrate,
            now_ns: 0,
            endpoints: Vec::new(),
            in_flight: None,
            stats: BusStats::default(),
            rx_capacity: 4096,
            rx_overruns: 0,
        }
    }

    pub fn bitrate(&self) -> u32 {
        self.bitrate
    }

    pub fn attach(&mut self) -> EndpointId {
        self.endpoints.push(Endpoint::default());
        EndpointId(self.endpoints.len() - 1)
    }

    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Share of time the bus was busy since it started.
    pub fn load(&self) -> f64 {
        if self.now_ns == 0 {
            0.0
        } else {
            self.stats.busy_ns as f64 / self.now_ns as f64
        }
    }

    /// Queues a frame for transmission from `ep` (it contends at the next idle moment).
    pub fn send(&mut self, ep: EndpointId, frame: CanFrame) {
        let e = &mut self.endpoints[ep.0];
        if !e.bus_off {
            e.tx.push_back(frame);
        }
    }

    /// The next received frame of `ep`, with its arrival time (ns).
    pub fn recv(&mut self, ep: EndpointId) -> Option<(u64, CanFrame)> {
        self.endpoints[ep.0].rx.pop_front()
    }

    /// Takes an endpoint off the bus (bus-off) or back on; its queue is dropped when off.
    pub fn set_bus_off(&mut self, ep: EndpointId, off: bool) {
        let e = &mut self.endpoints[ep.0];
        e.bus_off = off;
        if off {
            e.tx.clear();
        }
    }

    pub fn is_bus_off(&self, ep: EndpointId) -> bool {
        self.endpoints[ep.0].bus_off
    }

    /// Frames waiting to be transmitted (all endpoints).
    pub fn pending(&self) -> usize {
        self.endpoints.iter().map(|e| e.tx.len()).sum::<usize>() + usize::from(self.in_flight.is_some())
    }

    /// When the frame on the wire arrives, if there is one, or `now` if a frame waits.
    pub fn next_event_ns(&self) -> Option<u64> {
        match self.in_flight {
            Some((end, _, _)) => Some(end),
            None if self.endpoints.iter().any(|e| !e.tx.is_empty()) => Some(self.now_ns),
            None => None,
        }
    }

    /// Runs the bus until `t_ns`: frames are arbitrated, transmitted and delivered in time
    /// order. Stops early, at the delivery time, after each delivery when `stop_at_delivery`
    /// so the caller can let nodes answer at that instant. Returns whether a frame arrived.
    pub fn advance(&mut self, t_ns: u64, stop_at_delivery: bool) -> bool {
        loop {
            if let Some((end, src, f)) = self.in_flight {
                if end > t_ns {
                    break;
                }
                self.in_flight = None;
                self.now_ns = end;
                for (i, e) in self.endpoints.iter_mut().enumerate() {
                    if i != src && !e.bus_off {
                        if e.rx.len() >= self.rx_capacity {
                            e.rx.pop_front();
                            self.rx_overruns += 1;
                        }
                        e.rx.push_back((end, f));
                    }
                }
                if stop_at_delivery {
                    return true;
                }
                continue;
            }
            // Bus idle: arbitration among the head frames, lowest identifier wins.
            let contenders = self.endpoints.iter().enumerate().filter_map(|(i, e)| e.tx.front().map(|f| (f.id(), i)));
            let Some((_, winner)) = contenders.min() else { break };
            let waiting = self.endpoints.iter().filter(|e| !e.tx.is_empty()).count() as u64;
            self.stats.arbitration_losses += waiting - 1;
            let f = self.endpoints[winner].tx.pop_front().expect("contender has a frame");
            let dur = frame_time_ns(f.id(), f.data(), self.bitrate);
            let start = self.now_ns;
            self.in_flight = Some((start + dur, winner, f));
            self.stats.frames += 1;
            self.stats.busy_ns += dur;
        }
        self.now_ns = self.now_ns.max(t_ns);
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16) -> CanFrame {
        CanFrame::new(id, &[1, 2, 3]).unwrap()
    }

    #[test]
    fn a_frame_reaches_every_other_endpoint_after_its_transmission_time() {
        let mut bus = VirtualBus::new(1_000_000);
        let (a, b, c) = (bus.attach(), bus.attach(), bus.attach());
        bus.send(a, f(0x123));
        bus.advance(10_000, false);
        assert!(bus.recv(b).is_none(), "still on the wire");
        bus.advance(1_000_000, false);
        let (t, fr) = bus.recv(b).unwrap();
        assert_eq!(fr.id(), 0x123);
        assert_eq!(t, crate::timing::frame_time_ns(0x123, &[1, 2, 3], 1_000_000));
        assert!(bus.recv(c).is_some());
        assert!(bus.recv(a).is_none(), "not back to the sender");
    }

    #[test]
    fn the_lowest_identifier_wins_arbitration() {
        let mut bus = VirtualBus::new(1_000_000);
        let (a, b, c) = (bus.attach(), bus.attach(), bus.attach());
        bus.send(a, f(0x300));
        bus.send(b, f(0x100));
        bus.send(a, f(0x050));
        bus.advance(10_000_000, false);
        let order: Vec<u16> = std::iter::from_fn(|| bus.recv(c)).map(|(_, f)| f.id()).collect();
        // a's queue is FIFO: its 0x050 waits behind its own 0x300, which loses to b's 0x100.
        assert_eq!(order, vec![0x100, 0x300, 0x050]);
        assert!(bus.stats().arbitration_losses >= 1);
    }

    #[test]
    fn load_is_busy_time_over_elapsed_time() {
        let mut bus = VirtualBus::new(1_000_000);
        let a = bus.attach();
        bus.attach();
        for _ in 0..100 {
            bus.send(a, CanFrame::new(0x181, &[0xAA; 8]).unwrap());
        }
        bus.advance(1_000_000_000, false);
        let per_frame = crate::timing::frame_time_ns(0x181, &[0xAA; 8], 1_000_000) as f64;
        assert!((bus.load() - 100.0 * per_frame / 1e9).abs() < 1e-9);
        assert_eq!(bus.stats().frames, 100);
    }

    #[test]
    fn a_bus_off_endpoint_neither_sends_nor_receives() {
        let mut bus = VirtualBus::new(1_000_000);
        let (a, b) = (bus.attach(), bus.attach());
        bus.set_bus_off(b, true);
        bus.send(b, f(0x1));
        bus.send(a, f(0x2));
        bus.advance(1_000_000, false);
        assert!(bus.recv(b).is_none());
        assert!(bus.recv(a).is_none());
        assert_eq!(bus.stats().frames, 1);
    }
}
