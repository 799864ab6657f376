mod common;
use common::*;
use myohand_device::node::{Event, Hooks, Origin};
use myohand_device::values::Values;
use myohand_device::AbortCode;
use myohand_od::EntryRef;

#[test]
fn expedited_upload_reads_identity_and_heartbeat() {
    let mut b = Bench::new();
    assert_eq!(b.read_u32(0x1018, 1), myohand_od::table::VENDOR_ID);
    assert_eq!(b.read(0x1017, 0).unwrap(), 1000u16.to_le_bytes());
}

#[test]
fn unknown_object_and_unknown_subindex_have_their_own_codes() {
    let mut b = Bench::new();
    assert_eq!(b.read(0x5555, 0), Err(0x0602_0000));
    // canopen-rs bug 5: it answered 0x06020000 for an unknown subindex.
    assert_eq!(b.read(0x2100, 0x40), Err(0x0609_0011));
    assert_eq!(b.write_u8(0x2100, 0x40, 1), Err(0x0609_0011));
}

#[test]
fn read_only_and_write_only_are_refused() {
    let mut b = Bench::new();
    assert_eq!(b.write_u8(0x2001, 1, 3), Err(0x0601_0002));
    assert_eq!(b.write_u32(0x1000, 0, 1), Err(0x0601_0002));
    assert_eq!(b.read(0x2F00, 1), Err(0x0601_0001));
}

#[test]
fn lengths_must_match_the_entry() {
    let mut b = Bench::new();
    assert_eq!(b.write(0x1017, 0, &[1, 2, 3]), Err(0x0607_0012), "too long");
    // canopen-rs bug 5: a too-short write gave 0x06070012.
    assert_eq!(b.write(0x1017, 0, &[1]), Err(0x0607_0013), "too short");
    assert_eq!(b.read(0x1017, 0).unwrap(), 1000u16.to_le_bytes(), "nothing changed");
}

#[test]
fn values_out_of_the_entry_range_are_refused_high_and_low() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(b.write_u16(0x2100, 1, 60000), Err(0x0609_0031), "a force of 6000 N");
    assert_eq!(b.write_u16(0x2100, 3, 0), Err(0x0609_0032), "speed 0 below its minimum 1");
    assert_eq!(b.read(0x2100, 1).unwrap(), 400u16.to_le_bytes());
    b.write_u16(0x2100, 1, 450).unwrap();
    assert_eq!(b.read(0x2100, 1).unwrap(), 450u16.to_le_bytes());
}

#[test]
fn a_locked_entry_aborts_and_keeps_its_value_until_the_key_is_given() {
    let mut b = Bench::new();
    assert_eq!(b.write_u16(0x2100, 1, 450), Err(0x0800_0020));
    assert_eq!(b.read(0x2100, 1).unwrap(), 400u16.to_le_bytes());
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![0]);
    b.unlock();
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![1]);
    b.write_u16(0x2100, 1, 450).unwrap();
}

