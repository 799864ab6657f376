mod common;
use common::*;
use myohand_device::node::{Event, Origin};
use myohand_device::RamNvm;

fn operational() -> Bench {
    let mut b = Bench::new();
    b.nmt(0x01);
    b.take_sent();
    b.take_events();
    b
}

#[test]
fn a_tpdo_every_3rd_sync_sends_on_every_3rd_sync() {
    // canopen-rs bug 1: SynchronousCyclic(3) sent on every SYNC (6 SYNCs -> 6 frames).
    let mut b = operational();
    b.write_u8(0x1800, 2, 3).unwrap();
    b.take_sent();
    for _ in 0..6 {
        b.rx(0x080, &[]);
    }
    assert_eq!(b.sent_on(0x190).len(), 2);
}

#[test]
fn an_acyclic_synchronous_tpdo_goes_out_at_sync_only_when_its_data_changed() {
    let mut b = operational();
    b.write_u8(0x1800, 2, 0).unwrap();
    b.take_sent();
    b.rx(0x080, &[]);
    assert_eq!(b.sent_on(0x190).len(), 1, "first SYNC sends the initial value");
    b.rx(0x080, &[]);
    assert!(b.sent_on(0x190).is_empty());
    b.node.set_of::<0x2001, 3>(555);
    b.rx(0x080, &[]);
    assert_eq!(b.sent_on(0x190).len(), 1);
}

#[test]
fn an_event_driven_tpdo_respects_its_inhibit_time_and_event_timer() {
    let mut b = Bench::new(); // TPDO1: inhibit 5 ms, event timer 20 ms
    b.nmt(0x01);
    assert_eq!(b.sent_on(0x190).len(), 1, "sent on entering operational");
    b.node.set_of::<0x2001, 3>(100);
    b.advance_ms(1);
    assert!(b.sent_on(0x190).is_empty(), "inhibited");
    b.advance_ms(4);
    let f = b.sent_on(0x190);
    assert_eq!(f.len(), 1, "sent when the inhibit time ends");
    assert_eq!(u16::from_le_bytes([f[0][2], f[0][3]]), 100);
    b.advance_ms(19);
    assert!(b.sent_on(0x190).is_empty());
    b.advance_ms(2);
    assert_eq!(b.sent_on(0x190).len(), 1, "event timer");
}

#[test]
fn tpdos_are_silent_outside_operational() {
    let mut b = Bench::new();
    b.take_sent();
    b.node.set_of::<0x2001, 3>(100);
    b.advance_ms(100);
    assert!(b.sent_on(0x190).is_empty());
}

#[test]
fn rpdo1_carries_the_grip_command() {
    let mut b = operational();
    // command 2 (close), speed 600, aperture 0, force 300 (30 N)
    b.rx(0x210, &[2, 0x58, 0x02, 0, 0, 0x2C, 0x01]);
    assert_eq!(b.node.of::<0x2000, 1>(), 2);
    assert_eq!(b.node.of::<0x2000, 2>(), 600);
    assert_eq!(b.node.of::<0x2000, 4>(), 300);
    assert!(b.take_events().contains(&Event::Written { index: 0x2000, sub: 1, origin: Origin::Rpdo(1) }));
}

#[test]
fn a_short_rpdo_is_not_processed_and_reported_with_emcy_8210() {
    let mut b = operational();
    b.rx(0x210, &[2, 0x58]);
    assert_eq!(b.node.of::<0x2000, 1>(), 0);
    b.advance_ms(1);
    let e = b.sent_on(0x090);
    assert_eq!(&e[0][..2], &[0x10, 0x82]);
}

#[test]
fn an_rpdo_with_an_out_of_range_value_is_refused_whole() {
    let mut b = operational();
    // command 9 does not exist: nothing of the PDO is applied.
    b.rx(0x210, &[9, 0x58, 0x02, 0, 0, 0x2C, 0x01]);
    assert_eq!(b.node.of::<0x2000, 2>(), 1000);
    assert!(b.take_events().iter().any(|e| matches!(e, Event::RpdoRefused { pdo: 1, .. })));
}

