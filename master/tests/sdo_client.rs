//! The SDO client against the hand's node (in memory), and the client side of canopen-rs's
//! bug 4, each a regression test.

use myohand_device::{AbortCode, CanFrame, Node, RamNvm};
use myohand_master::sdo_client::{SdoClient, SdoError, Step};

fn transfer(node: &mut Node<RamNvm>, client: &mut SdoClient, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
    transfer_dropping(node, client, first, &mut |_| false)
}

/// A transfer where `drop(request)` loses a request frame on its way to the node.
fn transfer_dropping(
    node: &mut Node<RamNvm>,
    client: &mut SdoClient,
    first: [u8; 8],
    drop: &mut dyn FnMut(&[u8; 8]) -> bool,
) -> Result<Vec<u8>, SdoError> {
    let mut reqs = vec![first];
    for _ in 0..1000 {
        for req in reqs.drain(..) {
            if !drop(&req) {
                node.handle_frame(0, &CanFrame::new(client.request_id(), &req).unwrap(), &mut ());
            }
        }
        let mut steps = Vec::new();
        while let Some(f) = node.poll_transmit() {
            if f.id() == client.response_id() {
                steps.push(client.handle_response(0, f.data()));
            }
        }
        for step in steps {
            match step {
                Step::Send(next) => reqs.push(next),
                Step::SendBlock(next) => reqs.extend(next),
                Step::Done(r, end) => {
                    if let Some(e) = end {
                        node.handle_frame(0, &CanFrame::new(client.request_id(), &e).unwrap(), &mut ());
                    }
                    return r;
                }
                Step::Ignore => {}
            }
        }
        if reqs.is_empty() {
            // Nothing to send and not done: what the node sent was not enough; a timeout.
            return client.handle_timeout(u64::MAX).map_or(Err(SdoError::Timeout(0)), |s| match s {
                Step::Done(r, _) => r,
                _ => Err(SdoError::Timeout(0)),
            });
        }
    }
    panic!("transfer did not end")
}

fn node() -> Node<RamNvm> {
    let mut n = Node::new(16, RamNvm::default(), 0);
    while n.poll_transmit().is_some() {}
    n
}

#[test]
fn expedited_and_segmented_round_trips() {
    let mut n = node();
    let mut c = SdoClient::new(16);
    let f = c.upload(0, 0x1017, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), 1000u16.to_le_bytes());
    let f = c.download(0, 0x1017, 0, &250u16.to_le_bytes());
    transfer(&mut n, &mut c, f).unwrap();
    let f = c.upload(0, 0x1008, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), b"myohand");
    let f = c.download(0, 0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
    transfer(&mut n, &mut c, f).unwrap();
    let f = c.download(0, 0x2F01, 0, b"a label of some length");
    transfer(&mut n, &mut c, f).unwrap();
    let f = c.upload(0, 0x2F01, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), b"a label of some length");
}

#[test]
fn an_abort_from_the_node_is_reported_with_its_code() {
    let mut n = node();
    let mut c = SdoClient::new(16);
    let f = c.upload(0, 0x5555, 0);
    assert_eq!(transfer(&mut n, &mut c, f), Err(SdoError::Aborted(AbortCode::NO_OBJECT)));
    assert!(!c.busy());
}

#[test]
fn an_expedited_upload_without_size_is_accepted() {
    // canopen-rs bug 4a: it rejected a legal 0x42 response with abort 0x08000000.
    let mut c = SdoClient::new(16);
    c.upload(0, 0x2000, 0);
    match c.handle_response(0, &[0x42, 0x00, 0x20, 0x00, 4, 0, 0, 0]) {
        Step::Done(Ok(d), None) => assert_eq!(d, vec![4, 0, 0, 0]),
        s => panic!("{s:?}"),
    }
}

#[test]
fn a_response_for_another_object_is_refused_and_aborted() {
    // canopen-rs bug 4b: it accepted a response for 0x9999:9 while reading 0x2000:0.
    let mut c = SdoClient::new(16);
    c.upload(0, 0x2000, 0);
    match c.handle_response(0, &[0x4F, 0x99, 0x99, 0x09, 1, 0, 0, 0]) {
        Step::Done(Err(SdoError::Protocol(_)), Some(abort)) => assert_eq!(abort[0], 0x80),
        s => panic!("{s:?}"),
    }
}

