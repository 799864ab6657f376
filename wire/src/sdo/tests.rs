//! The codec against frames written out from CiA 301's figures (not from this code), and
//! decode/encode agreeing on every 8 bytes.

extern crate std;

use super::*;
use proptest::prelude::*;

const AT: Address = Address::new(0x1017, 0);
const TEXT: Address = Address::new(0x1008, 0);

fn req(r: SdoRequest) -> [u8; 8] {
    r.encode()
}

#[test]
fn expedited_downloads_carry_their_size_in_n() {
    let one = SdoRequest::InitiateDownload {
        at: Address::new(0x2100, 3),
        download: Download::Expedited(Expedited::sized(&[7]).unwrap()),
    };
    assert_eq!(req(one), [0x2F, 0x00, 0x21, 3, 7, 0, 0, 0]);
    let two = SdoRequest::InitiateDownload {
        at: AT,
        download: Download::Expedited(Expedited::sized(&[0xE8, 0x03]).unwrap()),
    };
    assert_eq!(req(two), [0x2B, 0x17, 0x10, 0, 0xE8, 0x03, 0, 0]);
    let three = Expedited::sized(&[1, 2, 3]).unwrap();
    assert_eq!(req(SdoRequest::InitiateDownload { at: AT, download: Download::Expedited(three) })[0], 0x27);
    let four = Expedited::sized(&[1, 2, 3, 4]).unwrap();
    assert_eq!(req(SdoRequest::InitiateDownload { at: AT, download: Download::Expedited(four) })[0], 0x23);
    let no_size =
        SdoRequest::InitiateDownload { at: AT, download: Download::Expedited(Expedited::without_size([9, 0, 0, 0])) };
    assert_eq!(req(no_size)[0], 0x22);
    assert_eq!(SdoRequest::decode(&[0x2B, 0x17, 0x10, 0, 0xE8, 0x03, 0xAA, 0xBB]).unwrap(), two);
    assert_eq!(Expedited::sized(&[]), None);
    assert_eq!(Expedited::sized(&[0; 5]), None);
}

#[test]
fn a_segmented_download_announces_its_size_then_sends_toggled_segments() {
    let init = SdoRequest::InitiateDownload { at: TEXT, download: Download::Segmented { size: Some(20) } };
    assert_eq!(req(init), [0x21, 0x08, 0x10, 0, 20, 0, 0, 0]);
    let seg = SdoRequest::DownloadSegment { toggle: false, chunk: Chunk::new(b"myohand"), last: false };
    assert_eq!(req(seg), [0x00, b'm', b'y', b'o', b'h', b'a', b'n', b'd']);
    // Toggle 1, 3 bytes (4 unused), last: 0b0001_1001.
    let end = SdoRequest::DownloadSegment { toggle: true, chunk: Chunk::new(b"abc"), last: true };
    assert_eq!(req(end), [0x19, b'a', b'b', b'c', 0, 0, 0, 0]);
    let SdoRequest::DownloadSegment { chunk, .. } = SdoRequest::decode(&[0x19, 1, 2, 3, 9, 9, 9, 9]).unwrap() else {
        panic!("a segment")
    };
    assert_eq!(chunk.data(), &[1, 2, 3], "the unused bytes are not data");
    assert_eq!(SdoResponse::decode(&[0x30, 0, 0, 0, 0, 0, 0, 0]), Ok(SdoResponse::DownloadSegmentAck { toggle: true }));
    assert_eq!(SdoResponse::DownloadInitiated { at: TEXT }.encode(), [0x60, 0x08, 0x10, 0, 0, 0, 0, 0]);
}

