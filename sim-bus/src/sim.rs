//! A deterministic runner: sans-I/O devices on the virtual bus, driven in time order,
//! faster than real time. Frames are delivered at the instant their transmission ends;
//! devices answer at that instant and their answers contend for the bus from then on.

use myohand_device::{CanFrame, Node, NvmDevice};

use myohand_bus::virtual_bus::{EndpointId, VirtualBus};

/// Anything that sits on the bus: fed frames and time, drained of frames.
pub trait Device: std::any::Any {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame);
    fn handle_timeout(&mut self, now_us: u64);
    fn poll_transmit(&mut self) -> Option<CanFrame>;
    /// When `handle_timeout` must run next.
    fn poll_timeout(&self) -> Option<u64>;
}

/// A bare CANopen node (no hand application) as a device.
pub struct NodeDevice<D: NvmDevice> {
    pub node: Node<D>,
    pub events: Vec<myohand_device::Event>,
}

impl<D: NvmDevice> NodeDevice<D> {
    pub fn new(node: Node<D>) -> Self {
        NodeDevice { node, events: Vec::new() }
    }
    fn collect(&mut self) {
        while let Some(e) = self.node.poll_event() {
            self.events.push(e);
        }
    }
}

impl<D: NvmDevice + 'static> Device for NodeDevice<D> {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.node.handle_frame(now_us, frame, &mut ());
        self.node.handle_timeout(now_us);
        self.collect();
    }
    fn handle_timeout(&mut self, now_us: u64) {
        self.node.handle_timeout(now_us);
        self.collect();
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.node.poll_transmit()
    }
    fn poll_timeout(&self) -> Option<u64> {
        self.node.poll_timeout()
    }
}

/// A test probe: sends what it is given, records what it receives.
#[derive(Default)]
pub struct Probe {
    pub outbox: std::collections::VecDeque<CanFrame>,
    pub received: Vec<(u64, CanFrame)>,
}

impl Device for Probe {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.received.push((now_us, *frame));
    }
    fn handle_timeout(&mut self, _now_us: u64) {}
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.outbox.pop_front()
    }
    fn poll_timeout(&self) -> Option<u64> {
        None
    }
}

/// A minimal CANopen master for tests and tools: a heartbeat producer, an outbox of
/// frames to send at given times, and a log of what it received.
pub struct Master {
    pub node_id: u8,
    /// Heartbeat period; `None` stops it (a lost master).
    pub heartbeat_us: Option<u64>,
    next_hb_us: u64,
    pub outbox: std::collections::VecDeque<(u64, CanFrame)>,
    pub received: Vec<(u64, CanFrame)>,
    now_us: u64,
}

impl Master {
    pub fn new(node_id: u8, heartbeat_ms: Option<u64>) -> Master {
        Master {
            node_id,
            heartbeat_us: heartbeat_ms.map(|m| m * 1000),
            next_hb_us: 0,
            outbox: Default::default(),
            received: Vec::new(),
            now_us: 0,
        }
    }
    /// Queues a frame for `at_us` (or now if past).
    pub fn send_at(&mut self, at_us: u64, frame: CanFrame) {
        let pos = self.outbox.iter().position(|(t, _)| *t > at_us).unwrap_or(self.outbox.len());
        self.outbox.insert(pos, (at_us, frame));
    }
    pub fn frames_from(&self, id: u16) -> impl Iterator<Item = &(u64, CanFrame)> {
        self.received.iter().filter(move |(_, f)| f.id() == id)
    }
}

