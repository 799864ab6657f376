//! Heartbeat producer (0x1017) and consumer (0x1016), CiA 301 7.2.8.3, and the error
//! behaviour on a lost heartbeat (0x1029:1, CiA 301 7.5.2.32).

use myohand_wire::nmt::NmtState;

use crate::abort::AbortCode;
use crate::values::Values;

/// The consumer entries of 0x1016.
pub const CONSUMERS: usize = 4;
/// The value slots of 0x1016 subs 1-4, consecutive in the dictionary's order (checked when
/// built).
const FIRST: usize = myohand_od::ordinal(0x1016, 1);
const _: () = assert!(myohand_od::ordinal(0x1016, CONSUMERS as u8) == FIRST + CONSUMERS - 1);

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

/// What the consumers ask of the node on a heartbeat event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Verdict {
    pub event: ConsumerEvent,
    /// The communication error is active (raise it on `Lost`) or gone (clear it).
    pub error_active: bool,
    /// The NMT state the error behaviour (0x1029:1) asks for, if a change.
    pub enter: Option<NmtState>,
}

/// The heartbeat consumer service: the four watched nodes of 0x1016 and the error
/// behaviour 0x1029:1 (0 pre-operational from operational, 1 no change, 2 stopped).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Consumers {
    entries: [Consumer; CONSUMERS],
}

impl Consumers {
    /// Every entry from the dictionary's 0x1016 (at boot).
    pub fn configure(&mut self, values: &Values) {
        for (i, c) in self.entries.iter_mut().enumerate() {
            *c = Consumer::from_word(values.slot(FIRST + i));
        }
    }

    /// One entry written (sub 1-4).
    pub fn set(&mut self, sub: u8, word: u32) {
        if let Some(c) = self.entries.get_mut((sub as usize).wrapping_sub(1)) {
            *c = Consumer::from_word(word);
        }
    }

    /// Whether the master (the node of sub 1) is being watched: its heartbeat heard and not
    /// lost. While it is, the guards stay on (docs/safety.md).
    pub fn master_watched(&self) -> bool {
        matches!(self.entries[0].watch, Watch::Alive { .. })
    }

    /// A write of `word` to 0x1016 `sub`: refused when another active entry watches the
    /// same node (CiA 301: parameter incompatible).
    pub fn check_write(values: &Values, sub: u8, word: u32) -> Result<(), AbortCode> {
        let c = Consumer::from_word(word);
        let dup = (1..=CONSUMERS as u8).filter(|&s| s != sub).any(|s| {
            let o = Consumer::from_word(values.slot(FIRST + s as usize - 1));
            o.node != 0 && o.time_ms != 0 && o.node == c.node
        });
        if c.node != 0 && c.time_ms != 0 && dup {
            Err(AbortCode::PARAMETER_INCOMPATIBLE)
        } else {
            Ok(())
        }
    }

    fn verdict(&self, event: ConsumerEvent, behaviour: u32, state: NmtState) -> Verdict {
        let error_active = self.entries.iter().any(|c| c.watch == Watch::Lost);
        let enter = match (event, behaviour) {
            (ConsumerEvent::Lost { .. }, 0) if state == NmtState::Operational => Some(NmtState::PreOperational),
            (ConsumerEvent::Lost { .. }, 2) => Some(NmtState::Stopped),
            _ => None,
        };
        Verdict { event, error_active, enter }
    }

    /// A heartbeat (or boot-up) from `node`; `behaviour` is 0x1029:1, `state` the node's.
    pub fn on_heartbeat(
        &mut self,
        now_us: u64,
        node: u8,
        heartbeat_state: u8,
        behaviour: u32,
        state: NmtState,
    ) -> heapless::Vec<Verdict, CONSUMERS> {
        let mut out = heapless::Vec::new();
        for i in 0..CONSUMERS {
            if let Some(ev) = self.entries[i].on_heartbeat(now_us, node, heartbeat_state) {
                let _ = out.push(self.verdict(ev, behaviour, state));
            }
        }
        out
    }

