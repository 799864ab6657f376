//! SDO client (CiA 301 7.2.4), sans-I/O: one transfer at a time to one node, expedited or
//! segmented, upload or download. Strict where canopen-rs's client is wrong (its bug 4): an
//! expedited upload without size indicated is legal and accepted; a response for another
//! object, or more data than the server announced, is refused and the transfer aborted on
//! the bus; a response that does not arrive in time aborts with 0x05040000.

use myohand_wire::cob;
use myohand_wire::sdo::{self, Address, BlockSegment, Chunk, Download, Expedited, SdoRequest, SdoResponse};
use myohand_wire::AbortCode;

/// Why a transfer failed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    #[error("the node aborted the transfer: {0}")]
    Aborted(AbortCode),
    #[error("no answer from the node within {0} ms (is it powered, on the bus, with this node id?)")]
    Timeout(u64),
    #[error("protocol error: {0}; the transfer was aborted")]
    Protocol(&'static str),
    /// A 309-3 gateway's error answer that is not the node's: its code and text as given.
    #[error("the gateway refused the request: {0}")]
    Gateway(String),
}

/// What the client asks the caller to do after a response or a timeout.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Step {
    /// Send this request frame (on 0x600 + node) and wait.
    Send([u8; 8]),
    /// Send these frames back to back (a block of a block download), then wait.
    SendBlock(Vec<[u8; 8]>),
    /// The transfer ended: the uploaded bytes (empty for a download), or why it failed; the
    /// frame, if any, is to send (an abort, or the client's end of a block upload).
    Done(Result<Vec<u8>, SdoError>, Option<[u8; 8]>),
    /// Not for us (another node's traffic, a stray frame): keep waiting.
    Ignore,
}

#[derive(Clone, Debug, PartialEq, Eq)]
enum State {
    Idle,
    UploadInit,
    Uploading {
        toggle: u8,
        size: Option<usize>,
    },
    DownloadInit {
        data: Vec<u8>,
        expedited: bool,
    },
    Downloading {
        data: Vec<u8>,
        pos: usize,
        toggle: u8,
    },
    BlockDownInit {
        data: Vec<u8>,
    },
    /// Segments before `base` are acknowledged; `sent` went out in the current block.
    BlockDownloading {
        data: Vec<u8>,
        base: usize,
        sent: usize,
        crc: bool,
    },
    BlockDownEnd,
    BlockUpInit,
    BlockUploading {
        size: Option<usize>,
        crc: bool,
        expect: u8,
        last: bool,
    },
}

/// The most an upload may bring by default (bytes): what a misbehaving or hostile server can
/// make the client hold. The hand's largest entry is 32 bytes; a DCF's whole is far less.
pub const MAX_UPLOAD: usize = 64 * 1024;

/// The client for one node.
#[derive(Clone, Debug)]
pub struct SdoClient {
    pub node_id: u8,
    pub timeout_ms: u64,
    /// Uploads larger than this (announced or received) are aborted with 0x05040005
    /// ("out of memory"), never held.
    pub max_upload: usize,
    /// Segments per block the client asks for in block uploads (1-127).
    pub blksize: u8,
    state: State,
    index: u16,
    sub: u8,
    buf: Vec<u8>,
    deadline_us: u64,
    /// The transfer's request waits for its slot on the bus: no timeout runs yet.
    unreleased: bool,
}

/// CiA 301's abort for a transfer the receiver cannot hold.
const OUT_OF_MEMORY: AbortCode = AbortCode(0x0504_0005);

/// An abort request frame.
pub fn abort(index: u16, sub: u8, code: AbortCode) -> [u8; 8] {
    SdoRequest::Abort { at: Address::new(index, sub), code }.encode()
}

impl SdoClient {
    pub fn new(node_id: u8) -> SdoClient {
        SdoClient {
            node_id,
            timeout_ms: 1000,
            max_upload: MAX_UPLOAD,
            blksize: 127,
            state: State::Idle,
            index: 0,
            sub: 0,
            buf: Vec::new(),
            deadline_us: 0,
            unreleased: false,
        }
    }

    pub fn request_id(&self) -> u16 {
        cob::sdo_rx(self.node_id)
    }
    pub fn response_id(&self) -> u16 {
        cob::sdo_tx(self.node_id)
    }
    pub fn busy(&self) -> bool {
        self.state != State::Idle
    }
    pub fn deadline_us(&self) -> Option<u64> {
        (self.busy() && !self.unreleased).then_some(self.deadline_us)
    }

    /// Starts reading `index:sub`; returns the first request.
    pub fn upload(&mut self, now_us: u64, index: u16, sub: u8) -> [u8; 8] {
        self.begin(now_us, index, sub, State::UploadInit);
        SdoRequest::InitiateUpload { at: Address::new(index, sub) }.encode()
    }

