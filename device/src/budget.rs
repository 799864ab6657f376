//! The firmware budget's workloads, one code for both machines: `examples/budget` runs them
//! on the host under callgrind (`tools/budget`, x86-64 instructions) and the PIL image runs
//! them on the emulated Cortex-M4F (`myohand-pil`, Thumb-2 instructions under QEMU's
//! `-icount`), so the two figures are of the same work.
//!
//! - [`Workload::Tick`]: an idle 1 ms tick (operational, the master's heartbeat watched,
//!   TPDOs on), the node only;
//! - [`Workload::Sdo`]: a served expedited SDO frame, reads and writes in turn;
//! - [`Workload::Control`]: a control tick of node and hand application together, closing
//!   (every stage runs: sensors, kinematics, thermal, battery, stall, slew, current cap,
//!   status, statistics).

use crate::hand::{Hand, HandHooks, Sensors};
use crate::storage::{NvmDevice, NvmError};
use crate::{CanFrame, Node};
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Workload {
    Tick = 0,
    Sdo = 1,
    Control = 2,
}

impl Workload {
    pub const ALL: [Workload; 3] = [Workload::Tick, Workload::Sdo, Workload::Control];

    pub fn from_code(code: u64) -> Option<Workload> {
        Workload::ALL.get(code as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Workload::Tick => "tick",
            Workload::Sdo => "sdo",
            Workload::Control => "control",
        }
    }
}

/// Storage lives in flash, not RAM: the node is measured without it.
pub struct NullNvm;
impl NvmDevice for NullNvm {
    fn read(&mut self, _offset: usize, buf: &mut [u8]) -> Result<(), NvmError> {
        buf.fill(0xFF);
        Ok(())
    }
    fn erase(&mut self, _page: usize) -> Result<(), NvmError> {
        Ok(())
    }
    fn program(&mut self, _offset: usize, _data: &[u8]) -> Result<(), NvmError> {
        Ok(())
    }
}

/// A node (16) started and watching the master (1)'s heartbeat, with the hand application.
pub struct Bench {
    pub node: Node<NullNvm>,
    pub hand: Hand,
    now: u64,
    i: u32,
    /// The frames the workloads feed, built once: the master's heartbeat, a close command,
    /// an SDO read (0x2100:1) and write (0x1017).
    heartbeat: CanFrame,
    close: CanFrame,
    sdo: [CanFrame; 2],
    /// Folds every result in, so that nothing is optimised away.
    pub sink: usize,
}

impl Default for Bench {
    fn default() -> Bench {
        Bench::new()
    }
}

impl Bench {
    pub fn new() -> Bench {
        let mut node = Node::new(16, NullNvm, 0);
        node.handle_frame(0, &CanFrame::full_len(0, [0x01, 16]), &mut ());
        node.handle_frame(0, &CanFrame::full_len(0x701, [0x05]), &mut ());
        while node.poll_transmit().is_some() {}
        while node.poll_event().is_some() {}
        let hand = Hand::new(&node);
        let cmd = GripCommand::new(myohand_od::table::command::CLOSE);
        let close = CanFrame::new(rpdo1_cob_id(16), &cmd.encode()).expect("8 bytes");
        let read = CanFrame::full(0x610, SdoRequest::InitiateUpload { at: Address::new(0x2100, 1) }.encode());
        let heartbeat = Expedited::sized(&1000u16.to_le_bytes()).expect("2 bytes");
        let write =
            SdoRequest::InitiateDownload { at: Address::new(0x1017, 0), download: Download::Expedited(heartbeat) };
        let sdo = [read, CanFrame::full(0x610, write.encode())];
        Bench { node, hand, now: 0, i: 0, heartbeat: CanFrame::full_len(0x701, [0x05]), close, sdo, sink: 0 }
    }

    /// One run of `w`.
    pub fn run(&mut self, w: Workload) {
        let (i, node) = (self.i, &mut self.node);
        self.i = self.i.wrapping_add(1);
        match w {
            Workload::Tick => {
                self.now += 1000;
                if i % 100 == 0 {
                    node.handle_frame(self.now, &self.heartbeat, &mut ());
                }
                node.handle_timeout(self.now);
                while let Some(f) = node.poll_transmit() {
                    self.sink += f.len();
                }
                while node.poll_event().is_some() {}
            }
            Workload::Control => {
                self.now += 1000;
                if i % 50 == 0 {
                    node.handle_frame(self.now, &self.close, &mut HandHooks);
                    node.handle_frame(self.now, &self.heartbeat, &mut HandHooks);
                }
                node.handle_timeout(self.now);
                while let Some(e) = node.poll_event() {
                    self.hand.on_event(self.now, &e, node);
                }
                let finger = 800u16.saturating_sub((i % 400) as u16);
                let s = Sensors {
                    current_counts: 5 + (i % 7) as u16,
                    battery_counts: 850,
                    finger_counts: finger,
                    thumb_counts: 50,
                    temperature_counts: 43,
                    emg_close: 0,
                    emg_open: 0,
                    tripped: false,
                };
                let d = self.hand.tick(self.now, &s, node);
                self.sink = self.sink.wrapping_add(d.duty_permille as usize);
                while let Some(f) = node.poll_transmit() {
                    self.sink += f.len();
                }
            }
            Workload::Sdo => {
                node.handle_frame(self.now, &self.sdo[i as usize % 2], &mut ());
                while let Some(f) = node.poll_transmit() {
                    self.sink += f.len();
                }
                while node.poll_event().is_some() {}
            }
        }
    }
}
