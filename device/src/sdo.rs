//! SDO server (CiA 301 7.2.4): expedited, segmented and block transfers, upload and
//! download, with the CRC of block transfers. Strict: a request is exactly 8 bytes (others
//! get no answer), sizes must match the entry, toggles must alternate, and an idle transfer
//! is aborted after its timeout. Every other request gets exactly one answer.
//!
//! The server owns only the transfer state; the dictionary behind it (existence, access,
//! range, lock, the application's veto) is the [`SdoDictionary`] the node passes in.

use myohand_wire::sdo::{self, Address, BlockSegment, Chunk, Download, Expedited, Malformed, SdoRequest, SdoResponse};

use crate::abort::AbortCode;

/// Largest object served (bytes): the text entries' capacity.
pub const MAX_OBJECT: usize = myohand_od::table::TEXT_CAPACITY;
/// Sub-block size this server asks for and offers (segments).
pub const BLOCK_SIZE: u8 = 32;
/// Inactivity after which a segmented or block transfer is aborted.
pub const TIMEOUT_US: u64 = 1_000_000;

/// The object dictionary as the SDO server needs it.
pub trait SdoDictionary {
    /// Checks that `index:sub` may be read; returns its bytes into `buf` (the server's
    /// capacity) and their count.
    fn read(&mut self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, AbortCode>;
    /// Checks, before any data, that `index:sub` may be written; returns its capacity in
    /// bytes and whether the size is fixed (numbers) or up to that capacity (text).
    fn writable(&mut self, index: u16, sub: u8) -> Result<(usize, bool), AbortCode>;
    /// Validates and commits a complete value (all checks again: range, lock, the hook).
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode>;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Transfer {
    Idle,
    SegDownload { index: u16, sub: u8, size: Option<usize>, toggle: u8 },
    SegUpload { index: u16, sub: u8, toggle: u8, pos: usize },
    BlockDownload { index: u16, sub: u8, size: Option<usize>, crc: bool, expect_seq: u8, last_done: bool },
    BlockDownloadEnd { index: u16, sub: u8, size: Option<usize>, crc: bool },
    BlockUploadStart { index: u16, sub: u8, blksize: u8, crc: bool },
    BlockUploading { index: u16, sub: u8, blksize: u8, crc: bool, pos: usize },
    BlockUploadEnd { index: u16, sub: u8 },
}

/// A block upload's sub-block being sent: the next segment's byte position and sequence
/// number, and the client's block size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct SubBlock {
    pos: usize,
    seq: u8,
    blksize: u8,
}

/// The server's transfer state machine, for objects of up to `N` bytes.
///
/// A block upload's sub-block (up to the client's 127 segments) is not built at once: the
/// node pulls its segments one by one with [`SdoServer::poll_transmit`] as the bus takes
/// them, so no queue bounds what a client may ask for.
#[derive(Clone, Debug)]
pub struct SdoServer<const N: usize = MAX_OBJECT> {
    transfer: Transfer,
    /// The value in transfer.
    buf: [u8; N],
    /// Bytes in transfer; while a block download runs it counts the padding of the last
    /// segment too, which may run past `N` (those bytes are not kept).
    len: usize,
    deadline_us: u64,
    sub_block: Option<SubBlock>,
}

impl<const N: usize> Default for SdoServer<N> {
    fn default() -> Self {
        SdoServer::new()
    }
}

/// An abort frame.
pub fn abort_frame(index: u16, sub: u8, code: AbortCode) -> [u8; 8] {
    SdoResponse::Abort { at: Address::new(index, sub), code }.encode()
}

impl<const N: usize> SdoServer<N> {
    pub const fn new() -> SdoServer<N> {
        SdoServer { transfer: Transfer::Idle, buf: [0; N], len: 0, deadline_us: 0, sub_block: None }
    }

    /// The next segment of a block upload's sub-block, if one is being sent.
    pub fn poll_transmit(&mut self) -> Option<[u8; 8]> {
        let sb = self.sub_block?;
        let n = (self.len - sb.pos).min(7);
        let last = sb.pos + n >= self.len;
        let segment = BlockSegment::new(sb.seq, &self.buf[sb.pos..sb.pos + n], last);
        self.sub_block = (!last && sb.seq < sb.blksize).then_some(SubBlock { pos: sb.pos + n, seq: sb.seq + 1, ..sb });
        Some(segment.encode())
    }

    /// Is a segmented or block transfer in progress?
    pub fn busy(&self) -> bool {
        self.transfer != Transfer::Idle
    }

    /// When the transfer in progress times out.
    pub fn deadline_us(&self) -> Option<u64> {
        self.busy().then_some(self.deadline_us)
    }

