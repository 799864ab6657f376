mod common;
use common::*;
use myohand_device::nmt::NmtState;
use myohand_device::node::Event;

#[test]
fn boots_with_a_bootup_frame_and_enters_pre_operational() {
    let mut b = Bench::new();
    assert_eq!(b.sent_on(0x710), vec![vec![0x00]]);
    assert_eq!(b.node.state(), NmtState::PreOperational);
}

#[test]
fn nmt_commands_change_state_for_this_node_and_broadcast() {
    let mut b = Bench::new();
    b.nmt(0x01);
    assert_eq!(b.node.state(), NmtState::Operational);
    b.rx(0, &[0x02, 0]);
    assert_eq!(b.node.state(), NmtState::Stopped);
    b.rx(0, &[0x80, 17]); // another node
    assert_eq!(b.node.state(), NmtState::Stopped);
    b.nmt(0x80);
    assert_eq!(b.node.state(), NmtState::PreOperational);
}

#[test]
fn a_malformed_nmt_frame_is_ignored() {
    let mut b = Bench::new();
    b.rx(0, &[0x01, ID, 0x00]); // three bytes (canopen-rs bug 6 obeyed it)
    b.rx(0, &[0x01]);
    b.rx(0, &[0x55, ID]); // unknown command
    assert_eq!(b.node.state(), NmtState::PreOperational);
}

#[test]
fn sdo_is_not_served_while_stopped() {
    let mut b = Bench::new();
    b.nmt(0x02);
    b.take_sent();
    b.rx(SDO_RX, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]);
    assert!(b.sent_on(SDO_TX).is_empty());
}

#[test]
fn the_heartbeat_follows_0x1017_and_can_change_at_run_time() {
    let mut b = Bench::new();
    b.take_sent();
    b.advance_ms(3000);
    assert_eq!(b.sent_on(0x710).len(), 3, "1000 ms default");
    b.write_u16(0x1017, 0, 100).unwrap();
    b.take_sent();
    b.advance_ms(1000);
    let hb = b.sent_on(0x710);
    assert_eq!(hb.len(), 10);
    assert!(hb.iter().all(|d| d == &vec![0x7F]), "pre-operational state byte");
    b.write_u16(0x1017, 0, 0).unwrap();
    b.take_sent();
    b.advance_ms(2000);
    assert!(b.sent_on(0x710).is_empty(), "0 = off");
}

fn master_alive(b: &mut Bench) {
    // Default 0x1016:1 watches node 1 every 500 ms; monitoring starts at its first heartbeat.
    b.rx(0x701, &[0x05]);
}

#[test]
fn a_lost_master_heartbeat_raises_an_event_emcy_8130_and_the_error_behaviour() {
    let mut b = Bench::new();
    b.nmt(0x01);
    master_alive(&mut b);
    b.advance_ms(400);
    master_alive(&mut b);
    b.take_events();
    b.take_sent();
    b.advance_ms(499);
    assert!(!b.take_events().contains(&Event::HeartbeatLost { node: 1 }));
    b.advance_ms(2);
    let ev = b.take_events();
    assert!(ev.contains(&Event::HeartbeatLost { node: 1 }), "{ev:?}");
    let emcy = b.sent_on(0x090);
    assert_eq!(emcy.len(), 1);
    assert_eq!(&emcy[0][..3], &[0x30, 0x81, 0x11]);
    // 0x1029:1 = 0: an operational node falls back to pre-operational.
    assert_eq!(b.node.state(), NmtState::PreOperational);
    assert_eq!(b.node.of::<0x1001, 0>(), 0x11);
}

#[test]
fn a_resumed_heartbeat_clears_the_error_with_an_emcy_reset() {
    let mut b = Bench::new();
    master_alive(&mut b);
    b.advance_ms(600);
    b.take_sent();
    b.take_events();
    master_alive(&mut b);
    assert!(b.take_events().contains(&Event::HeartbeatResumed { node: 1 }));
    assert_eq!(b.sent_on(0x090), vec![vec![0, 0, 0, 0, 0, 0, 0, 0]]);
}

#[test]
fn no_master_no_fault_until_its_first_heartbeat() {
    let mut b = Bench::new();
    b.advance_ms(5000);
    assert!(!b.take_events().iter().any(|e| matches!(e, Event::HeartbeatLost { .. })));
}

#[test]
fn error_behaviour_2_stops_the_node_on_master_loss() {
    let mut b = Bench::new();
    b.unlock();
    b.write_u8(0x1029, 1, 2).unwrap();
    b.nmt(0x01);
    master_alive(&mut b);
    b.advance_ms(600);
    assert_eq!(b.node.state(), NmtState::Stopped);
}

#[test]
fn duplicate_consumer_entries_for_one_node_are_refused() {
    let mut b = Bench::new();
    b.unlock();
    assert_eq!(b.write_u32(0x1016, 2, (1 << 16) | 300), Err(0x0604_0043));
    b.write_u32(0x1016, 2, (5 << 16) | 300).unwrap();
}
