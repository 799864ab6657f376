//! Workloads for the firmware budget: `budget size`, or `budget WORKLOAD N` under callgrind
//! (`tools/budget` runs them and divides the instruction counts). The workloads are
//! `myohand_device::budget`'s, which the PIL image runs on the emulated Cortex-M4F too.
//!
//! Workloads: `none` (set-up only, the baseline), `tick` (N idle 1 ms ticks, operational,
//! master heartbeat watched, TPDOs on), `sdo` (N expedited SDO reads and writes, half each),
//! `control` (N control ticks of node and hand application together, closing).

use myohand_device::budget::{Bench, NullNvm, Workload};
use myohand_device::hand::Hand;
use myohand_device::Node;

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
    let mut bench = Bench::new();
    if let Some(w) = Workload::ALL.into_iter().find(|w| w.name() == what) {
        for _ in 0..n {
            bench.run(w);
        }
    }
    println!("{what} {n} {}", bench.sink);
}