/// Issue 30, item 1: the unit's calibration is the manufacturer's. The prosthetist's key
/// does not open it (0x08000020, nothing changed); the manufacturer's does (0x2F00:2 reads
/// 2) and opens the prosthetist's settings too; a value outside the hardware's band is
/// refused with its code; 0x1010:4 stores it, 0x1010:1 does not, and restore-defaults
/// (0x1011:1) leaves it, across resets.
#[test]
fn the_calibration_needs_the_manufacturers_key_and_is_stored_apart() {
    use myohand_od::table::{band, MANUFACTURER_FACTORY_KEY, RESTORE_SIGNATURE, STORE_SIGNATURE};
    let mut b = Bench::new();
    let nominal = b.read_u32(0x2800, 4);
    assert_eq!(nominal, 345);
    b.unlock();
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![1]);
    assert_eq!(b.write_u16(0x2800, 4, 380), Err(0x0800_0020), "the prosthetist's key is not the manufacturer's");
    assert_eq!(b.write_u32(0x1010, 4, STORE_SIGNATURE), Err(0x0800_0020));
    assert_eq!(b.read_u32(0x2800, 4), nominal, "nothing changed");
    b.write_u32(0x2F00, 1, MANUFACTURER_FACTORY_KEY).unwrap();
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![2]);
    // The bands, not the number type's range.
    let (lo, hi) = band::GEAR_EFFICIENCY;
    assert_eq!(b.write_u16(0x2800, 4, hi as u16 + 1), Err(0x0609_0031), "above the band");
    assert_eq!(b.write_u16(0x2800, 4, lo as u16 - 1), Err(0x0609_0032), "below the band");
    assert_eq!(b.write_u16(0x2800, 5, 500), Err(0x0609_0032), "the transmission at 50 %: far below its band");
    b.write_u16(0x2800, 4, 380).unwrap();
    b.write_u16(0x2100, 1, 250).unwrap(); // the manufacturer's key opens the settings too
                                          // "Save all" is the prosthetist's: it does not take the calibration.
    b.write_u32(0x1010, 1, STORE_SIGNATURE).unwrap();
    b.advance_ms(5);
    b.nmt(0x81);
    assert_eq!((b.read_u32(0x2800, 4), b.read_u32(0x2100, 1)), (nominal, 250), "the setting kept, not the calibration");
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![0], "a reset locks both levels");
    // Sub 4 does.
    b.write_u32(0x2F00, 1, MANUFACTURER_FACTORY_KEY).unwrap();
    b.write_u16(0x2800, 4, 380).unwrap();
    b.write_u32(0x1010, 4, STORE_SIGNATURE).unwrap();
    b.advance_ms(5);
    assert_eq!(b.read_u32(0x2900, 1), 0, "committed");
    // A restore of every default (the prosthetist's) keeps it; the settings go back.
    b.unlock();
    b.write_u32(0x1011, 1, RESTORE_SIGNATURE).unwrap();
    assert_eq!(b.write_u32(0x1011, 4, RESTORE_SIGNATURE), Err(0x0609_0011), "no 0x1011 sub for the calibration");
    b.advance_ms(20_000);
    b.nmt(0x81);
    assert_eq!(
        (b.read_u32(0x2800, 4), b.read_u32(0x2100, 1)),
        (380, 400),
        "the unit's calibration kept, the settings reset"
    );
    // And across a power cycle.
    let nvm = b.node.storage().device.clone();
    let mut b2 = Bench::with_nvm((), nvm);
    assert_eq!(b2.read_u32(0x2800, 4), 380);
    // The manufacturer's key is the manufacturer's to change: not with the prosthetist's.
    b2.unlock();
    assert_eq!(b2.write_u32(0x2F00, 7, 0xC0FF_EE00), Err(0x0800_0020));
    b2.write_u32(0x2F00, 1, MANUFACTURER_FACTORY_KEY).unwrap();
    b2.write_u32(0x2F00, 7, 0xC0FF_EE00).unwrap();
    b2.nmt(0x81);
    assert_eq!(b2.write_u32(0x2F00, 1, MANUFACTURER_FACTORY_KEY), Err(0x0800_0020), "the factory one is gone");
    b2.write_u32(0x2F00, 1, 0xC0FF_EE00).unwrap();
    assert_eq!(b2.read(0x2F00, 2).unwrap(), vec![2]);
}

#[test]
fn a_wrong_key_is_refused_and_counted() {
    let mut b = Bench::new();
    assert_eq!(b.write_u32(0x2F00, 1, 0x1234_5678), Err(0x0800_0020));
    assert_eq!(b.write_u32(0x2F00, 1, 0x1234_5679), Err(0x0800_0020));
    assert_eq!(b.read_u32(0x2F00, 4), 2);
    assert_eq!(b.read(0x2F00, 2).unwrap(), vec![0]);
}