impl Device for Master {
    fn handle_frame(&mut self, now_us: u64, frame: &CanFrame) {
        self.received.push((now_us, *frame));
    }
    fn handle_timeout(&mut self, now_us: u64) {
        self.now_us = now_us;
        if let Some(p) = self.heartbeat_us {
            if now_us >= self.next_hb_us {
                let beat =
                    myohand_device::nmt::Heartbeat::new(self.node_id, myohand_device::nmt::NmtState::Operational);
                self.send_at(now_us, beat.to_frame());
                self.next_hb_us = now_us + p;
            }
        }
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        match self.outbox.front() {
            Some((t, _)) if *t <= self.now_us => self.outbox.pop_front().map(|(_, f)| f),
            _ => None,
        }
    }
    fn poll_timeout(&self) -> Option<u64> {
        let hb = self.heartbeat_us.map(|_| self.next_hb_us);
        let out = self.outbox.front().map(|(t, _)| *t);
        match (hb, out) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

struct Slot {
    ep: EndpointId,
    device: Box<dyn Device>,
    serviced_at_us: Option<u64>,
    /// Faults applied to what this device sends.
    faults: Option<myohand_bus::fault::Injector>,
    /// Delayed frames: (due time in us, frame).
    delayed: std::collections::VecDeque<(u64, CanFrame)>,
}

/// The simulation: a bus and its devices.
pub struct Sim {
    pub bus: VirtualBus,
    slots: Vec<Slot>,
}

impl Sim {
    pub fn new(bitrate: u32) -> Sim {
        Sim { bus: VirtualBus::new(bitrate), slots: Vec::new() }
    }

    /// Adds a device; returns its handle for [`Sim::device`].
    pub fn add(&mut self, device: Box<dyn Device>) -> usize {
        let ep = self.bus.attach();
        self.slots.push(Slot { ep, device, serviced_at_us: None, faults: None, delayed: Default::default() });
        self.slots.len() - 1
    }

    pub fn device(&mut self, handle: usize) -> &mut dyn Device {
        self.slots[handle].device.as_mut()
    }

    /// The device as its concrete type; `None` if it is another type.
    pub fn get<T: Device>(&mut self, handle: usize) -> Option<&mut T> {
        let d: &mut dyn std::any::Any = self.slots[handle].device.as_mut();
        d.downcast_mut::<T>()
    }

    pub fn now_us(&self) -> u64 {
        self.bus.now_ns() / 1000
    }

    /// The bus endpoint of a device (for bus-off and statistics).
    pub fn endpoint(&self, handle: usize) -> EndpointId {
        self.slots[handle].ep
    }

    /// Makes what a device sends faulty (see [`myohand_bus::fault`]).
    pub fn set_faults(&mut self, handle: usize, faults: myohand_bus::fault::Faults) {
        self.slots[handle].faults = Some(myohand_bus::fault::Injector::new(faults));
    }

    /// The injector of a device (its counters).
    pub fn injector(&self, handle: usize) -> Option<&myohand_bus::fault::Injector> {
        self.slots[handle].faults.as_ref()
    }

    /// Error frames seen on the bus (corrupted frames).
    pub fn error_frames(&self) -> u64 {
        self.slots.iter().filter_map(|s| s.faults.as_ref()).map(|f| f.corrupted).sum()
    }

    fn flush(&mut self) {
        let now = self.bus.now_ns() / 1000;
        for s in &mut self.slots {
            while let Some(f) = s.device.poll_transmit() {
                match s.faults.as_mut() {
                    None => self.bus.send(s.ep, f),
                    Some(inj) => {
                        let due = now + inj.faults.delay_us;
                        match inj.fate() {
                            myohand_bus::fault::Fate::Drop | myohand_bus::fault::Fate::Corrupt => {}
                            myohand_bus::fault::Fate::Deliver => s.delayed.push_back((due, f)),
                            myohand_bus::fault::Fate::Duplicate => {
                                s.delayed.push_back((due, f));
                                s.delayed.push_back((due, f));
                            }
                        }
                    }
                }
            }
            while let Some(&(due, f)) = s.delayed.front() {
                if due > now {
                    break;
                }
                s.delayed.pop_front();
                self.bus.send(s.ep, f);
            }
        }
    }

    fn device_deadline_ns(&self) -> Option<u64> {
        let delayed = self.slots.iter().filter_map(|s| s.delayed.front().map(|(t, _)| t * 1000)).min();
        let devices = self
            .slots
            .iter()
            .filter_map(|s| {
                let d = s.device.poll_timeout()?;
                // A deadline already serviced at this instant waits for time to pass.
                let d = match s.serviced_at_us {
                    Some(at) if d <= at => at + 1,
                    _ => d,
                };
                Some(d * 1000)
            })
            .min();
        match (delayed, devices) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Runs the simulation until `t_us`.
    pub fn run_until(&mut self, t_us: u64) {
        let t_ns = t_us * 1000;
        loop {
            self.flush();
            let next = [self.bus.next_event_ns(), self.device_deadline_ns(), Some(t_ns)]
                .into_iter()
                .flatten()
                .min()
                .unwrap_or(t_ns)
                .min(t_ns);
            let delivered = self.bus.advance(next, true);
            if delivered {
                for s in &mut self.slots {
                    while let Some((at_ns, f)) = self.bus.recv(s.ep) {
                        s.device.handle_frame(at_ns / 1000, &f);
                    }
                }
                continue;
            }
            let now_us = self.bus.now_ns() / 1000;
            let mut any = false;
            for s in &mut self.slots {
                if s.device.poll_timeout().is_some_and(|d| d <= now_us) && s.serviced_at_us != Some(now_us) {
                    s.device.handle_timeout(now_us);
                    s.serviced_at_us = Some(now_us);
                    any = true;
                }
            }
            self.flush();
            if !any && self.bus.now_ns() >= t_ns && self.bus.next_event_ns().is_none_or(|e| e > t_ns) {
                break;
            }
        }
    }
}

/// A babbling node: floods one identifier as fast as the bus lets it.
pub struct Babbler {
    pub frame: CanFrame,
    pub from_us: u64,
    pub until_us: u64,
    now_us: u64,
    /// One frame per wake-up (every 100 us: faster than a frame crosses a 1 Mbit/s bus).
    ready: bool,
}

impl Babbler {
    pub fn new(id: u16, from_us: u64, until_us: u64) -> Babbler {
        Babbler { frame: CanFrame::new(id, &[0xFF; 8]).expect("valid id"), from_us, until_us, now_us: 0, ready: false }
    }
}

impl Device for Babbler {
    fn handle_frame(&mut self, _now_us: u64, _frame: &CanFrame) {}
    fn handle_timeout(&mut self, now_us: u64) {
        self.now_us = now_us;
        self.ready = now_us >= self.from_us && now_us < self.until_us;
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        std::mem::take(&mut self.ready).then_some(self.frame)
    }
    fn poll_timeout(&self) -> Option<u64> {
        // Wake every 100 us while babbling: always a frame queued, so the bus stays saturated.
        if self.now_us < self.from_us {
            Some(self.from_us)
        } else if self.now_us < self.until_us {
            Some(self.now_us + 100)
        } else {
            None
        }
    }
}