#[test]
fn more_data_than_announced_is_refused() {
    // canopen-rs bug 4c: it accepted 7 bytes after the server declared 2.
    let mut c = SdoClient::new(16);
    c.upload(0, 0x1008, 0);
    assert_eq!(c.handle_response(0, &[0x41, 0x08, 0x10, 0x00, 2, 0, 0, 0]), Step::Send([0x60, 0, 0, 0, 0, 0, 0, 0]));
    match c.handle_response(0, &[0x01, b'a', b'b', b'c', b'd', b'e', b'f', b'g']) {
        Step::Done(Err(SdoError::Protocol(_)), Some(abort)) => {
            assert_eq!(u32::from_le_bytes(abort[4..8].try_into().unwrap()), 0x0607_0012)
        }
        s => panic!("{s:?}"),
    }
}

#[test]
fn a_silent_node_times_out_and_the_transfer_is_aborted_on_the_bus() {
    let mut c = SdoClient::new(16);
    c.upload(0, 0x1017, 0);
    assert!(c.handle_timeout(999_999).is_none());
    match c.handle_timeout(1_000_000) {
        Some(Step::Done(Err(SdoError::Timeout(1000)), Some(abort))) => {
            assert_eq!(u32::from_le_bytes(abort[4..8].try_into().unwrap()), 0x0504_0000)
        }
        s => panic!("{s:?}"),
    }
}

#[test]
fn a_toggle_error_in_a_segmented_upload_aborts() {
    let mut c = SdoClient::new(16);
    c.upload(0, 0x1008, 0);
    c.handle_response(0, &[0x41, 0x08, 0x10, 0x00, 14, 0, 0, 0]);
    match c.handle_response(0, &[0x10, 1, 2, 3, 4, 5, 6, 7]) {
        Step::Done(Err(SdoError::Protocol(_)), Some(a)) => {
            assert_eq!(u32::from_le_bytes(a[4..8].try_into().unwrap()), 0x0503_0000)
        }
        s => panic!("{s:?}"),
    }
}

#[test]
fn block_download_and_upload_round_trip_with_the_crc() {
    let mut n = node();
    let mut c = SdoClient::new(16);
    // The label, unlocked first: 0x2F00:1 takes the access key.
    let f = c.download(0, 0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
    transfer(&mut n, &mut c, f).unwrap();
    let text = b"left hand, fitted 2026-12-13";
    let f = c.download_block(0, 0x2F01, 0, text);
    transfer(&mut n, &mut c, f).unwrap();
    let f = c.upload_block(0, 0x2F01, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), text);
    // Small blocks: several acknowledgements.
    c.blksize = 2;
    let f = c.upload_block(0, 0x1008, 0);
    let name = transfer(&mut n, &mut c, f).unwrap();
    let f = c.upload(0, 0x1008, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), name);
}

#[test]
fn a_lost_block_segment_is_sent_again_after_the_acknowledgement() {
    let mut n = node();
    let mut c = SdoClient::new(16);
    let f = c.download(0, 0x2F00, 1, &myohand_od::table::FACTORY_KEY.to_le_bytes());
    transfer(&mut n, &mut c, f).unwrap();
    let text = b"0123456789abcdefghijklmnop";
    let f = c.download_block(0, 0x2F01, 0, text);
    // The second segment (sequence 2, not last) is lost once.
    let mut lost = false;
    let r = transfer_dropping(&mut n, &mut c, f, &mut |req| {
        if !lost && req[0] == 0x02 {
            lost = true;
            return true;
        }
        false
    });
    assert!(lost);
    r.unwrap();
    let f = c.upload(0, 0x2F01, 0);
    assert_eq!(transfer(&mut n, &mut c, f).unwrap(), text, "the whole text arrived in order");
}

