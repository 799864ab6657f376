//! The in-process bus and the whole simulated hand, side by side with their goals:
//! frames per second through an endpoint pair (goal >= 1 M/s), and the real-time factor of
//! the simulated hand with a master at 1 kHz control (goal >= 1,000x). A bench binary that
//! prints its figures (run: `cargo bench -p myohand-sim --bench bus`).

use std::time::Instant;

use myohand_bus::virtual_bus::VirtualBus;
use myohand_device::{CanFrame, RamNvm};
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::{Master, Sim};

fn bus_throughput() -> f64 {
    // A bit rate high enough that the bus model, not the modelled wire, is the limit.
    let mut bus = VirtualBus::new(1_000_000_000);
    let (a, b) = (bus.attach(), bus.attach());
    let f = CanFrame::new(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    let n = 2_000_000u64;
    let start = Instant::now();
    let mut got = 0u64;
    for i in 0..n {
        bus.send(a, f);
        bus.advance((i + 1) * 1_000, false);
        while bus.recv(b).is_some() {
            got += 1;
        }
    }
    assert_eq!(got, n);
    n as f64 / start.elapsed().as_secs_f64()
}

fn real_time_factor() -> f64 {
    let mut sim = Sim::new(1_000_000);
    let hand = sim.add(Box::new(SimHand::new(16, RamNvm::default(), PlantParams::default(), 1)));
    let master = sim.add(Box::new(Master::new(1, Some(100))));
    sim.get::<Master>(master).unwrap().send_at(0, CanFrame::new(0, &[0x01, 16]).unwrap());
    let seconds = 20u64;
    let start = Instant::now();
    for s in 0..seconds * 10 {
        // A master streaming grip commands every 100 ms: close and open, 2 s each.
        let code = if (s / 20) % 2 == 0 { 2 } else { 1 };
        let t = s * 100_000;
        sim.get::<Master>(master)
            .unwrap()
            .send_at(t, CanFrame::new(rpdo1_cob_id(16), &GripCommand::new(code).encode()).unwrap());
        sim.run_until(t + 100_000);
    }
    let wall = start.elapsed().as_secs_f64();
    let h = sim.get::<SimHand<RamNvm>>(hand).unwrap();
    assert!(h.node.of::<0x2700, 1>() >= 4, "the hand did grip cycles");
    seconds as f64 / wall
}

fn main() {
    let fps = bus_throughput();
    println!("in-process bus: {:.2} M frames/s through an endpoint pair (goal 1 M/s: {:.1}x)", fps / 1e6, fps / 1e6);
    let rtf = real_time_factor();
    println!(
        "simulated hand + master, 1 kHz control, 20 s of use: real-time factor {rtf:.0}x (goal 1,000x: {:.2} of it)",
        rtf / 1000.0
    );
}
