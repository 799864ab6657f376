//! SDO server (CiA 301 7.2.4): expedited, segmented and block transfers, upload and
//! download, with the CRC of block transfers. Strict: a request is exactly 8 bytes (others
//! get no answer), sizes must match the entry, toggles must alternate, and an idle transfer
//! is aborted after its timeout. Every other request gets exactly one answer.
//!
//! The server owns only the transfer state; the dictionary behind it (existence, access,
//! range, lock, the application's veto) is the [`SdoDictionary`] the node passes in.

use canopen_rs::sdo::block::crc16;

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

fn addr(req: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([req[1], req[2]]), req[3])
}

/// An abort frame.
pub fn abort_frame(index: u16, sub: u8, code: AbortCode) -> [u8; 8] {
    let i = index.to_le_bytes();
    let c = code.0.to_le_bytes();
    [0x80, i[0], i[1], sub, c[0], c[1], c[2], c[3]]
}

fn with_addr(cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> [u8; 8] {
    let i = index.to_le_bytes();
    [cmd, i[0], i[1], sub, data[0], data[1], data[2], data[3]]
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
        let mut f = [0u8; 8];
        f[0] = sb.seq | if last { 0x80 } else { 0 };
        f[1..1 + n].copy_from_slice(&self.buf[sb.pos..sb.pos + n]);
        self.sub_block = (!last && sb.seq < sb.blksize).then_some(SubBlock { pos: sb.pos + n, seq: sb.seq + 1, ..sb });
        Some(f)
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
        let (index, sub) = self.current_addr();
        self.reset();
        Some(abort_frame(index, sub, AbortCode::TIMEOUT))
    }

    fn current_addr(&self) -> (u16, u8) {
        match self.transfer {
            Transfer::Idle => (0, 0),
            Transfer::SegDownload { index, sub, .. }
            | Transfer::SegUpload { index, sub, .. }
            | Transfer::BlockDownload { index, sub, .. }
            | Transfer::BlockDownloadEnd { index, sub, .. }
            | Transfer::BlockUploadStart { index, sub, .. }
            | Transfer::BlockUploading { index, sub, .. }
            | Transfer::BlockUploadEnd { index, sub } => (index, sub),
        }
    }

    fn fail(&mut self, index: u16, sub: u8, code: AbortCode, out: &mut impl FnMut([u8; 8])) {
        self.reset();
        out(abort_frame(index, sub, code));
    }

    /// Handles one request frame's data; every response frame goes to `out`.
    pub fn handle(&mut self, now_us: u64, data: &[u8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        let Ok(req) = <[u8; 8]>::try_from(data) else {
            return; // not an SDO request: CiA 301 SDO frames are 8 bytes
        };
        self.deadline_us = now_us.saturating_add(TIMEOUT_US);
        // Segments of a sub-block not sent by now are stale: the client has moved on.
        self.sub_block = None;
        // Block download sub-block segments carry no command specifier.
        if let Transfer::BlockDownload { .. } = self.transfer {
            if req[0] != 0x80 {
                self.block_segment(&req, out);
                return;
            }
        }
        let ccs = req[0] >> 5;
        match ccs {
            4 => self.reset(), // abort from the client: abandon silently
            1 => self.initiate_download(&req, dict, out),
            2 => self.initiate_upload(&req, dict, out),
            0 => self.download_segment(&req, dict, out),
            3 => self.upload_segment(&req, out),
            6 => self.block_download(&req, dict, out),
            5 => self.block_upload(&req, dict, out),
            _ => {
                let (i, s) = if self.busy() { self.current_addr() } else { addr(&req) };
                self.fail(i, s, AbortCode::BAD_COMMAND, out)
            }
        }
    }

    fn initiate_download(&mut self, req: &[u8; 8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        self.reset();
        let (index, sub) = addr(req);
        let (capacity, fixed) = match dict.writable(index, sub) {
            Ok(c) => c,
            Err(code) => return self.fail(index, sub, code, out),
        };
        let expedited = req[0] & 0x02 != 0;
        let sized = req[0] & 0x01 != 0;
        if expedited {
            let len = if sized {
                4 - ((req[0] >> 2) & 0x03) as usize
            } else if fixed {
                capacity.min(4) // size not indicated: the entry's own size
            } else {
                // Text without a size: the four bytes, up to the first NUL.
                req[4..8].iter().position(|&b| b == 0).unwrap_or(4)
            };
            if let Err(code) = check_size(len, capacity, fixed) {
                return self.fail(index, sub, code, out);
            }
            match dict.write(index, sub, &req[4..4 + len]) {
                Ok(()) => out(with_addr(0x60, index, sub, [0; 4])),
                Err(code) => self.fail(index, sub, code, out),
            }
            return;
        }
        let size = sized.then(|| u32::from_le_bytes([req[4], req[5], req[6], req[7]]) as usize);
        if let Some(n) = size {
            if let Err(code) = check_size(n, capacity, fixed) {
                return self.fail(index, sub, code, out);
            }
        }
        self.transfer = Transfer::SegDownload { index, sub, size, toggle: 0 };
        out(with_addr(0x60, index, sub, [0; 4]));
    }

    fn download_segment(&mut self, req: &[u8; 8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        let Transfer::SegDownload { index, sub, size, toggle } = self.transfer else {
            return self.fail(0, 0, AbortCode::BAD_COMMAND, out);
        };
        let t = (req[0] >> 4) & 1;
        if t != toggle {
            return self.fail(index, sub, AbortCode::TOGGLE_BIT, out);
        }
        let n = 7 - ((req[0] >> 1) & 0x07) as usize;
        let last = req[0] & 1 != 0;
        if self.len + n > N || size.is_some_and(|s| self.len + n > s) {
            // More data than the entry or the announced size holds.
            return self.fail(index, sub, AbortCode::TOO_LONG, out);
        }
        self.buf[self.len..self.len + n].copy_from_slice(&req[1..1 + n]);
        self.len += n;
        if last {
            let len = self.len;
            if size.is_some_and(|s| s != len) {
                return self.fail(index, sub, AbortCode::LENGTH_MISMATCH, out);
            }
            let data = self.buf;
            self.reset();
            match dict.write(index, sub, &data[..len]) {
                Ok(()) => out([0x20 | (t << 4), 0, 0, 0, 0, 0, 0, 0]),
                Err(code) => out(abort_frame(index, sub, code)),
            }
            return;
        }
        self.transfer = Transfer::SegDownload { index, sub, size, toggle: toggle ^ 1 };
        out([0x20 | (t << 4), 0, 0, 0, 0, 0, 0, 0]);
    }

    fn initiate_upload(&mut self, req: &[u8; 8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        self.reset();
        let (index, sub) = addr(req);
        let len = match dict.read(index, sub, &mut self.buf) {
            Ok(n) => n.min(N),
            Err(code) => return self.fail(index, sub, code, out),
        };
        if len <= 4 && len > 0 {
            let mut d = [0u8; 4];
            d[..len].copy_from_slice(&self.buf[..len]);
            out(with_addr(0x43 | (((4 - len) as u8) << 2), index, sub, d));
            return;
        }
        self.len = len;
        self.transfer = Transfer::SegUpload { index, sub, toggle: 0, pos: 0 };
        out(with_addr(0x41, index, sub, (len as u32).to_le_bytes()));
    }

    fn upload_segment(&mut self, req: &[u8; 8], out: &mut impl FnMut([u8; 8])) {
        let Transfer::SegUpload { index, sub, toggle, pos } = self.transfer else {
            return self.fail(0, 0, AbortCode::BAD_COMMAND, out);
        };
        let t = (req[0] >> 4) & 1;
        if t != toggle || req[0] & 0x0F != 0 {
            let code = if t != toggle { AbortCode::TOGGLE_BIT } else { AbortCode::BAD_COMMAND };
            return self.fail(index, sub, code, out);
        }
        let n = (self.len - pos).min(7);
        let last = pos + n >= self.len;
        let mut f = [0u8; 8];
        f[0] = (t << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        f[1..1 + n].copy_from_slice(&self.buf[pos..pos + n]);
        if last {
            self.reset();
        } else {
            self.transfer = Transfer::SegUpload { index, sub, toggle: toggle ^ 1, pos: pos + n };
        }
        out(f);
    }

    fn block_download(&mut self, req: &[u8; 8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        let cs = req[0] & 0x01;
        if cs == 0 {
            // Initiate.
            self.reset();
            let (index, sub) = addr(req);
            let (capacity, fixed) = match dict.writable(index, sub) {
                Ok(c) => c,
                Err(code) => return self.fail(index, sub, code, out),
            };
            let crc = req[0] & 0x04 != 0;
            let size = (req[0] & 0x02 != 0).then(|| u32::from_le_bytes([req[4], req[5], req[6], req[7]]) as usize);
            if let Some(n) = size {
                if let Err(code) = check_size(n, capacity, fixed) {
                    return self.fail(index, sub, code, out);
                }
            }
            self.transfer = Transfer::BlockDownload { index, sub, size, crc, expect_seq: 1, last_done: false };
            let i = index.to_le_bytes();
            out([0xA4, i[0], i[1], sub, BLOCK_SIZE, 0, 0, 0]);
            return;
        }
        // End of a block download.
        let Transfer::BlockDownloadEnd { index, sub, size, crc } = self.transfer else {
            return self.fail(0, 0, AbortCode::BAD_COMMAND, out);
        };
        let unused = ((req[0] >> 2) & 0x07) as usize;
        if unused > self.len || unused > 6 {
            return self.fail(index, sub, AbortCode::LENGTH_MISMATCH, out);
        }
        let len = self.len - unused;
        if len > N {
            return self.fail(index, sub, AbortCode::TOO_LONG, out);
        }
        if size.is_some_and(|s| s != len) {
            return self.fail(index, sub, AbortCode::LENGTH_MISMATCH, out);
        }
        if crc && crc16(&self.buf[..len]) != u16::from_le_bytes([req[1], req[2]]) {
            return self.fail(index, sub, AbortCode::CRC_ERROR, out);
        }
        let data = self.buf;
        self.reset();
        match dict.write(index, sub, &data[..len]) {
            Ok(()) => out([0xA1, 0, 0, 0, 0, 0, 0, 0]),
            Err(code) => out(abort_frame(index, sub, code)),
        }
    }

    fn block_segment(&mut self, req: &[u8; 8], out: &mut impl FnMut([u8; 8])) {
        let Transfer::BlockDownload { index, sub, size, crc, expect_seq, last_done } = self.transfer else {
            return;
        };
        let seq = req[0] & 0x7F;
        let last = req[0] & 0x80 != 0;
        if seq == 0 {
            return self.fail(index, sub, AbortCode::BAD_SEQUENCE, out);
        }
        let mut expect = expect_seq;
        let mut done = last_done;
        if seq == expect && !done {
            if self.len + 7 > N + 7 {
                return self.fail(index, sub, AbortCode::TOO_LONG, out);
            }
            // Past N only the last segment's padding can fall (the end checks it).
            let room = N.saturating_sub(self.len).min(7);
            self.buf[self.len..self.len + room].copy_from_slice(&req[1..1 + room]);
            self.len += 7;
            expect += 1;
            done = last;
        }
        // Out-of-sequence segments are dropped: the ack below names the last good one and
        // the client repeats from there.
        // Acknowledge at the end of a sub-block or after its last segment.
        if seq == BLOCK_SIZE || last {
            let ackseq = expect - 1;
            out([0xA2, ackseq, BLOCK_SIZE, 0, 0, 0, 0, 0]);
            if done {
                self.transfer = Transfer::BlockDownloadEnd { index, sub, size, crc };
            } else {
                self.transfer = Transfer::BlockDownload { index, sub, size, crc, expect_seq: 1, last_done: false };
            }
            return;
        }
        self.transfer = Transfer::BlockDownload { index, sub, size, crc, expect_seq: expect, last_done: done };
    }

    fn block_upload(&mut self, req: &[u8; 8], dict: &mut impl SdoDictionary, out: &mut impl FnMut([u8; 8])) {
        let cs = req[0] & 0x03;
        match (cs, self.transfer) {
            (0, _) => {
                self.reset();
                let (index, sub) = addr(req);
                let blksize = req[4];
                if blksize == 0 || blksize > 127 {
                    return self.fail(index, sub, AbortCode::BAD_BLOCK_SIZE, out);
                }
                let len = match dict.read(index, sub, &mut self.buf) {
                    Ok(n) => n.min(N),
                    Err(code) => return self.fail(index, sub, code, out),
                };
                self.len = len;
                let crc = req[0] & 0x04 != 0;
                self.transfer = Transfer::BlockUploadStart { index, sub, blksize, crc };
                out(with_addr(0xC6, index, sub, (len as u32).to_le_bytes()));
            }
            (3, Transfer::BlockUploadStart { index, sub, blksize, crc }) => {
                self.send_sub_block(index, sub, blksize, crc, 0);
            }
            (2, Transfer::BlockUploading { index, sub, blksize: _, crc, pos }) => {
                let ackseq = req[1] as usize;
                let blksize = req[2];
                if blksize == 0 || blksize > 127 {
                    return self.fail(index, sub, AbortCode::BAD_BLOCK_SIZE, out);
                }
                let acked = (pos + ackseq * 7).min(self.len);
                if acked >= self.len {
                    let unused = (7 - (self.len % 7)) % 7;
                    let unused = if self.len == 0 { 7 } else { unused };
                    let c = if crc { crc16(&self.buf[..self.len]) } else { 0 }.to_le_bytes();
                    self.transfer = Transfer::BlockUploadEnd { index, sub };
                    out([0xC1 | ((unused as u8) << 2), c[0], c[1], 0, 0, 0, 0, 0]);
                } else {
                    self.send_sub_block(index, sub, blksize, crc, acked);
                }
            }
            (1, Transfer::BlockUploadEnd { .. }) => self.reset(),
            _ => {
                let (i, s) = self.current_addr();
                self.fail(i, s, AbortCode::BAD_COMMAND, out)
            }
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
        assert_eq!(u16::from_le_bytes([end[1], end[2]]), canopen_rs::sdo::block::crc16(&data));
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