#[test]
fn a_missing_rpdo_raises_a_timeout_event_after_its_event_timer() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x1400, 5, 100).unwrap();
    b.nmt(0x01);
    b.rx(0x210, &[0, 0, 0, 0, 0, 0, 0]);
    b.take_events();
    b.advance_ms(100);
    assert!(!b.take_events().iter().any(|e| matches!(e, Event::RpdoTimeout { .. })));
    b.advance_ms(2);
    assert!(b.take_events().contains(&Event::RpdoTimeout { pdo: 1 }));
    b.rx(0x210, &[0, 0, 0, 0, 0, 0, 0]);
    assert!(b.take_events().contains(&Event::RpdoResumed { pdo: 1 }));
}

#[test]
fn remapping_follows_the_cia_301_procedure_and_is_validated() {
    let mut b = Bench::new();
    // Enabled PDO: mapping may not change.
    assert_eq!(b.write_u8(0x1A01, 0, 0), Err(0x0800_0022));
    b.write_u32(0x1801, 1, 0x8000_0290).unwrap(); // disable
    assert_eq!(b.write_u32(0x1A01, 1, 0x2001_0610), Err(0x0800_0022), "sub0 must be 0 first");
    b.write_u8(0x1A01, 0, 0).unwrap();
    assert_eq!(b.write_u32(0x1A01, 1, 0x2100_0110), Err(0x0604_0041), "not mappable");
    assert_eq!(b.write_u32(0x1A01, 1, 0x5555_0010), Err(0x0604_0041), "no such object");
    assert_eq!(b.write_u32(0x1A01, 1, 0x2001_0620), Err(0x0604_0043), "wrong length");
    b.write_u32(0x1A01, 1, 0x2001_0920).unwrap();
    b.write_u32(0x1A01, 2, 0x2001_0920).unwrap();
    b.write_u32(0x1A01, 3, 0x2001_0610).unwrap();
    assert_eq!(b.write_u8(0x1A01, 0, 3), Err(0x0604_0042), "80 bits");
    assert_eq!(b.write_u8(0x1A01, 0, 9), Err(0x0609_0031), "more than 8 entries");
    b.write_u8(0x1A01, 0, 2).unwrap();
    assert_eq!(b.write_u32(0x1801, 1, 0x0000_0290), Ok(()), "enable");
    b.nmt(0x01);
    b.take_sent();
    b.node.set_of::<0x2001, 9>(0xDEAD_BEEF);
    b.advance_ms(11); // after TPDO2's 10 ms inhibit time
    let f = b.sent_on(0x290);
    assert_eq!(f.last().unwrap(), &vec![0xEF, 0xBE, 0xAD, 0xDE, 0xEF, 0xBE, 0xAD, 0xDE]);
}

#[test]
fn a_cob_id_cannot_change_while_the_pdo_is_enabled() {
    let mut b = Bench::new();
    assert_eq!(b.write_u32(0x1800, 1, 0x1A0), Err(0x0609_0030));
    assert_eq!(b.write_u8(0x1800, 2, 250), Err(0x0609_0030), "reserved transmission type");
}

#[test]
fn the_sync_and_emcy_cob_ids_take_a_base_frame_id_and_refuse_an_extended_one() {
    let mut b = Bench::new();
    for (index, id) in [(0x1005u16, 0x81u32), (0x1014, 0x91)] {
        assert_eq!(b.write_u32(index, 0, id), Ok(()), "{index:04X}");
        assert_eq!(b.read_u32(index, 0), id);
        assert_eq!(b.write_u32(index, 0, id | 0x2000_0000), Err(0x0609_0030), "{index:04X}: a 29-bit id");
        assert_eq!(b.read_u32(index, 0), id, "unchanged");
    }
}