    /// Abandons the transfer in progress (NMT reset, for example) without a frame.
    pub fn reset(&mut self) {
        self.transfer = Transfer::Idle;
        self.len = 0;
        self.sub_block = None;
    }

    /// Aborts a transfer idle past its timeout; returns the abort frame to send.
    pub fn handle_timeout(&mut self, now_us: u64) -> Option<[u8; 8]> {
        if !self.busy() || now_us < self.deadline_us {
            return None;
        }
        let at = self.current_addr();
        self.reset();
        Some(SdoResponse::Abort { at, code: AbortCode::TIMEOUT }.encode())
    }

    fn current_addr(&self) -> Address {
        let (index, sub) = match self.transfer {
            Transfer::Idle => (0, 0),
            Transfer::SegDownload { index, sub, .. }
            | Transfer::SegUpload { index, sub, .. }
            | Transfer::BlockDownload { index, sub, .. }
            | Transfer::BlockDownloadEnd { index, sub, .. }
            | Transfer::BlockUploadStart { index, sub, .. }
            | Transfer::BlockUploading { index, sub, .. }
            | Transfer::BlockUploadEnd { index, sub } => (index, sub),
        };
        Address::new(index, sub)
    }

    fn fail(&mut self, at: Address, code: AbortCode, out: &mut impl FnMut([u8; 8])) {
        self.reset();
        out(SdoResponse::Abort { at, code }.encode());
    }