    /// Starts writing `data` to `index:sub` (expedited up to 4 bytes, else segmented).
    pub fn download(&mut self, now_us: u64, index: u16, sub: u8, data: &[u8]) -> [u8; 8] {
        let expedited = Expedited::sized(data);
        self.begin(now_us, index, sub, State::DownloadInit { data: data.to_vec(), expedited: expedited.is_some() });
        let download = match expedited {
            Some(e) => Download::Expedited(e),
            None => Download::Segmented { size: Some(data.len() as u32) },
        };
        SdoRequest::InitiateDownload { at: Address::new(index, sub), download }.encode()
    }

    /// Starts a block upload (CiA 301 7.2.4.3.12): the server streams up to `blksize`
    /// segments per acknowledgement, with a CRC.
    pub fn upload_block(&mut self, now_us: u64, index: u16, sub: u8) -> [u8; 8] {
        self.begin(now_us, index, sub, State::BlockUpInit);
        let blksize = self.blksize.clamp(1, sdo::MAX_BLOCK_SIZE);
        SdoRequest::BlockUploadInitiate { at: Address::new(index, sub), crc: true, blksize, pst: 0 }.encode()
    }

    /// Starts a block download of `data` (size indicated, CRC offered).
    pub fn download_block(&mut self, now_us: u64, index: u16, sub: u8, data: &[u8]) -> [u8; 8] {
        self.begin(now_us, index, sub, State::BlockDownInit { data: data.to_vec() });
        let size = Some(data.len() as u32);
        SdoRequest::BlockDownloadInitiate { at: Address::new(index, sub), crc: true, size }.encode()
    }

    /// The next block of a block download, from segment `base`.
    fn send_block(&mut self, data: Vec<u8>, base: usize, blksize: u8, crc: bool) -> Step {
        let segments = data.len().div_ceil(7).max(1);
        let n = (segments - base).min(blksize.clamp(1, sdo::MAX_BLOCK_SIZE) as usize);
        let frames = (0..n)
            .map(|i| {
                let seg = base + i;
                let from = (seg * 7).min(data.len());
                let to = (from + 7).min(data.len());
                BlockSegment::new(i as u8 + 1, &data[from..to], seg + 1 == segments).encode()
            })
            .collect();
        self.state = State::BlockDownloading { data, base, sent: n, crc };
        Step::SendBlock(frames)
    }

    fn begin(&mut self, now_us: u64, index: u16, sub: u8, state: State) {
        self.index = index;
        self.sub = sub;
        self.buf.clear();
        self.state = state;
        self.deadline_us = now_us + self.timeout_ms * 1000;
        // A caller that releases its frames at once (no share of the bus to wait for) need not
        // say so: `released` restarts the timeout anyway.
        self.unreleased = false;
    }

    fn finish(&mut self, r: Result<Vec<u8>, SdoError>, send: Option<[u8; 8]>) -> Step {
        self.state = State::Idle;
        Step::Done(r, send)
    }

    /// An upload past the cap, announced or received.
    fn too_large(&self, size: Option<usize>) -> bool {
        size.is_some_and(|s| s > self.max_upload) || self.buf.len() > self.max_upload
    }

    fn protocol(&mut self, why: &'static str, code: AbortCode) -> Step {
        let f = abort(self.index, self.sub, code);
        self.finish(Err(SdoError::Protocol(why)), Some(f))
    }

    /// One of the transfer's request frames went on the bus (the clients' frames wait for their
    /// share of it): the wait for the server's answer counts from here, not from when the
    /// request was made, so a transfer queued behind others' frames is not timed out for the
    /// bus's wait.
    pub fn released(&mut self, now_us: u64) {
        if self.busy() {
            self.deadline_us = now_us + self.timeout_ms * 1000;
            self.unreleased = false;
        }
    }

    /// The transfer's first request waits for its slot on the bus: its timeout starts at
    /// [`SdoClient::released`].
    pub fn hold_until_released(&mut self) {
        self.unreleased = self.busy();
    }

    /// The transfer in progress timed out: abort it on the bus.
    pub fn handle_timeout(&mut self, now_us: u64) -> Option<Step> {
        if !self.busy() || self.unreleased || now_us < self.deadline_us {
            return None;
        }
        let f = abort(self.index, self.sub, AbortCode::TIMEOUT);
        Some(self.finish(Err(SdoError::Timeout(self.timeout_ms)), Some(f)))
    }

    fn at(&self) -> Address {
        Address::new(self.index, self.sub)
    }