#[test]
fn the_unlock_expires_after_its_timeout_and_at_nmt_reset() {
    let mut b = Bench::new();
    b.unlock();
    b.advance_ms(900 * 1000 + 1);
    assert_eq!(b.write_u16(0x2100, 1, 450), Err(0x0800_0020));
    b.unlock();
    b.nmt(0x81);
    assert_eq!(b.write_u16(0x2100, 1, 450), Err(0x0800_0020));
}

#[test]
fn a_new_key_replaces_the_factory_key() {
    let mut b = Bench::new();
    assert_eq!(b.write_u32(0x2F00, 3, 0xCAFE_F00D), Err(0x0800_0020), "needs unlock");
    b.unlock();
    b.write_u32(0x2F00, 3, 0xCAFE_F00D).unwrap();
    b.nmt(0x81);
    assert_eq!(b.write_u32(0x2F00, 1, myohand_od::table::FACTORY_KEY), Err(0x0800_0020));
    b.write_u32(0x2F00, 1, 0xCAFE_F00D).unwrap();
}

#[test]
fn expedited_download_without_size_stores_the_data() {
    // canopen-rs bug 2: [0x22, idx, sub, 'a','b','c','d'] to a string answered success, stored "".
    let mut b = Bench::new();
    b.unlock();
    let r = b.sdo([0x22, 0x01, 0x2F, 0x00, b'a', b'b', b'c', b'd']);
    assert_eq!(r[0], 0x60);
    assert_eq!(b.read(0x2F01, 0).unwrap(), b"abcd");
    // And to a number: the entry's own size is taken.
    let r = b.sdo([0x22, 0x17, 0x10, 0x00, 0xF4, 0x01, 0xAA, 0xBB]);
    assert_eq!(r[0], 0x60);
    assert_eq!(b.read(0x1017, 0).unwrap(), 500u16.to_le_bytes());
}

#[test]
fn the_error_history_clears_on_0_and_refuses_other_values() {
    // canopen-rs bug 3: writing 0 did not clear; writing 5 was accepted.
    let mut b = Bench::new();
    b.node.raise_error(0x4210, 0x08, [0; 5]);
    b.node.raise_error(0x3100, 0x04, [0; 5]);
    assert_eq!(b.read(0x1003, 0).unwrap(), vec![2]);
    assert_eq!(b.read_u32(0x1003, 1) & 0xFFFF, 0x3100, "newest first");
    assert_eq!(b.write_u8(0x1003, 0, 5), Err(0x0609_0030));
    assert_eq!(b.read(0x1003, 0).unwrap(), vec![2]);
    b.write_u8(0x1003, 0, 0).unwrap();
    assert_eq!(b.read(0x1003, 0).unwrap(), vec![0]);
    assert_eq!(b.read_u32(0x1003, 1), 0);
}

#[test]
fn a_short_sdo_frame_gets_no_answer() {
    // canopen-rs bug 6: a 3-byte SDO frame was served.
    let mut b = Bench::new();
    b.take_sent();
    b.rx(SDO_RX, &[0x40, 0x17, 0x10]);
    assert!(b.sent_on(SDO_TX).is_empty());
}