    /// The watched nodes whose time passed by `now_us`.
    pub fn check(&mut self, now_us: u64, behaviour: u32, state: NmtState) -> heapless::Vec<Verdict, CONSUMERS> {
        let mut out = heapless::Vec::new();
        for i in 0..CONSUMERS {
            if let Some(ev) = self.entries[i].check(now_us) {
                let _ = out.push(self.verdict(ev, behaviour, state));
            }
        }
        out
    }

    pub fn deadline_us(&self) -> Option<u64> {
        self.entries.iter().filter_map(Consumer::deadline_us).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1000;

    fn watching(entries: &[(u8, u8, u16)]) -> (Values, Consumers) {
        let mut v = Values::defaults(5);
        for &(sub, node, ms) in entries {
            v.set_at(0x1016, sub, (node as u32) << 16 | ms as u32).unwrap();
        }
        let mut c = Consumers::default();
        c.configure(&v);
        (v, c)
    }

    #[test]
    fn a_lost_master_moves_the_node_as_0x1029_says() {
        for (behaviour, state, enter) in [
            (0, NmtState::Operational, Some(NmtState::PreOperational)),
            (0, NmtState::PreOperational, None),
            (1, NmtState::Operational, None),
            (2, NmtState::Operational, Some(NmtState::Stopped)),
            (2, NmtState::PreOperational, Some(NmtState::Stopped)),
        ] {
            let (_, mut c) = watching(&[(1, 1, 100)]);
            assert!(c.check(10 * MS, behaviour, state).is_empty(), "not watched before the first heartbeat");
            assert!(c.on_heartbeat(0, 1, 5, behaviour, state).is_empty(), "a heartbeat of a node alive");
            assert!(c.check(100 * MS, behaviour, state).is_empty(), "on time");
            let lost = c.check(100 * MS + 1, behaviour, state);
            assert_eq!(
                lost.as_slice(),
                [Verdict { event: ConsumerEvent::Lost { node: 1 }, error_active: true, enter }],
                "0x1029:1 = {behaviour} in {state:?}"
            );
            assert!(c.check(500 * MS, behaviour, state).is_empty(), "once");
        }
    }

    #[test]
    fn the_error_clears_only_when_no_watched_node_is_lost() {
        let (_, mut c) = watching(&[(1, 1, 100), (2, 2, 100)]);
        c.on_heartbeat(0, 1, 5, 1, NmtState::Operational);
        c.on_heartbeat(0, 2, 5, 1, NmtState::Operational);
        assert_eq!(c.check(200 * MS, 1, NmtState::Operational).len(), 2);
        let one = c.on_heartbeat(210 * MS, 1, 5, 1, NmtState::Operational);
        assert_eq!(one[0], Verdict { event: ConsumerEvent::Resumed { node: 1 }, error_active: true, enter: None });
        let boot = c.on_heartbeat(220 * MS, 2, 0, 1, NmtState::Operational);
        assert_eq!(boot[0], Verdict { event: ConsumerEvent::Boot { node: 2 }, error_active: false, enter: None });
        assert_eq!(c.deadline_us(), Some(310 * MS + 1));
    }

    #[test]
    fn two_entries_cannot_watch_one_node() {
        let (v, _) = watching(&[(1, 1, 100)]);
        assert_eq!(Consumers::check_write(&v, 2, 1 << 16 | 50), Err(AbortCode::PARAMETER_INCOMPATIBLE));
        assert_eq!(Consumers::check_write(&v, 1, 1 << 16 | 50), Ok(()), "the same entry retimed");
        assert_eq!(Consumers::check_write(&v, 2, 1 << 16), Ok(()), "time 0: off");
        assert_eq!(Consumers::check_write(&v, 2, 2 << 16 | 50), Ok(()));
    }
}