#[test]
fn stored_parameters_survive_a_reset_node() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x2100, 1, 450).unwrap();
    b.write_u16(0x1017, 0, 200).unwrap();
    b.write_u32(0x1010, 1, myohand_od::table::STORE_SIGNATURE).unwrap();
    b.write_u16(0x2100, 1, 300).unwrap(); // not stored
    b.nmt(0x81);
    assert_eq!(b.read(0x2100, 1).unwrap(), 450u16.to_le_bytes());
    assert_eq!(b.read(0x1017, 0).unwrap(), 200u16.to_le_bytes());
}

#[test]
fn stored_parameters_survive_a_power_cycle() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x2100, 2, 222).unwrap();
    b.write_u32(0x1010, 3, myohand_od::table::STORE_SIGNATURE).unwrap();
    b.advance_ms(3); // the commit: one flash operation a tick while idle
    assert_eq!(b.read_u32(0x2900, 1), 0, "nothing pending: safe to switch off");
    let nvm: RamNvm = b.node.storage().device.clone();
    let mut b2 = Bench::with_nvm((), nvm);
    assert_eq!(b2.read(0x2100, 2).unwrap(), 222u16.to_le_bytes());
}

#[test]
fn a_wrong_store_signature_aborts_and_stores_nothing() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(b.write_u32(0x1010, 1, 0x7365_7661), Err(0x0800_0020), "byte-swapped \"save\"");
    assert_eq!(b.write_u32(0x1011, 1, 0), Err(0x0800_0020));
    assert_eq!(b.read_u32(0x1010, 1), 1, "reads: saves on command");
}

#[test]
fn store_and_restore_need_the_access_key_so_the_patients_settings_stay() {
    // The patient's maximum, stored as 25 N by the prosthetist.
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x2100, 1, 250).unwrap();
    b.write_u32(0x1010, 1, myohand_od::table::STORE_SIGNATURE).unwrap();
    b.nmt(0x81); // locks again
    assert!(!b.node.unlocked());
    let written = b.node.storage().device.written;
    // A client without the key: "load" and "save" are refused, nothing reaches the memory.
    for sub in 1..=3 {
        assert_eq!(b.write_u32(0x1011, sub, myohand_od::table::RESTORE_SIGNATURE), Err(0x0800_0020), "0x1011:{sub}");
        assert_eq!(b.write_u32(0x1010, sub, myohand_od::table::STORE_SIGNATURE), Err(0x0800_0020), "0x1010:{sub}");
    }
    b.write_u16(0x1017, 0, 50).unwrap(); // open to all, but it cannot be made permanent
    assert_eq!(b.node.storage().device.written, written, "nothing written");
    b.nmt(0x81);
    assert_eq!(b.read(0x2100, 1).unwrap(), 250u16.to_le_bytes(), "still the patient's 25 N");
    assert_eq!(b.read(0x1017, 0).unwrap(), 1000u16.to_le_bytes());
    // The lock is declared once, in the dictionary: the EDS and the CLI see it.
    for sub in 1..=3 {
        assert!(myohand_od::entry(0x1010, sub).unwrap().sub.needs_unlock());
        assert!(myohand_od::entry(0x1011, sub).unwrap().sub.needs_unlock());
    }
}

#[test]
fn restore_defaults_takes_effect_at_the_next_reset() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x2100, 1, 450).unwrap();
    b.write_u32(0x1010, 1, myohand_od::table::STORE_SIGNATURE).unwrap();
    b.write_u32(0x1011, 1, myohand_od::table::RESTORE_SIGNATURE).unwrap();
    assert_eq!(b.read(0x2100, 1).unwrap(), 450u16.to_le_bytes(), "not before the reset");
    b.nmt(0x81);
    assert_eq!(b.read(0x2100, 1).unwrap(), 400u16.to_le_bytes());
}