#[test]
fn an_unknown_command_specifier_aborts() {
    let mut b = Bench::new();
    let r = b.sdo([0xE0, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(u32::from_le_bytes([r[4], r[5], r[6], r[7]]), 0x0504_0001);
}

fn seg_download(b: &mut Bench, index: u16, sub: u8, data: &[u8], toggle_error_at: Option<usize>) -> Result<(), u32> {
    let size = (data.len() as u32).to_le_bytes();
    let r = b.sdo([0x21, index as u8, (index >> 8) as u8, sub, size[0], size[1], size[2], size[3]]);
    if r[0] == 0x80 {
        return Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
    }
    assert_eq!(r[0], 0x60);
    let mut t = 0u8;
    for (i, chunk) in data.chunks(7).enumerate() {
        let last = (i + 1) * 7 >= data.len();
        let mut f = [0u8; 8];
        let tt = if toggle_error_at == Some(i) { t ^ 1 } else { t };
        f[0] = (tt << 4) | (((7 - chunk.len()) as u8) << 1) | u8::from(last);
        f[1..1 + chunk.len()].copy_from_slice(chunk);
        let r = b.sdo(f);
        if r[0] == 0x80 {
            return Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
        }
        assert_eq!(r[0], 0x20 | (t << 4));
        t ^= 1;
    }
    Ok(())
}

#[test]
fn segmented_download_and_upload_of_the_label() {
    let mut b = Bench::new();
    b.unlock();
    let text = b"Fitting 2026-12 left, M. Dupont";
    seg_download(&mut b, 0x2F01, 0, text, None).unwrap();
    assert_eq!(b.read(0x2F01, 0).unwrap(), text);
    assert_eq!(b.read(0x1008, 0).unwrap(), b"myohand", "segmented upload of a constant");
}

#[test]
fn a_toggle_error_aborts_the_segmented_transfer_and_changes_nothing() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(seg_download(&mut b, 0x2F01, 0, b"0123456789abcdefgh", Some(1)), Err(0x0503_0000));
    assert_eq!(b.read(0x2F01, 0).unwrap(), b"");
}

#[test]
fn a_segmented_download_longer_than_the_entry_is_refused_at_initiate() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(seg_download(&mut b, 0x2F01, 0, &[b'x'; 40], None), Err(0x0607_0012));
}

#[test]
fn an_idle_segmented_transfer_times_out_with_0x05040000() {
    let mut b = Bench::new();
    b.unlock();
    b.sdo([0x21, 0x01, 0x2F, 0x00, 20, 0, 0, 0]);
    b.take_sent();
    b.advance_ms(1001);
    let r = b.sent_on(SDO_TX);
    assert_eq!(r.len(), 1);
    assert_eq!(r[0], vec![0x80, 0x01, 0x2F, 0x00, 0x00, 0x00, 0x04, 0x05]);
    // Abandoned: a segment now is out of protocol.
    let r = b.sdo([0x00, b'a', b'b', b'c', b'd', b'e', b'f', b'g']);
    assert_eq!(r[0], 0x80);
}

fn crc16(data: &[u8]) -> u16 {
    canopen_rs::sdo::block::crc16(data)
}

fn block_download(b: &mut Bench, index: u16, sub: u8, data: &[u8], bad_crc: bool) -> Result<(), u32> {
    let size = (data.len() as u32).to_le_bytes();
    let r = b.sdo([0xC6, index as u8, (index >> 8) as u8, sub, size[0], size[1], size[2], size[3]]);
    if r[0] == 0x80 {
        return Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
    }
    assert_eq!(r[0] & 0xFB, 0xA0);
    let blksize = r[4] as usize;
    assert!(blksize >= 1);
    let chunks: Vec<&[u8]> = data.chunks(7).collect();
    b.take_sent();
    for (i, c) in chunks.iter().enumerate() {
        let mut f = [0u8; 8];
        f[0] = (i as u8 + 1) | if i + 1 == chunks.len() { 0x80 } else { 0 };
        f[1..1 + c.len()].copy_from_slice(c);
        b.rx(SDO_RX, &f);
    }
    let acks = b.sent_on(SDO_TX);
    assert_eq!(acks.len(), 1);
    assert_eq!(acks[0][0], 0xA2);
    assert_eq!(acks[0][1] as usize, chunks.len());
    let unused = (7 - data.len() % 7) % 7;
    let crc = crc16(data) ^ if bad_crc { 1 } else { 0 };
    let r = b.sdo([0xC1 | ((unused as u8) << 2), crc as u8, (crc >> 8) as u8, 0, 0, 0, 0, 0]);
    match r[0] {
        0xA1 => Ok(()),
        0x80 => Err(u32::from_le_bytes([r[4], r[5], r[6], r[7]])),
        o => panic!("{o:02X}"),
    }
}