    /// Handles one request frame's data; every response frame goes to `out`.
    pub fn handle(&mut self, now_us: u64, data: &[u8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        if data.len() != 8 {
            return; // not an SDO request: CiA 301 SDO frames are 8 bytes
        }
        self.deadline_us = now_us.saturating_add(TIMEOUT_US);
        // Segments of a sub-block not sent by now are stale: the client has moved on.
        self.sub_block = None;
        // Block download sub-block segments carry no command specifier: in that state every
        // frame but an abort is one.
        if let Transfer::BlockDownload { .. } = self.transfer {
            if !sdo::is_abort(data) {
                match BlockSegment::decode(data) {
                    Ok(segment) => self.block_segment(segment, out),
                    Err(_) => self.fail(self.current_addr(), AbortCode::BAD_SEQUENCE, out),
                }
                return;
            }
        }
        let req = match SdoRequest::decode(data) {
            Ok(req) => req,
            Err(Malformed { at }) => {
                let at = if self.busy() { self.current_addr() } else { at };
                return self.fail(at, AbortCode::BAD_COMMAND, out);
            }
        };
        match req {
            SdoRequest::Abort { .. } => self.reset(), // from the client: abandon silently
            SdoRequest::InitiateDownload { at, download } => self.initiate_download(at, download, dict, out),
            SdoRequest::DownloadSegment { toggle, chunk, last } => {
                self.download_segment(toggle, chunk, last, dict, out)
            }
            SdoRequest::InitiateUpload { at } => self.initiate_upload(at, dict, out),
            SdoRequest::UploadSegment { toggle } => self.upload_segment(toggle, out),
            SdoRequest::BlockDownloadInitiate { at, crc, size } => {
                self.block_download_initiate(at, crc, size, dict, out)
            }
            SdoRequest::BlockDownloadEnd { unused, crc } => self.block_download_end(unused, crc, dict, out),
            SdoRequest::BlockUploadInitiate { at, crc, blksize, .. } => {
                self.block_upload_initiate(at, crc, blksize, dict, out)
            }
            SdoRequest::BlockUploadStart => match self.transfer {
                Transfer::BlockUploadStart { index, sub, blksize, crc } => {
                    self.send_sub_block(index, sub, blksize, crc, 0)
                }
                _ => self.fail(self.current_addr(), AbortCode::BAD_COMMAND, out),
            },
            SdoRequest::BlockUploadAck { ackseq, blksize } => self.block_upload_ack(ackseq, blksize, out),
            SdoRequest::BlockUploadEnded => match self.transfer {
                Transfer::BlockUploadEnd { .. } => self.reset(),
                _ => self.fail(self.current_addr(), AbortCode::BAD_COMMAND, out),
            },
        }
    }

    /// The start of every download: the entry must take writes, and an announced size must
    /// fit it. Its capacity and whether the size is fixed, or `None` once the abort is out.
    fn open_download(
        &mut self,
        at: Address,
        announced: Option<usize>,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) -> Option<(usize, bool)> {
        self.reset();
        let checked = dict.writable(at.index, at.sub).and_then(|(capacity, fixed)| {
            announced.map_or(Ok(()), |n| check_size(n, capacity, fixed)).map(|()| (capacity, fixed))
        });
        checked.map_err(|code| self.fail(at, code, out)).ok()
    }

    fn initiate_download(
        &mut self,
        at: Address,
        download: Download,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) {
        let announced = match download {
            Download::Expedited(_) => None,
            Download::Segmented { size } => size.map(|n| n as usize),
        };
        let Some((capacity, fixed)) = self.open_download(at, announced, dict, out) else { return };
        let size = match download {
            Download::Expedited(e) => {
                let data = match e.size() {
                    Some(_) => e.data(),
                    // Size not indicated: the entry's own size.
                    None if fixed => &e.bytes()[..capacity.min(4)],
                    // Text without a size: the four bytes, up to the first NUL.
                    None => {
                        let b = e.bytes();
                        &b[..b.iter().position(|&c| c == 0).unwrap_or(4)]
                    }
                };
                if let Err(code) = check_size(data.len(), capacity, fixed) {
                    return self.fail(at, code, out);
                }
                match dict.write(at.index, at.sub, data) {
                    Ok(()) => out(SdoResponse::DownloadInitiated { at }.encode()),
                    Err(code) => self.fail(at, code, out),
                }
                return;
            }
            Download::Segmented { .. } => announced,
        };
        self.transfer = Transfer::SegDownload { index: at.index, sub: at.sub, size, toggle: 0 };
        out(SdoResponse::DownloadInitiated { at }.encode());
    }

    fn download_segment(
        &mut self,
        toggle_bit: bool,
        chunk: Chunk,
        last: bool,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) {
        let Transfer::SegDownload { index, sub, size, toggle } = self.transfer else {
            return self.fail(Address::new(0, 0), AbortCode::BAD_COMMAND, out);
        };
        let at = Address::new(index, sub);
        if u8::from(toggle_bit) != toggle {
            return self.fail(at, AbortCode::TOGGLE_BIT, out);
        }
        let n = chunk.len();
        if self.len + n > N || size.is_some_and(|s| self.len + n > s) {
            // More data than the entry or the announced size holds.
            return self.fail(at, AbortCode::TOO_LONG, out);
        }
        self.buf[self.len..self.len + n].copy_from_slice(chunk.data());
        self.len += n;
        let ack = SdoResponse::DownloadSegmentAck { toggle: toggle_bit }.encode();
        if last {
            let len = self.len;
            if size.is_some_and(|s| s != len) {
                return self.fail(at, AbortCode::LENGTH_MISMATCH, out);
            }
            let data = self.buf;
            self.reset();
            match dict.write(index, sub, &data[..len]) {
                Ok(()) => out(ack),
                Err(code) => out(abort_frame(index, sub, code)),
            }
            return;
        }
        self.transfer = Transfer::SegDownload { index, sub, size, toggle: toggle ^ 1 };
        out(ack);
    }

    fn initiate_upload(&mut self, at: Address, dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        self.reset();
        let len = match dict.read(at.index, at.sub, &mut self.buf) {
            Ok(n) => n.min(N),
            Err(code) => return self.fail(at, code, out),
        };
        if let Some(data) = (len > 0).then(|| Expedited::sized(&self.buf[..len])).flatten() {
            out(SdoResponse::UploadExpedited { at, data }.encode());
            return;
        }
        self.len = len;
        self.transfer = Transfer::SegUpload { index: at.index, sub: at.sub, toggle: 0, pos: 0 };
        out(SdoResponse::UploadSegmented { at, size: Some(len as u32) }.encode());
    }

    fn upload_segment(&mut self, toggle_bit: bool, out: &mut impl FnMut([u8; 8])) {
        let Transfer::SegUpload { index, sub, toggle, pos } = self.transfer else {
            return self.fail(Address::new(0, 0), AbortCode::BAD_COMMAND, out);
        };
        if u8::from(toggle_bit) != toggle {
            return self.fail(Address::new(index, sub), AbortCode::TOGGLE_BIT, out);
        }
        let n = (self.len - pos).min(7);
        let last = pos + n >= self.len;
        let segment =
            SdoResponse::UploadSegment { toggle: toggle_bit, chunk: Chunk::new(&self.buf[pos..pos + n]), last };
        if last {
            self.reset();
        } else {
            self.transfer = Transfer::SegUpload { index, sub, toggle: toggle ^ 1, pos: pos + n };
        }
        out(segment.encode());
    }

    fn block_download_initiate(
        &mut self,
        at: Address,
        crc: bool,
        size: Option<u32>,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) {
        let size = size.map(|n| n as usize);
        if self.open_download(at, size, dict, out).is_none() {
            return;
        }
        self.transfer =
            Transfer::BlockDownload { index: at.index, sub: at.sub, size, crc, expect_seq: 1, last_done: false };
        out(SdoResponse::BlockDownloadInitiated { at, crc: true, blksize: BLOCK_SIZE }.encode());
    }

    fn block_download_end(
        &mut self,
        unused: u8,
        crc_got: u16,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) {
        let Transfer::BlockDownloadEnd { index, sub, size, crc } = self.transfer else {
            return self.fail(Address::new(0, 0), AbortCode::BAD_COMMAND, out);
        };
        let at = Address::new(index, sub);
        let unused = unused as usize;
        if unused > self.len || unused > 6 {
            return self.fail(at, AbortCode::LENGTH_MISMATCH, out);
        }
        let len = self.len - unused;
        if len > N {
            return self.fail(at, AbortCode::TOO_LONG, out);
        }
        if size.is_some_and(|s| s != len) {
            return self.fail(at, AbortCode::LENGTH_MISMATCH, out);
        }
        if crc && sdo::block_crc(&self.buf[..len]) != crc_got {
            return self.fail(at, AbortCode::CRC_ERROR, out);
        }
        let data = self.buf;
        self.reset();
        match dict.write(index, sub, &data[..len]) {
            Ok(()) => out(SdoResponse::BlockDownloadEnded.encode()),
            Err(code) => out(abort_frame(index, sub, code)),
        }
    }

    fn block_segment(&mut self, segment: BlockSegment, out: &mut impl FnMut([u8; 8])) {
        let Transfer::BlockDownload { index, sub, size, crc, expect_seq, last_done } = self.transfer else {
            return;
        };
        let BlockSegment { seq, last, data } = segment;
        let mut expect = expect_seq;
        let mut done = last_done;
        if seq == expect && !done {
            if self.len + 7 > N + 7 {
                return self.fail(Address::new(index, sub), AbortCode::TOO_LONG, out);
            }
            // Past N only the last segment's padding can fall (the end checks it).
            let room = N.saturating_sub(self.len).min(7);
            self.buf[self.len..self.len + room].copy_from_slice(&data[..room]);
            self.len += 7;
            expect += 1;
            done = last;
        }
        // Out-of-sequence segments are dropped: the ack below names the last good one and
        // the client repeats from there.
        // Acknowledge at the end of a sub-block or after its last segment.
        if seq == BLOCK_SIZE || last {
            out(SdoResponse::BlockDownloadAck { ackseq: expect - 1, blksize: BLOCK_SIZE }.encode());
            if done {
                self.transfer = Transfer::BlockDownloadEnd { index, sub, size, crc };
            } else {
                self.transfer = Transfer::BlockDownload { index, sub, size, crc, expect_seq: 1, last_done: false };
            }
            return;
        }
        self.transfer = Transfer::BlockDownload { index, sub, size, crc, expect_seq: expect, last_done: done };
    }

    fn block_upload_initiate(
        &mut self,
        at: Address,
        crc: bool,
        blksize: u8,
        dict: &mut impl SdoDictionary,
        out: &mut impl FnMut([u8; 8]),
    ) {
        self.reset();
        if blksize == 0 || blksize > sdo::MAX_BLOCK_SIZE {
            return self.fail(at, AbortCode::BAD_BLOCK_SIZE, out);
        }
        let len = match dict.read(at.index, at.sub, &mut self.buf) {
            Ok(n) => n.min(N),
            Err(code) => return self.fail(at, code, out),
        };
        self.len = len;
        self.transfer = Transfer::BlockUploadStart { index: at.index, sub: at.sub, blksize, crc };
        out(SdoResponse::BlockUploadInitiated { at, crc: true, size: Some(len as u32) }.encode());
    }

    fn block_upload_ack(&mut self, ackseq: u8, blksize: u8, out: &mut impl FnMut([u8; 8])) {
        let Transfer::BlockUploading { index, sub, blksize: _, crc, pos } = self.transfer else {
            return self.fail(self.current_addr(), AbortCode::BAD_COMMAND, out);
        };
        if blksize == 0 || blksize > sdo::MAX_BLOCK_SIZE {
            return self.fail(Address::new(index, sub), AbortCode::BAD_BLOCK_SIZE, out);
        }
        let acked = (pos + ackseq as usize * 7).min(self.len);
        if acked >= self.len {
            let unused = (7 - (self.len % 7)) % 7;
            let unused = if self.len == 0 { 7 } else { unused };
            let crc = if crc { sdo::block_crc(&self.buf[..self.len]) } else { 0 };
            self.transfer = Transfer::BlockUploadEnd { index, sub };
            out(SdoResponse::BlockUploadEnd { unused: unused as u8, crc }.encode());
        } else {
            self.send_sub_block(index, sub, blksize, crc, acked);
        }
    }

    /// Starts a sub-block from byte `pos`: its segments go out by [`SdoServer::poll_transmit`].
    fn send_sub_block(&mut self, index: u16, sub: u8, blksize: u8, crc: bool, pos: usize) {
        self.sub_block = Some(SubBlock { pos, seq: 1, blksize });
        self.transfer = Transfer::BlockUploading { index, sub, blksize, crc, pos };
    }
}

/// A transfer of `len` bytes to an entry of `capacity` bytes (exact when `fixed`).
fn check_size(len: usize, capacity: usize, fixed: bool) -> Result<(), AbortCode> {
    if len > capacity {
        Err(AbortCode::TOO_LONG)
    } else if fixed && len < capacity {
        Err(AbortCode::TOO_SHORT)
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One object of 900 bytes at 0x2F02:0, readable.
    struct Big([u8; 900]);
    impl SdoDictionary for Big {
        fn read(&mut self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, AbortCode> {
            if (index, sub) != (0x2F02, 0) {
                return Err(AbortCode::NO_OBJECT);
            }
            buf[..900].copy_from_slice(&self.0);
            Ok(900)
        }
        fn writable(&mut self, _: u16, _: u8) -> Result<(usize, bool), AbortCode> {
            Err(AbortCode::READ_ONLY)
        }
        fn write(&mut self, _: u16, _: u8, _: &[u8]) -> Result<(), AbortCode> {
            Err(AbortCode::READ_ONLY)
        }
    }

    #[test]
    fn a_block_upload_sends_every_segment_of_a_127_segment_sub_block() {
        let mut data = [0u8; 900];
        for (i, b) in data.iter_mut().enumerate() {
            *b = (i * 7 + 3) as u8;
        }
        let mut dict = Big(data);
        let mut server = SdoServer::<1024>::new();
        let mut answers = Vec::new();
        let mut req = |server: &mut SdoServer<1024>, f: [u8; 8], answers: &mut Vec<[u8; 8]>| {
            server.handle(0, &f, &mut dict, &mut |a| answers.push(a));
        };
        // Initiate with CRC and blksize 127, then start.
        req(&mut server, [0xA4, 0x02, 0x2F, 0, 127, 0, 0, 0], &mut answers);
        assert_eq!(answers.pop().map(|a| a[0]), Some(0xC6));
        req(&mut server, [0xA3, 0, 0, 0, 0, 0, 0, 0], &mut answers);
        let mut got = Vec::new();
        let mut sub_blocks = 0;
        loop {
            let segments: Vec<[u8; 8]> = std::iter::from_fn(|| server.poll_transmit()).collect();
            sub_blocks += 1;
            let last = segments.last().unwrap()[0] & 0x80 != 0;
            assert!(segments.iter().enumerate().all(|(i, s)| s[0] & 0x7F == i as u8 + 1), "sequence 1, 2, ...");
            if !last {
                assert_eq!(segments.len(), 127, "a full sub-block, none dropped");
            }
            for s in &segments {
                got.extend_from_slice(&s[1..8]);
            }
            req(&mut server, [0xA2, segments.len() as u8, 127, 0, 0, 0, 0, 0], &mut answers);
            if last {
                break;
            }
        }
        assert_eq!(sub_blocks, 2, "900 bytes: 127 segments, then 2");
        let end = answers.pop().unwrap();
        let unused = ((end[0] >> 2) & 7) as usize;
        got.truncate(got.len() - unused);
        assert_eq!(got, data.to_vec());
        assert_eq!(u16::from_le_bytes([end[1], end[2]]), sdo::block_crc(&data));
    }

    #[test]
    fn a_new_request_discards_the_segments_not_sent() {
        let mut dict = Big([1; 900]);
        let mut server = SdoServer::<1024>::new();
        let mut sink = |_| {};
        server.handle(0, &[0xA4, 0x02, 0x2F, 0, 127, 0, 0, 0], &mut dict, &mut sink);
        server.handle(0, &[0xA3, 0, 0, 0, 0, 0, 0, 0], &mut dict, &mut sink);
        assert!(server.poll_transmit().is_some());
        server.handle(0, &[0x80, 0x02, 0x2F, 0, 0, 0, 0, 0], &mut dict, &mut sink); // the client aborts
        assert_eq!(server.poll_transmit(), None);
        assert!(!server.busy());
    }
}
