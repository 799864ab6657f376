//! The SDO client against the hand's node (in memory), and the client side of canopen-rs's
//! bug 4, each a regression test.

use myohand_device::{AbortCode, CanFrame, Node, RamNvm};
use myohand_gateway::sdo_client::{SdoClient, SdoError, Step};

fn transfer(node: &mut Node<RamNvm>, client: &mut SdoClient, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
    let mut req = first;
    for _ in 0..100 {
        node.handle_frame(0, &CanFrame::new(client.request_id(), &req).unwrap(), &mut ());
        let mut step = Step::Ignore;
        while let Some(f) = node.poll_transmit() {
            if f.id() == client.response_id() {
                step = client.handle_response(0, f.data());
            }
        }
        match step {
            Step::Send(next) => req = next,
            Step::Done(r, _) => return r,
            Step::Ignore => panic!("no answer"),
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