#[test]
fn a_lost_segment_of_a_block_upload_is_acknowledged_short_and_received_again() {
    let mut c = SdoClient::new(16);
    c.blksize = 3;
    let _ = c.upload_block(0, 0x2F01, 0);
    // 17 bytes in three segments: 7 + 7 + 3 (4 unused in the last).
    let data: Vec<u8> = (0u8..17).collect();
    let seg = |seq: u8, k: usize, last: bool| {
        let mut f = [0u8; 8];
        f[0] = seq | if last { 0x80 } else { 0 };
        let to = (k * 7 + 7).min(17);
        f[1..1 + to - k * 7].copy_from_slice(&data[k * 7..to]);
        f
    };
    assert_eq!(c.handle_response(0, &[0xC6, 0x01, 0x2F, 0, 17, 0, 0, 0]), Step::Send([0xA3, 0, 0, 0, 0, 0, 0, 0]));
    assert_eq!(c.handle_response(0, &seg(1, 0, false)), Step::Ignore);
    // Segment 2 is lost; 3 (the last) arrives: acknowledged up to 1.
    assert_eq!(c.handle_response(0, &seg(3, 2, true)), Step::Send([0xA2, 1, 3, 0, 0, 0, 0, 0]));
    // The server sends again from segment 2, numbering from 1.
    assert_eq!(c.handle_response(0, &seg(1, 1, false)), Step::Ignore);
    assert_eq!(c.handle_response(0, &seg(2, 2, true)), Step::Send([0xA2, 2, 3, 0, 0, 0, 0, 0]));
    let crc = canopen_rs::sdo::block::crc16(&data).to_le_bytes();
    let end = [0xC1 | (4 << 2), crc[0], crc[1], 0, 0, 0, 0, 0];
    assert_eq!(c.handle_response(0, &end), Step::Done(Ok(data.clone()), Some([0xA1, 0, 0, 0, 0, 0, 0, 0])));
    // A wrong CRC is refused and aborted.
    let _ = c.upload_block(0, 0x2F01, 0);
    c.handle_response(0, &[0xC6, 0x01, 0x2F, 0, 3, 0, 0, 0]);
    c.handle_response(0, &[0x81, 1, 2, 3, 0, 0, 0, 0]);
    assert!(
        matches!(c.handle_response(0, &[0xC1 | (4 << 2), 0, 0, 0, 0, 0, 0, 0]), Step::Done(Err(SdoError::Protocol(_)), Some(a)) if a[0] == 0x80)
    );
}

/// A server that announces or streams more than the client's cap is aborted with
/// 0x05040005 at the cap, never held: segmented without a size, a size announced over the
/// cap, and a block upload that never ends.
#[test]
fn an_upload_past_the_clients_cap_is_aborted_not_held() {
    let abort_code = |s: Step| match s {
        Step::Done(Err(SdoError::Protocol(_)), Some(a)) => u32::from_le_bytes(a[4..8].try_into().unwrap()),
        s => panic!("{s:?}"),
    };
    // Segmented, no size: the segments go on past the cap.
    let mut c = SdoClient::new(16);
    c.max_upload = 70;
    c.upload(0, 0x1008, 0);
    assert_eq!(c.handle_response(0, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0]), Step::Send([0x60, 0, 0, 0, 0, 0, 0, 0]));
    // Segments until the client ends the transfer: its last step.
    let stream = |c: &mut SdoClient, segment: &dyn Fn(usize) -> u8| {
        (0..1000)
            .map(|i| c.handle_response(0, &[segment(i), 1, 2, 3, 4, 5, 6, 7]))
            .find(|s| matches!(s, Step::Done(..)))
    };
    let last = stream(&mut c, &|i| ((i % 2) as u8) << 4).expect("ended");
    assert_eq!(abort_code(last), 0x0504_0005, "past 70 bytes");
    assert!(!c.busy());
    // A size announced over the cap: refused at once.
    let mut c = SdoClient::new(16);
    c.upload(0, 0x1008, 0);
    let big = (myohand_master::sdo_client::MAX_UPLOAD as u32 + 1).to_le_bytes();
    assert_eq!(
        abort_code(c.handle_response(0, &[0x41, 0x08, 0x10, 0x00, big[0], big[1], big[2], big[3]])),
        0x0504_0005
    );
    // A block upload with no size that streams on.
    let mut c = SdoClient::new(16);
    c.max_upload = 100;
    c.upload_block(0, 0x1008, 0);
    assert_eq!(c.handle_response(0, &[0xC0, 0x08, 0x10, 0x00, 0, 0, 0, 0]), Step::Send([0xA3, 0, 0, 0, 0, 0, 0, 0]));
    let last = stream(&mut c, &|i| (i % 127) as u8 + 1).expect("ended");
    assert_eq!(abort_code(last), 0x0504_0005);
    // An expedited answer over a cap under 4 bytes (found by fuzz/sdo_client: it was let through).
    let mut c = SdoClient::new(16);
    c.max_upload = 1;
    c.upload(0, 0x2100, 1);
    assert_eq!(abort_code(c.handle_response(0, &[0x43, 0x00, 0x21, 0x01, 1, 2, 3, 4])), 0x0504_0005);
    assert!(!c.busy());
}