#[test]
fn block_download_with_crc_stores_the_label() {
    let mut b = Bench::new();
    b.unlock();
    block_download(&mut b, 0x2F01, 0, b"block transfer, CRC checked", false).unwrap();
    assert_eq!(b.read(0x2F01, 0).unwrap(), b"block transfer, CRC checked");
}

#[test]
fn block_download_with_a_bad_crc_aborts_and_changes_nothing() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(block_download(&mut b, 0x2F01, 0, b"corrupted on the way", true), Err(0x0504_0004));
    assert_eq!(b.read(0x2F01, 0).unwrap(), b"");
}

#[test]
fn block_upload_sends_the_data_and_its_crc() {
    let mut b = Bench::new();
    let r = b.sdo([0xA4, 0x0A, 0x10, 0x00, 16, 0, 0, 0]);
    assert_eq!(r[0], 0xC6);
    let size = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize;
    b.take_sent();
    b.rx(SDO_RX, &[0xA3, 0, 0, 0, 0, 0, 0, 0]);
    let segs = b.sent_on(SDO_TX);
    let mut data = vec![];
    for s in &segs {
        data.extend_from_slice(&s[1..8]);
    }
    assert!(segs.last().unwrap()[0] & 0x80 != 0);
    b.rx(SDO_RX, &[0xA2, segs.len() as u8, 16, 0, 0, 0, 0, 0]);
    let end = b.sent_on(SDO_TX);
    assert_eq!(end.len(), 1);
    let unused = ((end[0][0] >> 2) & 7) as usize;
    data.truncate(data.len() - unused);
    assert_eq!(data.len(), size);
    assert_eq!(data, myohand_od::table::SOFTWARE_VERSION.as_bytes());
    assert_eq!(u16::from_le_bytes([end[0][1], end[0][2]]), crc16(&data));
    b.rx(SDO_RX, &[0xA1, 0, 0, 0, 0, 0, 0, 0]);
}

struct RefuseForceAbove(u16);
impl Hooks for RefuseForceAbove {
    fn check_write(&mut self, _v: &Values, e: &EntryRef, raw: u32, _o: Origin) -> Result<(), AbortCode> {
        if (e.index(), e.subindex()) == (0x2000, 4) && raw > self.0 as u32 {
            return Err(AbortCode::LOCAL_CONTROL);
        }
        Ok(())
    }
}

#[test]
fn the_application_sees_and_can_refuse_every_sdo_write() {
    let mut b = Bench::with_hooks(RefuseForceAbove(300));
    assert_eq!(b.write_u16(0x2000, 4, 301), Err(0x0800_0021));
    assert_eq!(b.read(0x2000, 4).unwrap(), 0u16.to_le_bytes());
    b.take_events();
    b.write_u16(0x2000, 4, 299).unwrap();
    assert!(b.take_events().contains(&Event::Written { index: 0x2000, sub: 4, origin: Origin::Sdo }));
}