#[test]
fn reset_communication_restores_only_the_communication_area() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x1017, 0, 250).unwrap();
    b.write_u16(0x2100, 1, 450).unwrap();
    b.nmt(0x82);
    assert_eq!(b.sent_on(0x710).last().unwrap(), &vec![0x00], "boots again");
    assert_eq!(b.read(0x1017, 0).unwrap(), 1000u16.to_le_bytes());
    assert_eq!(b.read(0x2100, 1).unwrap(), 450u16.to_le_bytes());
}

#[test]
fn a_power_cut_during_a_commit_keeps_the_previous_parameter_set() {
    for cut in 0..2 {
        let mut b = Bench::new();
        b.unlock();
        b.write_u16(0x2100, 1, 450).unwrap();
        b.write_u32(0x1010, 3, myohand_od::table::STORE_SIGNATURE).unwrap();
        b.advance_ms(5); // committed: the motor is idle (no application here)
        assert_eq!(b.read_u32(0x2900, 1), 0);
        b.write_u16(0x2100, 1, 500).unwrap();
        b.write_u32(0x1010, 3, myohand_od::table::STORE_SIGNATURE).unwrap();
        assert_eq!(b.read_u32(0x2900, 1), 2, "the application group pending (rate limit)");
        b.node.storage().device.cut_after_ops = Some(cut);
        b.advance_ms(11_000); // the power fails during the commit's operation `cut`
        let mut nvm = b.node.storage().device.clone();
        nvm.cut_after_ops = None;
        let mut b2 = Bench::with_nvm((), nvm);
        let back = u16::from_le_bytes(b2.read(0x2100, 1).unwrap().try_into().unwrap());
        // The second record is appended after the first on its page: one program, which the
        // cut at operation 0 tears (the storage tests cut every operation of page changes).
        assert_eq!(back, if cut == 0 { 450 } else { 500 }, "cut at operation {cut}");
    }
}

#[test]
fn a_store_is_committed_while_the_motor_is_idle_and_shown_pending_until_then() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u16(0x2100, 1, 333).unwrap();
    b.node.set_motor_busy(true);
    b.write_u32(0x1010, 3, myohand_od::table::STORE_SIGNATURE).unwrap();
    let ops = b.node.storage().device.ops;
    b.advance_ms(500);
    assert_eq!(b.node.storage().device.ops, ops, "nothing written while the motor moves");
    assert_eq!(b.read_u32(0x2900, 1), 2);
    assert_eq!(Bench::with_nvm((), b.node.storage().device.clone()).read(0x2100, 1).unwrap(), 400u16.to_le_bytes());
    b.node.set_motor_busy(false);
    b.advance_ms(3);
    assert_eq!(b.read_u32(0x2900, 1), 0, "committed");
    assert!(b.read_u32(0x2900, 2) >= 1);
    assert_eq!(Bench::with_nvm((), b.node.storage().device.clone()).read(0x2100, 1).unwrap(), 333u16.to_le_bytes());
}

#[test]
fn a_memory_that_refuses_the_commit_raises_an_emcy_and_keeps_the_record_pending() {
    let mut b = Bench::new();
    b.unlock();
    b.node.storage().device.dead = true;
    b.write_u32(0x1010, 3, myohand_od::table::STORE_SIGNATURE).unwrap();
    b.advance_ms(5);
    assert!(b.node.error_active(myohand_device::node::STORAGE_ERROR), "an EMCY is active");
    assert_eq!(b.read_u32(0x1003, 1) & 0xFFFF, myohand_device::node::STORAGE_ERROR as u32, "and in the history");
    assert_eq!(b.read_u32(0x2900, 1), 2, "still pending");
    assert_eq!(b.read_u32(0x2900, 3), 1, "one failure, not one per tick");
    b.advance_ms(2_000);
    assert_eq!(b.read_u32(0x2900, 3), 1, "the next try waits for the rate limit");
    b.node.storage().device.dead = false;
    b.advance_ms(10_000);
    assert_eq!(b.read_u32(0x2900, 1), 0, "committed on the next try");
}

