//! Any frames, in any state: no panic, the dictionary only ever holds valid values, and
//! every SDO request gets one answer (block sub-block segments: at most one ack) or, for a
//! frame that is not a request (wrong length), silence.

mod common;
use common::*;
use myohand_device::CanFrame;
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
    // Valid command specifiers at plausible addresses, with random payloads.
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
        Just(0x2F00),
        Just(0x2F01),
        Just(0x1003),
        Just(0x1010),
        Just(0x1A00),
        Just(0x1600),
        Just(0x1800),
        Just(0x1016),
        Just(0x1017),
        any::<u16>()
    ];
    (cs, index, 0u8..12, any::<[u8; 4]>())
        .prop_map(|(c, i, s, d)| (SDO_RX, vec![c, i as u8, (i >> 8) as u8, s, d[0], d[1], d[2], d[3]]))
}

fn all_values_valid(b: &Bench) -> Result<(), TestCaseError> {
    for e in myohand_od::entries() {
        // Write-only entries are triggers (keys, the statistics reset), not values.
        if e.sub.data_type.size_bytes().is_some() && e.sub.access.readable() {
            let v = b.node.values().signed(&e);
            prop_assert!(e.check_raw(v).is_ok(), "0x{:04X}:{} = {v}", e.index(), e.subindex());
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(if std::env::var("MYOHAND_FUZZ").is_ok() { 200_000 } else { 2_000 }))]

    #[test]
    fn any_frames_in_any_state_keep_the_dictionary_valid(
        unlocked in any::<bool>(),
        start_state in 0u8..3,
        frames in proptest::collection::vec(prop_oneof![3 => frame(), 2 => sdo_biased()], 1..60),
        ticks in proptest::collection::vec(0u64..3000, 60),
    ) {
        let mut b = Bench::new();
        if unlocked { b.unlock(); }
        match start_state { 1 => b.nmt(0x01), 2 => b.nmt(0x02), _ => {} }
        for ((id, data), dt) in frames.iter().zip(ticks.iter()) {
            let busy = b.node_sdo_busy();
            b.take_sent();
            let f = CanFrame::new(*id, data).unwrap();
            b.node.handle_frame(b.now_us, &f, &mut ());
            b.drain();
            let answers = b.sent.iter().filter(|f| f.id() == SDO_TX).count();
            if *id == SDO_RX && b.node.state() != canopen_rs::nmt::NmtState::Stopped && b.node.node_id() == ID {
                if data.len() != 8 {
                    prop_assert_eq!(answers, 0, "no answer to a non-request");
                } else if !busy && data[0] >> 5 != 4 {
                    // Idle server, a request other than an abort: exactly one answer (a block
                    // upload start may send a sub-block, which needs a transfer first).
                    prop_assert_eq!(answers, 1, "{:02X?}", data);
                } else {
                    prop_assert!(answers <= myohand_device::sdo::BLOCK_SIZE as usize + 1);
                }
            }
            b.now_us += dt;
            b.node.handle_timeout(b.now_us);
            b.drain();
            all_values_valid(&b)?;
        }
    }
}

trait Busy {
    fn node_sdo_busy(&self) -> bool;
}
impl Busy for Bench {
    fn node_sdo_busy(&self) -> bool {
        self.node.sdo_busy()
    }
}
