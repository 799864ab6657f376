//! SDO client (CiA 301 7.2.4), sans-I/O: one transfer at a time to one node, expedited or
//! segmented, upload or download. Strict where canopen-rs's client is wrong (its bug 4): an
//! expedited upload without size indicated is legal and accepted; a response for another
//! object, or more data than the server announced, is refused and the transfer aborted on
//! the bus; a response that does not arrive in time aborts with 0x05040000.

use myohand_device::AbortCode;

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
}

/// CiA 301's abort for a transfer the receiver cannot hold.
const OUT_OF_MEMORY: AbortCode = AbortCode(0x0504_0005);

fn frame(cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> [u8; 8] {
    let i = index.to_le_bytes();
    [cmd, i[0], i[1], sub, data[0], data[1], data[2], data[3]]
}

/// An abort request frame.
pub fn abort(index: u16, sub: u8, code: AbortCode) -> [u8; 8] {
    frame(0x80, index, sub, code.0.to_le_bytes())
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
        }
    }

    pub fn request_id(&self) -> u16 {
        0x600 + self.node_id as u16
    }
    pub fn response_id(&self) -> u16 {
        0x580 + self.node_id as u16
    }
    pub fn busy(&self) -> bool {
        self.state != State::Idle
    }
    pub fn deadline_us(&self) -> Option<u64> {
        self.busy().then_some(self.deadline_us)
    }

    /// Starts reading `index:sub`; returns the first request.
    pub fn upload(&mut self, now_us: u64, index: u16, sub: u8) -> [u8; 8] {
        self.begin(now_us, index, sub, State::UploadInit);
        frame(0x40, index, sub, [0; 4])
    }

    /// Starts writing `data` to `index:sub` (expedited up to 4 bytes, else segmented).
    pub fn download(&mut self, now_us: u64, index: u16, sub: u8, data: &[u8]) -> [u8; 8] {
        let expedited = !data.is_empty() && data.len() <= 4;
        self.begin(now_us, index, sub, State::DownloadInit { data: data.to_vec(), expedited });
        if expedited {
            let mut d = [0u8; 4];
            d[..data.len()].copy_from_slice(data);
            frame(0x23 | (((4 - data.len()) as u8) << 2), index, sub, d)
        } else {
            frame(0x21, index, sub, (data.len() as u32).to_le_bytes())
        }
    }

    /// Starts a block upload (CiA 301 7.2.4.3.12): the server streams up to `blksize`
    /// segments per acknowledgement, with a CRC.
    pub fn upload_block(&mut self, now_us: u64, index: u16, sub: u8) -> [u8; 8] {
        self.begin(now_us, index, sub, State::BlockUpInit);
        let mut f = frame(0xA4, index, sub, [0; 4]);
        f[4] = self.blksize.clamp(1, 127);
        f
    }

    /// Starts a block download of `data` (size indicated, CRC offered).
    pub fn download_block(&mut self, now_us: u64, index: u16, sub: u8, data: &[u8]) -> [u8; 8] {
        self.begin(now_us, index, sub, State::BlockDownInit { data: data.to_vec() });
        frame(0xC6, index, sub, (data.len() as u32).to_le_bytes())
    }

    /// The next block of a block download, from segment `base`.
    fn send_block(&mut self, data: Vec<u8>, base: usize, blksize: u8, crc: bool) -> Step {
        let segments = data.len().div_ceil(7).max(1);
        let n = (segments - base).min(blksize.clamp(1, 127) as usize);
        let frames = (0..n)
            .map(|i| {
                let seg = base + i;
                let mut f = [0u8; 8];
                f[0] = (i as u8 + 1) | if seg + 1 == segments { 0x80 } else { 0 };
                let from = (seg * 7).min(data.len());
                let to = (from + 7).min(data.len());
                f[1..1 + to - from].copy_from_slice(&data[from..to]);
                f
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

    /// The transfer in progress timed out: abort it on the bus.
    pub fn handle_timeout(&mut self, now_us: u64) -> Option<Step> {
        if !self.busy() || now_us < self.deadline_us {
            return None;
        }
        let f = abort(self.index, self.sub, AbortCode::TIMEOUT);
        Some(self.finish(Err(SdoError::Timeout(self.timeout_ms)), Some(f)))
    }

    fn addressed(&self, r: &[u8; 8]) -> bool {
        u16::from_le_bytes([r[1], r[2]]) == self.index && r[3] == self.sub
    }

    /// A frame received on the node's SDO response identifier.
    pub fn handle_response(&mut self, now_us: u64, data: &[u8]) -> Step {
        if !self.busy() {
            return Step::Ignore;
        }
        let Ok(r) = <[u8; 8]>::try_from(data) else {
            return self.protocol("a response of the wrong length", AbortCode::GENERAL);
        };
        self.deadline_us = now_us + self.timeout_ms * 1000;
        if r[0] == 0x80 {
            if !self.addressed(&r) && !matches!(self.state, State::Uploading { .. } | State::Downloading { .. }) {
                return self.protocol("an abort for another object", AbortCode::GENERAL);
            }
            let code = AbortCode(u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
            return self.finish(Err(SdoError::Aborted(code)), None);
        }
        match std::mem::replace(&mut self.state, State::Idle) {
            State::Idle => Step::Ignore,
            State::BlockDownInit { data } => {
                if r[0] & 0xFB != 0xA0 {
                    return self.protocol("not a block download response", AbortCode::BAD_COMMAND);
                }
                if !self.addressed(&r) {
                    return self.protocol("the response is for another object", AbortCode::GENERAL);
                }
                if !(1..=127).contains(&r[4]) {
                    return self.protocol("an invalid block size", AbortCode(0x0504_0002));
                }
                self.send_block(data, 0, r[4], r[0] & 0x04 != 0)
            }
            State::BlockDownloading { data, base, sent, crc } => {
                if r[0] != 0xA2 {
                    return self.protocol("not a block acknowledgement", AbortCode::BAD_COMMAND);
                }
                let (ackseq, blksize) = (r[1] as usize, r[2]);
                if ackseq > sent || !(1..=127).contains(&blksize) {
                    return self.protocol("an acknowledgement of segments never sent", AbortCode(0x0504_0003));
                }
                // Segments after `ackseq` were lost: the next block starts again from there.
                let base = base + ackseq;
                let segments = data.len().div_ceil(7).max(1);
                if base < segments {
                    return self.send_block(data, base, blksize, crc);
                }
                let unused = segments * 7 - data.len();
                let mut f = [0u8; 8];
                f[0] = 0xC1 | ((unused as u8) << 2);
                if crc {
                    f[1..3].copy_from_slice(&canopen_rs::sdo::block::crc16(&data).to_le_bytes());
                }
                self.state = State::BlockDownEnd;
                Step::Send(f)
            }
            State::BlockDownEnd => {
                if r[0] != 0xA1 {
                    return self.protocol("not a block download end response", AbortCode::BAD_COMMAND);
                }
                self.finish(Ok(Vec::new()), None)
            }
            State::BlockUpInit => {
                if r[0] & 0xE1 != 0xC0 {
                    return self.protocol("not a block upload response", AbortCode::BAD_COMMAND);
                }
                if !self.addressed(&r) {
                    return self.protocol("the response is for another object", AbortCode::GENERAL);
                }
                let size = (r[0] & 0x02 != 0).then(|| u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize);
                if self.too_large(size) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                self.state = State::BlockUploading { size, crc: r[0] & 0x04 != 0, expect: 1, last: false };
                Step::Send([0xA3, 0, 0, 0, 0, 0, 0, 0])
            }
            State::BlockUploading { size, crc, expect, last } if !last => {
                let seq = r[0] & 0x7F;
                let mut expect = expect;
                let mut last = false;
                if seq == expect {
                    self.buf.extend_from_slice(&r[1..8]);
                    expect += 1;
                    last = r[0] & 0x80 != 0;
                    if size.is_some_and(|s| self.buf.len() > s + 6) {
                        return self.protocol("more data than the server announced", AbortCode::TOO_LONG);
                    }
                    if self.too_large(None) {
                        return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                    }
                }
                // Acknowledge at the end of a block or of the data (an out-of-order segment
                // is ignored: the acknowledgement makes the server resend from there).
                if last || seq == self.blksize.clamp(1, 127) || r[0] & 0x80 != 0 {
                    let ack = [0xA2, expect - 1, self.blksize.clamp(1, 127), 0, 0, 0, 0, 0];
                    self.state = State::BlockUploading { size, crc, expect: if last { expect } else { 1 }, last };
                    return Step::Send(ack);
                }
                self.state = State::BlockUploading { size, crc, expect, last };
                Step::Ignore
            }
            State::BlockUploading { size, crc, .. } => {
                if r[0] & 0xE3 != 0xC1 {
                    return self.protocol("not a block upload end", AbortCode::BAD_COMMAND);
                }
                let unused = ((r[0] >> 2) & 7) as usize;
                let len = self.buf.len().saturating_sub(unused);
                self.buf.truncate(len);
                if size.is_some_and(|s| s != len) {
                    return self.protocol("less data than the server announced", AbortCode::LENGTH_MISMATCH);
                }
                if crc && canopen_rs::sdo::block::crc16(&self.buf) != u16::from_le_bytes([r[1], r[2]]) {
                    return self.protocol("the block's CRC does not match", AbortCode(0x0504_0004));
                }
                let data = std::mem::take(&mut self.buf);
                self.finish(Ok(data), Some([0xA1, 0, 0, 0, 0, 0, 0, 0]))
            }
            State::UploadInit => {
                if r[0] >> 5 != 2 {
                    return self.protocol("not an upload response", AbortCode::BAD_COMMAND);
                }
                if !self.addressed(&r) {
                    // canopen-rs accepted 0x9999:9 while reading 0x2000:0.
                    return self.protocol("the response is for another object", AbortCode::GENERAL);
                }
                let expedited = r[0] & 0x02 != 0;
                let sized = r[0] & 0x01 != 0;
                if expedited {
                    // Size not indicated (0x42) is legal: the four bytes, the caller knows the type.
                    let n = if sized { 4 - ((r[0] >> 2) & 3) as usize } else { 4 };
                    // The cap holds here too (found by fuzz/sdo_client with a cap under 4).
                    if self.too_large(Some(n)) {
                        return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                    }
                    return self.finish(Ok(r[4..4 + n].to_vec()), None);
                }
                let size = sized.then(|| u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize);
                if self.too_large(size) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                self.state = State::Uploading { toggle: 0, size };
                Step::Send([0x60, 0, 0, 0, 0, 0, 0, 0])
            }
            State::Uploading { toggle, size } => {
                if r[0] >> 5 != 0 {
                    return self.protocol("not an upload segment", AbortCode::BAD_COMMAND);
                }
                if (r[0] >> 4) & 1 != toggle {
                    return self.protocol("toggle bit not alternated", AbortCode::TOGGLE_BIT);
                }
                let n = 7 - ((r[0] >> 1) & 7) as usize;
                self.buf.extend_from_slice(&r[1..1 + n]);
                if size.is_some_and(|s| self.buf.len() > s) {
                    // canopen-rs accepted 7 bytes after the server declared 2.
                    return self.protocol("more data than the server announced", AbortCode::TOO_LONG);
                }
                if self.too_large(None) {
                    return self.protocol("an upload larger than the client's cap", OUT_OF_MEMORY);
                }
                if r[0] & 1 != 0 {
                    if size.is_some_and(|s| self.buf.len() != s) {
                        return self.protocol("less data than the server announced", AbortCode::LENGTH_MISMATCH);
                    }
                    let data = std::mem::take(&mut self.buf);
                    return self.finish(Ok(data), None);
                }
                let t = toggle ^ 1;
                self.state = State::Uploading { toggle: t, size };
                Step::Send([0x60 | (t << 4), 0, 0, 0, 0, 0, 0, 0])
            }
            State::DownloadInit { data, expedited } => {
                if r[0] != 0x60 {
                    return self.protocol("not a download response", AbortCode::BAD_COMMAND);
                }
                if !self.addressed(&r) {
                    return self.protocol("the response is for another object", AbortCode::GENERAL);
                }
                if expedited {
                    return self.finish(Ok(Vec::new()), None);
                }
                self.next_segment(data, 0, 0)
            }
            State::Downloading { data, pos, toggle } => {
                if r[0] != 0x20 | (toggle << 4) {
                    let why = if r[0] & 0xE0 == 0x20 { "toggle bit not alternated" } else { "not a segment response" };
                    return self.protocol(why, AbortCode::TOGGLE_BIT);
                }
                if pos >= data.len() {
                    return self.finish(Ok(Vec::new()), None);
                }
                self.next_segment(data, pos, toggle ^ 1)
            }
        }
    }

    fn next_segment(&mut self, data: Vec<u8>, pos: usize, toggle: u8) -> Step {
        let n = (data.len() - pos).min(7);
        let last = pos + n >= data.len();
        let mut f = [0u8; 8];
        f[0] = (toggle << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        f[1..1 + n].copy_from_slice(&data[pos..pos + n]);
        self.state = State::Downloading { data, pos: pos + n, toggle };
        Step::Send(f)
    }
}