/// Issue 29, item 3: wrong access keys are throttled by the hand itself, a reset does not
/// lift it, and the bus hears it: EMCY 0xFF10 as it starts (and again after the reset), the
/// error reset once the right key is in. The oracles are the frames on the bus.
#[test]
fn wrong_keys_are_throttled_across_a_reset_and_reported_by_emcy() {
    let key = myohand_od::table::FACTORY_KEY;
    let mut b = Bench::new();
    // The EMCY codes the bus heard since the last look.
    let mut seen = b.log.len();
    let mut emcys = |b: &mut Bench| -> Vec<u16> {
        let new = b.log[seen..]
            .iter()
            .filter(|f| f.id() == 0x80 + ID as u16)
            .map(|f| u16::from_le_bytes([f.data()[0], f.data()[1]]));
        let new = new.collect();
        seen = b.log.len();
        new
    };
    for wrong in 1..=3 {
        assert_eq!(b.write_u32(0x2F00, 1, key ^ wrong), Err(0x0800_0020), "try {wrong}");
    }
    assert_eq!(emcys(&mut b), vec![myohand_od::emcy_code::ACCESS_THROTTLED], "the throttle starts, and says so");
    // Within the wait, the right key is not even tried: still locked.
    assert_eq!(b.write_u32(0x2F00, 1, key), Err(0x0800_0022));
    assert_eq!(b.write_u16(0x2100, 1, 450), Err(0x0800_0020), "locked");
    // An NMT reset (anyone on the bus can send one) neither lifts the wait nor forgets it.
    b.advance_ms(500);
    b.nmt(0x81);
    assert_eq!(emcys(&mut b), vec![myohand_od::emcy_code::ACCESS_THROTTLED], "reported again after the reset");
    assert_eq!(b.write_u32(0x2F00, 1, key), Err(0x0800_0022), "the wait counts from the boot");
    assert_eq!(b.read_u32(0x2F00, 6), 3, "the streak was kept");
    b.advance_ms(1000);
    assert_eq!(b.write_u32(0x2F00, 1, key ^ 9), Err(0x0800_0020), "tried after 1 s, and wrong");
    b.advance_ms(1999);
    assert_eq!(b.write_u32(0x2F00, 1, key), Err(0x0800_0022), "2 s after the fourth");
    b.advance_ms(1);
    b.write_u32(0x2F00, 1, key).unwrap();
    assert_eq!(emcys(&mut b), vec![0x0000], "the error reset once the right key is in");
    assert_eq!((b.read_u32(0x2F00, 6), b.read_u32(0x2F00, 4)), (0, 1), "the streak ends; sub 4 counts since the boot");
    b.write_u16(0x2100, 1, 450).unwrap();
}

/// Issue 30, item 4: the guards stay on. The master's watch (0x1016), the error behaviour
/// (0x1029) and the RPDOs' parameters need the key; and with the key, a setting that turns a
/// guard off is refused (0x08000022) while the master's heartbeat is watched: its watch
/// turned off or moved, "no change" on its loss, the command timeout 0. Once the master is
/// gone (or before it is heard) they are accepted.
#[test]
fn the_guards_stay_on_while_the_master_is_watched() {
    let mut b = Bench::new();
    for (index, sub, data) in
        [(0x1016, 1, &0u32.to_le_bytes()[..]), (0x1029, 1, &[1]), (0x1400, 5, &100u16.to_le_bytes())]
    {
        assert_eq!(b.write(index, sub, data), Err(0x0800_0020), "0x{index:04X}:{sub} without the key");
    }
    b.unlock();
    b.rx(0x701, &[0x05]); // the master is heard: watched
    let watched = b.node.of::<0x1016, 1>();
    assert_eq!(b.write_u32(0x1016, 1, 0), Err(0x0800_0022), "the master's watch off");
    assert_eq!(b.write_u32(0x1016, 1, (2 << 16) | 500), Err(0x0800_0022), "moved to another node");
    assert_eq!(b.write_u8(0x1029, 1, 1), Err(0x0800_0022), "no change on the master's loss");
    assert_eq!(b.write_u16(0x2100, 5, 0), Err(0x0800_0022), "the command timeout off");
    assert_eq!(b.node.of::<0x1016, 1>(), watched, "nothing changed");
    // What keeps the guards on is accepted.
    b.write_u32(0x1016, 1, (1 << 16) | 300).unwrap();
    b.write_u8(0x1029, 1, 2).unwrap();
    b.write_u16(0x2100, 5, 200).unwrap();
    b.write_u16(0x1400, 5, 100).unwrap();
    // The master gone (its 300 ms passed): the guards may be switched off, with the key.
    b.advance_ms(400);
    b.write_u8(0x1029, 1, 1).unwrap();
    b.write_u16(0x2100, 5, 0).unwrap();
    b.write_u32(0x1016, 1, 0).unwrap();
}