#[test]
fn uploads_expedited_and_segmented() {
    assert_eq!(req(SdoRequest::InitiateUpload { at: AT }), [0x40, 0x17, 0x10, 0, 0, 0, 0, 0]);
    let r = SdoResponse::decode(&[0x4B, 0x17, 0x10, 0, 0xE8, 0x03, 0, 0]).unwrap();
    let SdoResponse::UploadExpedited { at, data } = r else { panic!("{r:?}") };
    assert_eq!((at, data.data()), (AT, &[0xE8, 0x03][..]));
    let r = SdoResponse::decode(&[0x42, 0x17, 0x10, 0, 1, 2, 3, 4]).unwrap();
    let SdoResponse::UploadExpedited { data, .. } = r else { panic!("{r:?}") };
    assert_eq!((data.size(), data.data()), (None, &[1, 2, 3, 4][..]), "size not indicated: the four bytes");
    assert_eq!(
        SdoResponse::decode(&[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]),
        Ok(SdoResponse::UploadSegmented { at: TEXT, size: Some(20) })
    );
    assert_eq!(req(SdoRequest::UploadSegment { toggle: true }), [0x70, 0, 0, 0, 0, 0, 0, 0]);
    let last = SdoResponse::UploadSegment { toggle: false, chunk: Chunk::new(&[5; 6]), last: true };
    assert_eq!(last.encode(), [0x03, 5, 5, 5, 5, 5, 5, 0]);
}

#[test]
fn an_abort_carries_the_object_and_the_code_little_endian() {
    let a = SdoResponse::Abort { at: Address::new(0x2100, 1), code: AbortCode::VALUE_TOO_HIGH };
    assert_eq!(a.encode(), [0x80, 0x00, 0x21, 1, 0x31, 0x00, 0x09, 0x06]);
    assert_eq!(
        SdoRequest::decode(&a.encode()),
        Ok(SdoRequest::Abort { at: Address::new(0x2100, 1), code: AbortCode::VALUE_TOO_HIGH })
    );
    assert!(is_abort(&a.encode()));
    assert!(!is_abort(&[0x80, 0, 0]));
}

#[test]
fn block_download_initiate_ack_and_end() {
    let init = SdoRequest::BlockDownloadInitiate { at: TEXT, crc: true, size: Some(900) };
    assert_eq!(req(init), [0xC6, 0x08, 0x10, 0, 0x84, 0x03, 0, 0]);
    assert_eq!(
        SdoRequest::decode(&[0xC0, 0x08, 0x10, 0, 0, 0, 0, 0]),
        Ok(SdoRequest::BlockDownloadInitiate { at: TEXT, crc: false, size: None })
    );
    let ack = SdoResponse::BlockDownloadInitiated { at: TEXT, crc: true, blksize: 32 };
    assert_eq!(ack.encode(), [0xA4, 0x08, 0x10, 0, 32, 0, 0, 0]);
    assert_eq!(SdoResponse::BlockDownloadAck { ackseq: 5, blksize: 32 }.encode(), [0xA2, 5, 32, 0, 0, 0, 0, 0]);
    // End: 3 unused bytes, CRC 0x1234: 0b110_011_01.
    assert_eq!(req(SdoRequest::BlockDownloadEnd { unused: 3, crc: 0x1234 }), [0xCD, 0x34, 0x12, 0, 0, 0, 0, 0]);
    assert_eq!(SdoResponse::BlockDownloadEnded.encode(), [0xA1, 0, 0, 0, 0, 0, 0, 0]);
}

