//! The simulated hand's real-time loop on the shared bus abstraction: the in-process hub in
//! real time, with the fault middleware taking the hand's controller bus-off and back.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use myohand_bus::canbus::{CanBus, Hub, Port};
use myohand_bus::fault::{Faults, Faulty};
use myohand_device::{CanFrame, RamNvm};
use myohand_sim::serve::{run_on_bus, Options};

fn opts() -> Options {
    Options::hand(16, 4242)
}

/// Frames with this id seen by `port` within `ms`.
fn count(port: &mut Port, id: u16, ms: u64) -> (usize, Vec<CanFrame>) {
    let end = Instant::now() + Duration::from_millis(ms);
    let mut all = vec![];
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Some(r) = port.recv(left).unwrap() {
            all.extend(r.frame().copied());
        }
    }
    (all.iter().filter(|f| f.id() == id).count(), all)
}

#[test]
fn the_hand_serves_sdo_on_a_hub_and_falls_silent_while_bus_off() {
    let hub = Hub::new(1_000_000);
    let mut master = hub.port();
    let hand_port = Faulty::new(hub.port(), Faults::default());
    let ctl = hand_port.control();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let hand = std::thread::spawn(move || run_on_bus::<_, _, Port>(&opts(), RamNvm::default(), hand_port, None, s));

    let (boots, _) = count(&mut master, 0x710, 300);
    assert_eq!(boots, 1, "boot-up");
    // Heartbeat every 100 ms (0x1017 written by SDO), then read the serial number.
    master.send(&CanFrame::new(0x610, &[0x2B, 0x17, 0x10, 0, 100, 0, 0, 0]).unwrap()).unwrap();
    master.send(&CanFrame::new(0x610, &[0x40, 0x18, 0x10, 4, 0, 0, 0, 0]).unwrap()).unwrap();
    let (_, frames) = count(&mut master, 0, 300);
    let answers: Vec<&CanFrame> = frames.iter().filter(|f| f.id() == 0x590).collect();
    assert_eq!(answers[0].data(), &[0x60, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(&answers[1].data()[..4], &[0x43, 0x18, 0x10, 4]);
    assert_eq!(u32::from_le_bytes(answers[1].data()[4..8].try_into().unwrap()), 4242);
    let (beats, _) = count(&mut master, 0x710, 1000);
    assert!((6..=13).contains(&beats), "{beats} heartbeats in 1 s (100 ms, give or take a loaded machine)");

    ctl.set_bus_off(true);
    // A frame the hand's thread was sending at the switch may still arrive: let it pass.
    count(&mut master, 0x710, 50);
    let (beats, _) = count(&mut master, 0x710, 500);
    assert_eq!(beats, 0, "a bus-off controller sends nothing");
    ctl.set_bus_off(false);
    let (beats, _) = count(&mut master, 0x710, 500);
    assert!(beats >= 3, "back after the restart: {beats}");

    stop.store(true, Ordering::SeqCst);
    let (served, _) = hand.join().unwrap().unwrap();
    assert!(served.frames > 20);
}