#[test]
fn emcy_messages_respect_the_inhibit_time_and_the_reset_follows_the_last_clear() {
    let mut b = Bench::new();
    b.write_u16(0x1015, 0, 100).unwrap(); // 10 ms
    b.node.raise_error(0x4210, 0x08, [1, 0, 0, 0, 0]);
    b.node.raise_error(0x3100, 0x04, [2, 0, 0, 0, 0]);
    b.advance_ms(1);
    assert_eq!(b.sent_on(0x090).len(), 1);
    b.advance_ms(5);
    assert!(b.sent_on(0x090).is_empty());
    b.advance_ms(5);
    let e = b.sent_on(0x090);
    assert_eq!(&e[0][..3], &[0x00, 0x31, 0x0D], "register: generic, voltage, temperature");
    b.node.clear_error(0x4210);
    b.advance_ms(20);
    assert!(b.sent_on(0x090).is_empty(), "one error still active");
    b.node.clear_error(0x3100);
    b.advance_ms(20);
    assert_eq!(b.sent_on(0x090), vec![vec![0; 8]]);
    assert_eq!(b.node.of::<0x1001, 0>(), 0);
}

#[test]
fn an_unconfigured_hand_gets_its_node_id_by_lss_and_keeps_it() {
    use canopen_rs::lss;
    let mut node = myohand_device::Node::new(0xFF, RamNvm::default(), 0);
    assert!(node.poll_transmit().is_none(), "no boot-up without a node id");
    let send = |node: &mut myohand_device::Node<RamNvm>, d: [u8; 8]| {
        node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &d).unwrap(), &mut ());
        let mut out = vec![];
        while let Some(f) = node.poll_transmit() {
            out.push(f);
        }
        out
    };
    send(&mut node, lss::encode_switch_global(true));
    let r = send(&mut node, lss::encode_configure_node_id(0x21));
    assert_eq!(r[0].id(), 0x7E4);
    assert_eq!(r[0].data()[1], 0, "configured");
    send(&mut node, lss::encode_store());
    let out = send(&mut node, lss::encode_switch_global(false));
    assert_eq!(node.node_id(), 0x21, "back to waiting with an id: the node starts");
    let boot = out[0];
    assert_eq!((boot.id(), boot.data()), (0x721, &[0u8][..]));
    // Power cycle, once committed: the stored id wins over the built-in one.
    for t in 1..4 {
        node.handle_timeout(t * 1000);
    }
    let nvm = node.storage().device.clone();
    let again = myohand_device::Node::new(0xFF, nvm, 0);
    assert_eq!(again.node_id(), 0x21);
}

#[test]
fn lss_fastscan_finds_an_unconfigured_hand_by_its_identity_and_configures_it() {
    use canopen_rs::lss;
    let mut node = myohand_device::Node::new(0xFF, RamNvm::default(), 0);
    node.set_serial(0x0012_3456);
    let mut master = lss::FastscanMaster::new();
    let mut frames = 0;
    while let Some(req) = master.next_request() {
        node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &req).unwrap(), &mut ());
        let mut responded = false;
        while let Some(f) = node.poll_transmit() {
            responded |= f.id() == 0x7E4 && lss::is_identify_slave_response(f.data().try_into().unwrap());
        }
        master.on_response(responded);
        frames += 1;
        assert!(frames < 200);
    }
    assert!(master.found());
    let a = master.address();
    assert_eq!(
        (a.vendor_id, a.product_code, a.revision_number, a.serial_number),
        (myohand_od::table::VENDOR_ID, myohand_od::table::PRODUCT_CODE, myohand_od::table::REVISION, 0x0012_3456)
    );
    // Fastscan leaves the found node in configuration state: give it an id.
    node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &lss::encode_configure_node_id(0x30)).unwrap(), &mut ());
    node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &lss::encode_switch_global(false)).unwrap(), &mut ());
    assert_eq!(node.node_id(), 0x30);
}

