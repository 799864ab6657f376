//! Heartbeat producer (0x1017) and consumer (0x1016), CiA 301 7.2.8.3.

/// Heartbeat producer: one frame every `period_ms`, retimed when the period changes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Producer {
    next_us: Option<u64>,
    period_us: u64,
}

impl Producer {
    /// (Re)starts with a period; 0 stops the heartbeat.
    pub fn configure(&mut self, now_us: u64, period_ms: u16) {
        self.period_us = period_ms as u64 * 1000;
        self.next_us = (period_ms != 0).then(|| now_us + self.period_us);
    }

    /// True when a heartbeat is due now; schedules the next one.
    pub fn due(&mut self, now_us: u64) -> bool {
        match self.next_us {
            Some(t) if now_us >= t => {
                // Keep the rhythm; if the node was not serviced for a whole period, restart it.
                let next = t + self.period_us;
                self.next_us = Some(if next <= now_us { now_us + self.period_us } else { next });
                true
            }
            _ => false,
        }
    }

    pub fn deadline_us(&self) -> Option<u64> {
        self.next_us
    }
}

/// State of one watched node.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Watch {
    /// Entry off (node 0 or time 0).
    #[default]
    Off,
    /// Configured; monitoring starts at the first heartbeat.
    Waiting,
    /// Heartbeats arriving; the last one at this time.
    Alive { last_us: u64 },
    /// The heartbeat stopped.
    Lost,
}

/// What a consumer saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConsumerEvent {
    Lost { node: u8 },
    Resumed { node: u8 },
    Boot { node: u8 },
}

/// One consumer entry (0x1016 sub n).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Consumer {
    pub node: u8,
    pub time_ms: u16,
    pub watch: Watch,
}

impl Consumer {
    /// From the 0x1016 word: node id in bits 23-16, time in 15-0.
    pub fn from_word(word: u32) -> Consumer {
        let node = ((word >> 16) & 0x7F) as u8;
        let time_ms = (word & 0xFFFF) as u16;
        let watch = if node != 0 && time_ms != 0 { Watch::Waiting } else { Watch::Off };
        Consumer { node, time_ms, watch }
    }

    /// A heartbeat (or boot-up, state 0) from `node`.
    pub fn on_heartbeat(&mut self, now_us: u64, node: u8, state: u8) -> Option<ConsumerEvent> {
        if self.watch == Watch::Off || node != self.node {
            return None;
        }
        let was_lost = self.watch == Watch::Lost;
        self.watch = Watch::Alive { last_us: now_us };
        if state == 0 {
            Some(ConsumerEvent::Boot { node })
        } else if was_lost {
            Some(ConsumerEvent::Resumed { node })
        } else {
            None
        }
    }

    /// Declares the node lost once its time has passed with no heartbeat.
    pub fn check(&mut self, now_us: u64) -> Option<ConsumerEvent> {
        if let Watch::Alive { last_us } = self.watch {
            if now_us > last_us + self.time_ms as u64 * 1000 {
                self.watch = Watch::Lost;
                return Some(ConsumerEvent::Lost { node: self.node });
            }
        }
        None
    }

    pub fn deadline_us(&self) -> Option<u64> {
        match self.watch {
            Watch::Alive { last_us } => Some(last_us + self.time_ms as u64 * 1000 + 1),
            _ => None,
        }
    }
}
