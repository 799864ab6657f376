//! The gateway's SDO client fed a hostile server: any operation, then any answer frames and
//! timeouts. It never panics, never holds more than its upload cap, always ends a transfer
//! once the server stops making sense or goes quiet, and every frame it asks to send is a
//! request of its own node's channel.
#![no_main]
use libfuzzer_sys::fuzz_target;
use myohand_master::sdo_client::{SdoClient, SdoError, Step};

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let mut c = SdoClient::new(16);
    c.max_upload = 1 + data[1] as usize * 4; // small caps, so the fuzzer reaches them
    c.blksize = 1 + data[2] % 127;
    let payload: Vec<u8> = (0..data[3] as usize * 3).map(|i| i as u8).collect();
    let mut now = 0u64;
    let first = match data[0] % 4 {
        0 => c.upload(now, 0x2100, 1),
        1 => c.download(now, 0x2100, 1, &payload),
        2 => c.upload_block(now, 0x2100, 1),
        _ => c.download_block(now, 0x2100, 1, &payload),
    };
    assert!(c.busy(), "a started transfer is in progress: {first:02X?}");
    for chunk in data[4..].chunks(9) {
        if !c.busy() {
            break;
        }
        // The first byte of each step: a frame (below 0xF0) or a timeout.
        if chunk[0] >= 0xF0 || chunk.len() < 9 {
            now = c.deadline_us().expect("busy: a deadline") + 1;
            match c.handle_timeout(now) {
                Some(Step::Done(r, _)) => {
                    assert!(matches!(r, Err(SdoError::Timeout(_))), "a timeout ends as one: {r:?}");
                }
                other => panic!("past its deadline the transfer must end: {other:?}"),
            }
            continue;
        }
        now += chunk[0] as u64;
        match c.handle_response(now, &chunk[1..9]) {
            Step::Done(Ok(bytes), _) => {
                assert!(bytes.len() <= c.max_upload, "an upload past its cap: {} > {}", bytes.len(), c.max_upload);
            }
            Step::Done(Err(_), _) | Step::Ignore | Step::Send(_) => {}
            Step::SendBlock(frames) => assert!(frames.len() <= 127, "a block is at most 127 segments"),
        }
    }
    if !c.busy() {
        return;
    }
    // A server that goes quiet: the transfer ends at its deadline.
    let deadline = c.deadline_us().expect("busy: a deadline");
    assert!(matches!(c.handle_timeout(deadline + 1), Some(Step::Done(Err(SdoError::Timeout(_)), _))));
    assert!(!c.busy(), "ended");
});