    /// The object `r` names, if it is the initiate answer the transfer waits for.
    fn expected_initiate(&self, r: &SdoResponse) -> Option<Address> {
        match (&self.state, *r) {
            (State::BlockDownInit { .. }, SdoResponse::BlockDownloadInitiated { at, .. })
            | (State::BlockUpInit, SdoResponse::BlockUploadInitiated { at, .. })
            | (State::UploadInit, SdoResponse::UploadExpedited { at, .. } | SdoResponse::UploadSegmented { at, .. })
            | (State::DownloadInit { .. }, SdoResponse::DownloadInitiated { at }) => Some(at),
            _ => None,
        }
    }

    /// A frame received on the node's SDO response identifier.
    pub fn handle_response(&mut self, now_us: u64, data: &[u8]) -> Step {
        if !self.busy() {
            return Step::Ignore;
        }
        if data.len() != 8 {
            return self.protocol("a response of the wrong length", AbortCode::GENERAL);
        }
        self.deadline_us = now_us + self.timeout_ms * 1000;
        // In a block upload's sub-block every frame but an abort is a data segment.
        if let State::BlockUploading { size, crc, expect, last: false } = self.state {
            if !sdo::is_abort(data) {
                return self.block_upload_segment(data, size, crc, expect);
            }
        }
        let r = match SdoResponse::decode(data) {
            Ok(r) => r,
            Err(_) => return self.protocol("not an SDO response", AbortCode::BAD_COMMAND),
        };
        if let SdoResponse::Abort { at, code } = r {
            // A segment's abort may name no object.
            if at != self.at() && !matches!(self.state, State::Uploading { .. } | State::Downloading { .. }) {
                return self.protocol("an abort for another object", AbortCode::GENERAL);
            }
            return self.finish(Err(SdoError::Aborted(code)), None);
        }
        // canopen-rs accepted 0x9999:9 while reading 0x2000:0: the initiate answer the
        // transfer waits for must name the object asked for.
        if self.expected_initiate(&r).is_some_and(|at| at != self.at()) {
            return self.protocol("the response is for another object", AbortCode::GENERAL);
        }
        match (std::mem::replace(&mut self.state, State::Idle), r) {
            (State::Idle, _) => Step::Ignore,
            (State::BlockDownInit { data }, SdoResponse::BlockDownloadInitiated { crc, blksize, .. }) => {
                if !(1..=sdo::MAX_BLOCK_SIZE).contains(&blksize) {
                    return self.protocol("an invalid block size", AbortCode::BAD_BLOCK_SIZE);
                }
                self.send_block(data, 0, blksize, crc)
            }
            (State::BlockDownInit { .. }, _) => self.protocol("not a block download response", AbortCode::BAD_COMMAND),
            (State::BlockDownloading { data, base, sent, crc }, SdoResponse::BlockDownloadAck { ackseq, blksize }) => {
                let ackseq = ackseq as usize;
                if ackseq > sent || !(1..=sdo::MAX_BLOCK_SIZE).contains(&blksize) {
                    return self.protocol("an acknowledgement of segments never sent", AbortCode::BAD_SEQUENCE);
                }
                // Segments after `ackseq` were lost: the next block starts again from there.
                let base = base + ackseq;
                let segments = data.len().div_ceil(7).max(1);
                if base < segments {
                    return self.send_block(data, base, blksize, crc);
                }
                let unused = (segments * 7 - data.len()) as u8;
                let crc = if crc { sdo::block_crc(&data) } else { 0 };
                self.state = State::BlockDownEnd;
                Step::Send(SdoRequest::BlockDownloadEnd { unused, crc }.encode())
            }
            (State::BlockDownloading { .. }, _) => self.protocol("not a block acknowledgement", AbortCode::BAD_COMMAND),
            (State::BlockDownEnd, SdoResponse::BlockDownloadEnded) => self.finish(Ok(Vec::new()), None),
            (State::BlockDownEnd, _) => self.protocol("not a block download end response", AbortCode::BAD_COMMAND),
            (State::BlockUpInit, SdoResponse::BlockUploadInitiated { crc, size, .. }) => {
                let size = size.map(|n| n as usize);
                if self.too_large(size) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                self.state = State::BlockUploading { size, crc, expect: 1, last: false };
                Step::Send(SdoRequest::BlockUploadStart.encode())
            }
            (State::BlockUpInit, _) => self.protocol("not a block upload response", AbortCode::BAD_COMMAND),
            (State::BlockUploading { size, crc, .. }, SdoResponse::BlockUploadEnd { unused, crc: got }) => {
                let len = self.buf.len().saturating_sub(unused as usize);
                self.buf.truncate(len);
                if size.is_some_and(|s| s != len) {
                    return self.protocol("less data than the server announced", AbortCode::LENGTH_MISMATCH);
                }
                if crc && sdo::block_crc(&self.buf) != got {
                    return self.protocol("the block's CRC does not match", AbortCode::CRC_ERROR);
                }
                let data = std::mem::take(&mut self.buf);
                self.finish(Ok(data), Some(SdoRequest::BlockUploadEnded.encode()))
            }
            (State::BlockUploading { .. }, _) => self.protocol("not a block upload end", AbortCode::BAD_COMMAND),
            (State::UploadInit, SdoResponse::UploadExpedited { data, .. }) => {
                // Size not indicated (0x42) is legal: the four bytes, the caller knows the type.
                // The cap holds here too (found by fuzz/sdo_client with a cap under 4).
                if self.too_large(Some(data.data().len())) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                self.finish(Ok(data.data().to_vec()), None)
            }
            (State::UploadInit, SdoResponse::UploadSegmented { size, .. }) => {
                let size = size.map(|n| n as usize);
                if self.too_large(size) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                self.state = State::Uploading { toggle: 0, size };
                Step::Send(SdoRequest::UploadSegment { toggle: false }.encode())
            }
            (State::UploadInit, _) => self.protocol("not an upload response", AbortCode::BAD_COMMAND),
            (State::Uploading { toggle, size }, SdoResponse::UploadSegment { toggle: t, chunk, last }) => {
                if u8::from(t) != toggle {
                    return self.protocol("toggle bit not alternated", AbortCode::TOGGLE_BIT);
                }
                self.buf.extend_from_slice(chunk.data());
                if size.is_some_and(|s| self.buf.len() > s) {
                    // canopen-rs accepted 7 bytes after the server declared 2.
                    return self.protocol("more data than the server announced", AbortCode::TOO_LONG);
                }
                if self.too_large(None) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                if last {
                    if size.is_some_and(|s| self.buf.len() != s) {
                        return self.protocol("less data than the server announced", AbortCode::LENGTH_MISMATCH);
                    }
                    let data = std::mem::take(&mut self.buf);
                    return self.finish(Ok(data), None);
                }
                self.state = State::Uploading { toggle: toggle ^ 1, size };
                Step::Send(SdoRequest::UploadSegment { toggle: !t }.encode())
            }
            (State::Uploading { .. }, _) => self.protocol("not an upload segment", AbortCode::BAD_COMMAND),
            (State::DownloadInit { data, expedited }, SdoResponse::DownloadInitiated { .. }) => {
                if expedited {
                    return self.finish(Ok(Vec::new()), None);
                }
                self.next_segment(data, 0, 0)
            }
            (State::DownloadInit { .. }, _) => self.protocol("not a download response", AbortCode::BAD_COMMAND),
            (State::Downloading { data, pos, toggle }, SdoResponse::DownloadSegmentAck { toggle: t }) => {
                if u8::from(t) != toggle {
                    return self.protocol("toggle bit not alternated", AbortCode::TOGGLE_BIT);
                }
                if pos >= data.len() {
                    return self.finish(Ok(Vec::new()), None);
                }
                self.next_segment(data, pos, toggle ^ 1)
            }
            (State::Downloading { .. }, _) => self.protocol("not a segment response", AbortCode::TOGGLE_BIT),
        }
    }

