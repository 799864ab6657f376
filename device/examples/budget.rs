//! Workloads for the firmware budget: `budget size`, or `budget WORKLOAD N` under callgrind
//! (`tools/budget` runs them and divides the instruction counts).
//!
//! Workloads: `none` (set-up only, the baseline), `tick` (N idle 1 ms ticks, operational,
//! master heartbeat watched, TPDOs on), `sdo` (N expedited SDO reads and writes, half each),
//! `control` (N control ticks of node and hand application together, closing).

use myohand_device::hand::{Hand, HandHooks, Sensors};
use myohand_device::storage::{NvmDevice, NvmError};
use myohand_device::{CanFrame, Node};
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};

/// Storage lives in flash, not RAM: measure the node without it.
struct NullNvm;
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

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map(String::as_str).unwrap_or("size");
    let n: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10_000);
    if what == "size" {
        println!("node_ram_bytes {}", std::mem::size_of::<Node<NullNvm>>());
        println!("values_bytes {}", std::mem::size_of::<myohand_device::values::Values>());
        println!("entries {}", myohand_od::ENTRY_COUNT);
        println!("hand_ram_bytes {}", std::mem::size_of::<Hand>());
        return;
    }
    let mut node = Node::new(16, NullNvm, 0);
    node.handle_frame(0, &CanFrame::new(0, &[0x01, 16]).unwrap(), &mut ());
    node.handle_frame(0, &CanFrame::new(0x701, &[0x05]).unwrap(), &mut ());
    while node.poll_transmit().is_some() {}
    while node.poll_event().is_some() {}
    let mut now = 0u64;
    let mut sink = 0usize;
    match what {
        "tick" => {
            for i in 0..n {
                now += 1000;
                if i % 100 == 0 {
                    node.handle_frame(now, &CanFrame::new(0x701, &[0x05]).unwrap(), &mut ());
                }
                node.handle_timeout(now);
                while let Some(f) = node.poll_transmit() {
                    sink += f.len();
                }
                while node.poll_event().is_some() {}
            }
        }
        "control" => {
            // The hand application at 1 kHz, closing (every stage runs: sensors, kinematics,
            // thermal, battery, stall, slew, current cap, status, statistics).
            let mut hand = Hand::new(&node);
            let cmd = GripCommand::new(myohand_od::table::command::CLOSE);
            let close = CanFrame::new(rpdo1_cob_id(16), &cmd.encode()).unwrap();
            for i in 0..n {
                now += 1000;
                if i % 50 == 0 {
                    node.handle_frame(now, &close, &mut HandHooks);
                    node.handle_frame(now, &CanFrame::new(0x701, &[0x05]).unwrap(), &mut HandHooks);
                }
                node.handle_timeout(now);
                while let Some(e) = node.poll_event() {
                    hand.on_event(now, &e, &mut node);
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
                let d = hand.tick(now, &s, &mut node);
                sink += d.duty_permille as usize;
                while let Some(f) = node.poll_transmit() {
                    sink += f.len();
                }
            }
        }
        "sdo" => {
            use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest};
            let read = SdoRequest::InitiateUpload { at: Address::new(0x2100, 1) };
            let heartbeat = Expedited::sized(&1000u16.to_le_bytes()).unwrap();
            let write =
                SdoRequest::InitiateDownload { at: Address::new(0x1017, 0), download: Download::Expedited(heartbeat) };
            let (read, write) = (CanFrame::full(0x610, read.encode()), CanFrame::full(0x610, write.encode()));
            for i in 0..n {
                let f = if i % 2 == 0 { &read } else { &write };
                node.handle_frame(now, f, &mut ());
                while let Some(f) = node.poll_transmit() {
                    sink += f.len();
                }
                while node.poll_event().is_some() {}
            }
        }
        _ => {}
    }
    println!("{what} {n} {sink}");
}
