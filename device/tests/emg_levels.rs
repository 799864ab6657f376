//! The patient's EMG on the bus (issue 16, item 1): 0x2002 holds both channels' levels, the
//! command they make and which are above their dead zones, and TPDO4 carries them every
//! 10 ms once a fitting tool switches it on by CiA 301's PDO configuration. The expected
//! figures are worked out by hand from the tuning set here, not by the firmware's code.

mod common;

use common::{Bench, ID};
use myohand_device::hand::{Hand, HandHooks, Sensors};
use myohand_device::CanFrame;

const TPDO4: u16 = 0x480 + ID as u16;

/// The hand on the bench, started, its EMG tuned: dead zones 80, full scales 600 (close) and
/// 500 (open), linear response, electrodes as wired.
fn hand(swap: bool) -> (Bench<HandHooks>, Hand) {
    let mut b = Bench::with_hooks(HandHooks);
    let hand = Hand::new(&b.node);
    b.write_u32(0x2F00, 1, myohand_od::table::FACTORY_KEY).unwrap();
    for (sub, v) in [(2, 80u16), (3, 80), (4, 600), (5, 500)] {
        b.write_u16(0x2200, sub, v).unwrap();
    }
    b.write_u8(0x2200, 6, 0).unwrap();
    b.write_u8(0x2200, 7, u8::from(swap)).unwrap();
    b.rx(0, &[0x01, ID]);
    b.sent.clear();
    (b, hand)
}

/// `ms` control ticks of 1 ms with these EMG levels; the TPDO4 frames sent meanwhile.
fn run(b: &mut Bench<HandHooks>, hand: &mut Hand, close: u16, open: u16, ms: u64) -> Vec<CanFrame> {
    let sensors = Sensors {
        current_counts: 3,
        battery_counts: 850,
        finger_counts: 470,
        thumb_counts: 50,
        temperature_counts: 43,
        emg_close: close,
        emg_open: open,
        tripped: false,
    };
    let mut frames = vec![];
    for _ in 0..ms {
        b.now_us += 1000;
        b.node.handle_timeout(b.now_us);
        b.drain();
        for e in std::mem::take(&mut b.events) {
            hand.on_event(b.now_us, &e, &mut b.node);
        }
        hand.tick(b.now_us, &sensors, &mut b.node);
        b.drain();
        frames.extend(b.sent.drain(..).filter(|f| f.id() == TPDO4));
    }
    frames
}

#[test]
fn the_levels_the_command_and_the_flags_are_in_0x2002() {
    let (mut b, mut hand) = hand(false);
    run(&mut b, &mut hand, 340, 100, 3);
    // Close: (340 - 80) / (600 - 80) = 500 per mille; open: (100 - 80) / (500 - 80) = 47;
    // the stronger closes. Both above their dead zones: a co-contraction.
    assert_eq!(b.read_u32(0x2002, 1), 340);
    assert_eq!(b.read_u32(0x2002, 2), 100);
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, 500);
    assert_eq!(b.read_u32(0x2002, 4), 0b111);
    run(&mut b, &mut hand, 60, 300, 3);
    // Only the open channel: (300 - 80) / 420 = 523 per mille, opening.
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, -523);
    assert_eq!(b.read_u32(0x2002, 4), 0b010);
}

#[test]
fn swapped_electrodes_show_each_channel_where_it_acts() {
    let (mut b, mut hand) = hand(true);
    run(&mut b, &mut hand, 340, 100, 3);
    // The wire on the close input is the open site now: open 340, close 100.
    assert_eq!((b.read_u32(0x2002, 1), b.read_u32(0x2002, 2)), (100, 340));
    // Close (100 - 80) / 520 = 38, open (340 - 80) / 420 = 619: opening.
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, -619);
}

#[test]
fn tpdo4_is_off_by_default_and_sends_every_10_ms_once_switched_on() {
    let (mut b, mut hand) = hand(false);
    assert!(run(&mut b, &mut hand, 340, 100, 100).is_empty(), "TPDO4 is off by default");
    // A fitting tool switches it on: its COB-ID without bit 31 (CiA 301 7.5.2.35).
    b.write_u32(0x1803, 1, TPDO4 as u32).unwrap();
    let frames = run(&mut b, &mut hand, 340, 100, 100);
    assert!((9..=11).contains(&frames.len()), "every 10 ms: {} frames in 100 ms", frames.len());
    // Little-endian, in the mapping's order: close 340, open 100, command +500, flags 7.
    assert_eq!(frames.last().unwrap().data(), &[0x54, 0x01, 0x64, 0x00, 0xF4, 0x01, 0x07]);
    // Real EMG changes at every tick: the inhibit time keeps it to one frame per 10 ms
    // still, not one per change (1 kHz: 13 % of a 1 Mbit/s bus).
    let noisy: usize = (0..100u16).map(|i| run(&mut b, &mut hand, 340 + i % 7, 100 + i % 3, 1).len()).sum();
    assert!((9..=11).contains(&noisy), "every 10 ms with changing levels: {noisy} frames in 100 ms");
    b.write_u32(0x1803, 1, 0x8000_0000 | TPDO4 as u32).unwrap();
    assert!(run(&mut b, &mut hand, 340, 100, 50).is_empty(), "and off again");
}

#[test]
fn the_controller_format_chosen_in_0x2200_8_makes_the_command() {
    // One site: a moderate contraction (between the dead zone and 600) opens at full speed,
    // a strong one closes; the open input is ignored.
    let (mut b, mut hand) = hand(false);
    b.write_u8(0x2200, 8, 1).unwrap();
    run(&mut b, &mut hand, 300, 900, 2);
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, -1000);
    run(&mut b, &mut hand, 700, 0, 2);
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, 1000);
    // First wins: the close site started, so a stronger open contraction does not reverse
    // the hand until the close site relaxes (the state is kept from tick to tick).
    b.write_u8(0x2200, 8, 2).unwrap();
    run(&mut b, &mut hand, 0, 0, 2);
    run(&mut b, &mut hand, 340, 0, 2);
    run(&mut b, &mut hand, 340, 500, 2);
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, 500, "close keeps it: (340 - 80) / 520");
    run(&mut b, &mut hand, 0, 500, 2);
    assert_eq!(b.read_u32(0x2002, 3) as u16 as i16, -1000, "then open takes over");
    // A format the dictionary does not declare is refused, and the last one stays.
    assert_eq!(b.write_u8(0x2200, 8, 3), Err(0x0609_0031));
    assert_eq!(b.read_u32(0x2200, 8), 2);
}
