//! Any frames, in any state, with the hand application attached and ticking: no panic, the
//! dictionary only ever holds valid values, every SDO request gets one answer (block
//! sub-block segments: at most one ack) or, for a frame that is not a request (wrong
//! length), silence; the status stays consistent with the faults and the drive with the
//! rules they set; locked entries never change while the hand is locked, and nothing reaches
//! the parameter memory without the key.
//!
//! Volume: `MYOHAND_ROBUST_CASES` cases of 1-59 frames (2,000 by default, about 60,000
//! frames); the test command runs 35,000 in release (about a million frames), BENCHMARKS.md
//! quotes a run of 700,000 (about 20 million).

mod common;
use common::*;
use myohand_device::hand::{Drive, Hand, HandHooks, Sensors};
use myohand_device::storage::{pages, Group, PAGE_SIZE};
use myohand_device::CanFrame;
use myohand_od::table::{fault, state, FACTORY_KEY, RESTORE_SIGNATURE, STORE_SIGNATURE};
use proptest::prelude::*;

fn frame() -> impl Strategy<Value = (u16, Vec<u8>)> {
    let id = prop_oneof![
        Just(0u16),
        Just(0x080),
        Just(SDO_RX),
        Just(0x210),
        Just(0x310),
        Just(0x701),
        Just(0x7E5),
        0u16..0x800,
    ];
    (id, proptest::collection::vec(any::<u8>(), 0..=8))
}

fn sdo_biased() -> impl Strategy<Value = (u16, Vec<u8>)> {
    // Valid command specifiers at plausible addresses, with random payloads; now and then the
    // right key, so that both the locked and the unlocked hand are exercised.
    let cs = prop_oneof![
        Just(0x40u8),
        Just(0x23),
        Just(0x2B),
        Just(0x2F),
        Just(0x22),
        Just(0x21),
        Just(0x00),
        Just(0x60),
        Just(0xC6),
        Just(0xA4),
        Just(0xA3),
        Just(0x80),
        any::<u8>()
    ];
    let index = prop_oneof![
        Just(0x2000u16),
        Just(0x2100),
        Just(0x2600),
        Just(0x2800),
        Just(0x2F00),
        Just(0x2F01),
        Just(0x1003),
        Just(0x1010),
        Just(0x1011),
        Just(0x1A00),
        Just(0x1600),
        Just(0x1800),
        Just(0x1016),
        Just(0x1017),
        any::<u16>()
    ];
    let data = prop_oneof![
        6 => any::<[u8; 4]>(),
        1 => Just(FACTORY_KEY.to_le_bytes()),
        1 => Just(STORE_SIGNATURE.to_le_bytes()),
        1 => Just(RESTORE_SIGNATURE.to_le_bytes()),
    ];
    (cs, index, 0u8..12, data)
        .prop_map(|(c, i, s, d)| (SDO_RX, vec![c, i as u8, (i >> 8) as u8, s, d[0], d[1], d[2], d[3]]))
}

/// The hand on the bench: the node with the application's hooks, and a plant simple enough
/// to stay plausible (the finger moves with the drive; a little no-load current).
struct Hw {
    bench: Bench<HandHooks>,
    hand: Hand,
    finger_deg: f32,
}

impl Hw {
    fn new() -> Hw {
        let bench = Bench::with_hooks(HandHooks);
        let hand = Hand::new(&bench.node);
        Hw { bench, hand, finger_deg: 87.0 }
    }

    /// Events to the application, then one control tick.
    fn tick(&mut self) -> Drive {
        let b = &mut self.bench;
        for e in std::mem::take(&mut b.events) {
            self.hand.on_event(b.now_us, &e, &mut b.node);
        }
        let sensors = Sensors {
            current_counts: 3,
            battery_counts: 850,
            finger_counts: ((self.finger_deg - 40.0) / 0.1) as u16,
            thumb_counts: 50,
            temperature_counts: 43,
            emg_close: 0,
            emg_open: 0,
            tripped: false,
        };
        let drive = self.hand.tick(b.now_us, &sensors, &mut b.node);
        let duty = drive.duty_permille;
        self.finger_deg = (self.finger_deg - duty as f32 / 1000.0 * 0.16).clamp(43.0, 87.3);
        b.drain();
        drive
    }
}

fn all_values_valid(b: &Bench<HandHooks>) -> Result<(), TestCaseError> {
    for e in myohand_od::entries() {
        // Write-only entries are triggers (keys, the statistics reset), not values.
        if e.sub.data_type.size_bytes().is_some() && e.sub.access.readable() {
            let v = b.node.values().signed(&e);
            prop_assert!(e.check_raw(v).is_ok(), "0x{:04X}:{} = {v}", e.index(), e.subindex());
        }
    }
    Ok(())
}