#[test]
fn block_upload_initiate_start_ack_and_end() {
    let init = SdoRequest::BlockUploadInitiate { at: TEXT, crc: true, blksize: 127, pst: 0 };
    assert_eq!(req(init), [0xA4, 0x08, 0x10, 0, 127, 0, 0, 0]);
    assert_eq!(req(SdoRequest::BlockUploadStart), [0xA3, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(req(SdoRequest::BlockUploadAck { ackseq: 127, blksize: 127 }), [0xA2, 127, 127, 0, 0, 0, 0, 0]);
    assert_eq!(req(SdoRequest::BlockUploadEnded), [0xA1, 0, 0, 0, 0, 0, 0, 0]);
    let up = SdoResponse::BlockUploadInitiated { at: TEXT, crc: true, size: Some(900) };
    assert_eq!(up.encode(), [0xC6, 0x08, 0x10, 0, 0x84, 0x03, 0, 0]);
    assert_eq!(
        SdoResponse::decode(&[0xC9, 0xCD, 0xAB, 0, 0, 0, 0, 0]),
        Ok(SdoResponse::BlockUploadEnd { unused: 2, crc: 0xABCD })
    );
}

#[test]
fn block_segments_carry_their_sequence_and_the_last_flag() {
    let s = BlockSegment::new(127, &[1, 2, 3], true);
    assert_eq!(s.encode(), [0xFF, 1, 2, 3, 0, 0, 0, 0]);
    assert_eq!(BlockSegment::decode(&[0x05, 9, 9, 9, 9, 9, 9, 9]).map(|s| (s.seq, s.last)), Ok((5, false)));
    assert!(BlockSegment::decode(&[0x00, 0, 0, 0, 0, 0, 0, 0]).is_err(), "sequence 0");
    assert!(BlockSegment::decode(&[0x01, 0]).is_err());
}

#[test]
fn the_block_crc_is_crc16_xmodem() {
    // The CRC-16/XMODEM check value of "123456789".
    assert_eq!(block_crc(b"123456789"), 0x31C3);
    assert_eq!(block_crc(&[]), 0);
}

#[test]
fn malformed_frames_are_refused_with_their_multiplexer() {
    assert_eq!(
        SdoRequest::decode(&[0x40, 0x17, 0x10, 0, 0, 0, 0]),
        Err(Malformed { at: Address::new(0, 0) }),
        "7 bytes"
    );
    assert_eq!(
        SdoRequest::decode(&[0xE0, 0x17, 0x10, 2, 0, 0, 0, 0]),
        Err(Malformed { at: Address::new(0x1017, 2) }),
        "ccs 7"
    );
    assert!(SdoRequest::decode(&[0x41, 0x17, 0x10, 0, 0, 0, 0, 0]).is_err(), "an upload request with a reserved bit");
    assert!(SdoRequest::decode(&[0x61, 0, 0, 0, 0, 0, 0, 0]).is_err(), "an upload segment request with a reserved bit");
    assert!(SdoRequest::decode(&[0x30, 0x17, 0x10, 0, 0, 0, 0, 0]).is_err(), "a download initiate with bit 4");
    assert!(SdoRequest::decode(&[0xAB, 0, 0, 0, 0, 0, 0, 0]).is_err(), "a block upload command with a reserved bit");
    assert!(SdoResponse::decode(&[0xE0, 0, 0, 0, 0, 0, 0, 0]).is_err(), "scs 7");
    assert!(SdoResponse::decode(&[0x61, 0, 0, 0, 0, 0, 0, 0]).is_err(), "a download response with a reserved bit");
    assert!(SdoResponse::decode(&[0xA3, 0, 0, 0, 0, 0, 0, 0]).is_err(), "no block download subcommand 3");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    /// Whatever a request decodes to, it encodes to a frame that decodes to the same thing,
    /// and the encoding keeps every byte the request carries.
    #[test]
    fn requests_decode_encode_agree(f in proptest::array::uniform8(any::<u8>())) {
        if let Ok(r) = SdoRequest::decode(&f) {
            prop_assert_eq!(SdoRequest::decode(&r.encode()), Ok(r));
            if !matches!(r, SdoRequest::Abort { .. }) {
                prop_assert_eq!(r.encode()[0], f[0], "the command byte is kept (an abort's reserved bits are not)");
            }
        }
    }

    #[test]
    fn responses_decode_encode_agree(f in proptest::array::uniform8(any::<u8>())) {
        if let Ok(r) = SdoResponse::decode(&f) {
            prop_assert_eq!(SdoResponse::decode(&r.encode()), Ok(r));
            prop_assert_eq!(r.encode()[0], f[0], "the command byte is kept");
        }
    }

    #[test]
    fn no_frame_of_any_length_panics(data in proptest::collection::vec(any::<u8>(), 0..12)) {
        let _ = SdoRequest::decode(&data);
        let _ = SdoResponse::decode(&data);
        let _ = BlockSegment::decode(&data);
    }
}