    /// A data segment of a block upload's sub-block.
    fn block_upload_segment(&mut self, data: &[u8], size: Option<usize>, crc: bool, expect: u8) -> Step {
        // Sequence 0 is no segment: ignored like one out of order.
        let Ok(segment) = BlockSegment::decode(data) else { return Step::Ignore };
        let mut expect = expect;
        let mut last = false;
        if segment.seq == expect {
            self.buf.extend_from_slice(&segment.data);
            expect += 1;
            last = segment.last;
            if size.is_some_and(|s| self.buf.len() > s + 6) {
                return self.protocol("more data than the server announced", AbortCode::TOO_LONG);
            }
            if self.too_large(None) {
                return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
            }
        }
        // Acknowledge at the end of a block or of the data (an out-of-order segment is
        // ignored: the acknowledgement makes the server resend from there).
        let blksize = self.blksize.clamp(1, sdo::MAX_BLOCK_SIZE);
        if last || segment.seq == blksize || segment.last {
            self.state = State::BlockUploading { size, crc, expect: if last { expect } else { 1 }, last };
            return Step::Send(SdoRequest::BlockUploadAck { ackseq: expect - 1, blksize }.encode());
        }
        self.state = State::BlockUploading { size, crc, expect, last };
        Step::Ignore
    }

    fn next_segment(&mut self, data: Vec<u8>, pos: usize, toggle: u8) -> Step {
        let chunk = Chunk::new(&data[pos..]);
        let last = pos + chunk.len() >= data.len();
        let f = SdoRequest::DownloadSegment { toggle: toggle == 1, chunk, last }.encode();
        self.state = State::Downloading { data, pos: pos + chunk.len(), toggle };
        Step::Send(f)
    }
}