#[test]
fn lss_sets_the_bit_rate_activates_it_and_keeps_it() {
    use canopen_rs::lss;
    let mut node = myohand_device::Node::new(16, RamNvm::default(), 0);
    let send = |node: &mut myohand_device::Node<RamNvm>, d: [u8; 8]| {
        node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &d).unwrap(), &mut ());
        let mut out = vec![];
        while let Some(f) = node.poll_transmit() {
            if f.id() == 0x7E4 {
                out.push(f.data().to_vec());
            }
        }
        out
    };
    assert!(send(&mut node, [0x13, 0, 4, 0, 0, 0, 0, 0]).is_empty(), "only in configuration state");
    send(&mut node, lss::encode_switch_global(true));
    assert_eq!(send(&mut node, [0x13, 0, 9, 0, 0, 0, 0, 0]), vec![vec![0x13, 1, 0, 0, 0, 0, 0, 0]], "no such rate");
    assert_eq!(send(&mut node, [0x13, 0, 4, 0, 0, 0, 0, 0]), vec![vec![0x13, 0, 0, 0, 0, 0, 0, 0]], "125 kbit/s");
    // The store needs the access key, as 0x1010 does: refused with CiA 305's
    // implementation-specific error, nothing stored.
    assert_eq!(send(&mut node, lss::encode_store()), vec![vec![0x17, 255, 1, 0, 0, 0, 0, 0]], "locked");
    assert_eq!(myohand_device::Node::new(16, node.storage().device.clone(), 0).bit_rate_kbit(), 1000);
    let key = myohand_od::table::FACTORY_KEY.to_le_bytes();
    let unlock = [0x23, 0x00, 0x2F, 1, key[0], key[1], key[2], key[3]];
    node.handle_frame(0, &myohand_device::CanFrame::new(0x610, &unlock).unwrap(), &mut ());
    assert_eq!(send(&mut node, lss::encode_store()), vec![vec![0x17, 0, 0, 0, 0, 0, 0, 0]], "stored with the key");
    while node.poll_event().is_some() {}
    send(&mut node, [0x15, 0xF4, 0x01, 0, 0, 0, 0, 0]);
    assert!(std::iter::from_fn(|| node.poll_event()).any(|e| e == Event::ActivateBitRate { kbit: 125, delay_ms: 500 }));
    for t in 1..4 {
        node.handle_timeout(t * 1000); // the commit
    }
    let again = myohand_device::Node::new(16, node.storage().device.clone(), 0);
    assert_eq!(again.bit_rate_kbit(), 125, "stored");
}

#[test]
fn a_stray_activate_bit_timing_cannot_silence_the_hand() {
    use canopen_rs::lss;
    let mut node = myohand_device::Node::new(16, RamNvm::default(), 0);
    let mut send = |d: [u8; 8]| {
        node.handle_frame(0, &myohand_device::CanFrame::new(0x7E5, &d).unwrap(), &mut ());
        std::iter::from_fn(|| node.poll_event()).filter(|e| matches!(e, Event::ActivateBitRate { .. })).count()
    };
    assert_eq!(send([0x15, 0xFF, 0xFF, 0, 0, 0, 0, 0]), 0, "waiting state: ignored");
    send(lss::encode_switch_global(true));
    send([0x13, 0, 4, 0, 0, 0, 0, 0]);
    send(lss::encode_switch_global(false));
    assert_eq!(send([0x15, 0xFF, 0xFF, 0, 0, 0, 0, 0]), 0, "back in waiting: the configured rate does not activate");
    send(lss::encode_switch_global(true));
    assert_eq!(send([0x15, 0x0A, 0, 0, 0, 0, 0, 0]), 1, "in configuration it does");
    assert_eq!(send([0x15, 0x0A, 0, 0, 0, 0, 0, 0]), 0, "once: the pending rate is consumed");
}