/// The values of every entry the key protects.
fn locked_values(b: &Bench<HandHooks>) -> Vec<(u16, u8, u32)> {
    myohand_od::entries()
        .filter(|e| e.sub.needs_unlock() && e.sub.access.readable())
        .map(|e| (e.index(), e.subindex(), b.node.values().get(&e)))
        .collect()
}

/// The communication, application and LSS records in memory, and which of them wait for a
/// commit (the persistent group, the hand's own statistics, the hand writes itself).
fn stored_settings(b: &mut Bench<HandHooks>) -> (Vec<u8>, u8) {
    let (first, count) = pages(Group::Lss);
    let end = (first + count) * PAGE_SIZE;
    let settings = Group::Communication.bit() | Group::Application.bit() | Group::Lss.bit();
    (b.node.storage().device.bytes[..end].to_vec(), b.node.storage().pending() & settings)
}

/// Frames sent so far by this process; with `MYOHAND_ROBUST_COUNT=FILE` the count is written
/// there after every case (the figure BENCHMARKS.md quotes).
static FRAMES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn count(frames: usize) {
    let n = FRAMES.fetch_add(frames as u64, std::sync::atomic::Ordering::Relaxed) + frames as u64;
    if let Ok(path) = std::env::var("MYOHAND_ROBUST_COUNT") {
        let _ = std::fs::write(path, n.to_string());
    }
}

fn cases() -> u32 {
    std::env::var("MYOHAND_ROBUST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2_000)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn any_frames_in_any_state_keep_the_hand_consistent_and_the_locked_settings_unchanged(
        unlocked in any::<bool>(),
        start_state in 0u8..3,
        frames in proptest::collection::vec(prop_oneof![3 => frame(), 2 => sdo_biased()], 1..60),
        ticks in proptest::collection::vec(0u64..3000, 60),
    ) {
        count(frames.len());
        let mut hw = Hw::new();
        if unlocked { hw.bench.unlock(); }
        match start_state { 1 => hw.bench.nmt(0x01), 2 => hw.bench.nmt(0x02), _ => {} }
        hw.tick();
        for ((id, data), dt) in frames.iter().zip(ticks.iter()) {
            let b = &mut hw.bench;
            let was_locked = !b.node.unlocked();
            let (locked_before, stored_before) = (locked_values(b), stored_settings(b));
            let busy = b.node.sdo_busy();
            b.take_sent();
            let f = CanFrame::new(*id, data).unwrap();
            b.node.handle_frame(b.now_us, &f, &mut HandHooks);
            b.drain();
            let answers = b.sent.iter().filter(|f| f.id() == SDO_TX).count();
            if *id == SDO_RX && b.node.state() != myohand_device::nmt::NmtState::Stopped && b.node.node_id() == ID {
                if data.len() != 8 {
                    prop_assert_eq!(answers, 0, "no answer to a non-request");
                } else if !busy && data[0] >> 5 != 4 {
                    // Idle server, a request other than an abort: exactly one answer (a block
                    // upload start may send a sub-block, which needs a transfer first).
                    prop_assert_eq!(answers, 1, "{:02X?}", data);
                } else {
                    prop_assert!(answers <= 127 + 1);
                }
            }
            // Still locked after the frame (no right key came): nothing protected changed,
            // and no setting reached the memory.
            if was_locked && !b.node.unlocked() {
                prop_assert_eq!(&locked_values(b), &locked_before, "a locked entry changed by {:03X} {:02X?}", id, data);
                let (bytes, pending) = stored_settings(b);
                prop_assert!(bytes == stored_before.0, "stored without the key by {:03X} {:02X?}", id, data);
                prop_assert!(pending & !stored_before.1 == 0, "staged without the key by {:03X} {:02X?}", id, data);
            }
            b.now_us += dt;
            b.node.handle_timeout(b.now_us);
            b.drain();
            let drive = hw.tick();
            all_values_valid(&hw.bench)?;
            // The status agrees with the faults, and the drive with the rules they set.
            let (st, faults) = (hw.bench.node.of::<0x2001, 1>() as u8, hw.bench.node.of::<0x2001, 9>());
            if faults & !(fault::STALL | fault::MASTER_LOST) != 0 || faults & fault::MASTER_LOST != 0 {
                prop_assert!(st == state::FAULT || st == state::OPENING, "state {st} with faults {faults:x}");
            }
            prop_assert_eq!(faults, hw.hand.faults());
            prop_assert!(hw.hand.drive_is_safe(&drive), "faults {:x}", faults);
        }
    }
}
