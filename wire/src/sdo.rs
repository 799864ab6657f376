//! SDO frames (CiA 301 7.2.4.3), typed: every command specifier and flag is decoded here
//! once, and nowhere else reads an SDO frame by byte offset. A request is what a client sends
//! on 0x600 + node, a response what a server sends on 0x580 + node; block transfers' data
//! segments carry no command specifier and are [`BlockSegment`]s, told apart by the
//! transfer's state, not by their bytes.
//!
//! Decoding is strict where the specification fixes a bit: a reserved bit set or an unknown
//! command specifier is [`Malformed`]. Field values (block sizes, sizes, sequence numbers
//! past the sub-block) are the service's to judge, with the abort code that fits them; an
//! abort is taken whatever its reserved bits.

use crate::abort::AbortCode;

/// An object's address: index and sub-index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Address {
    pub index: u16,
    pub sub: u8,
}

impl Address {
    pub const fn new(index: u16, sub: u8) -> Address {
        Address { index, sub }
    }
}

/// Up to 4 bytes carried in an initiate frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Expedited {
    bytes: [u8; 4],
    /// The size the frame indicates (1..=4), if it indicates one.
    size: Option<u8>,
}

impl Expedited {
    /// `data` (1 to 4 bytes) with its size indicated; `None` for other lengths.
    pub fn sized(data: &[u8]) -> Option<Expedited> {
        if data.is_empty() || data.len() > 4 {
            return None;
        }
        let mut bytes = [0u8; 4];
        bytes[..data.len()].copy_from_slice(data);
        Some(Expedited { bytes, size: Some(data.len() as u8) })
    }
    /// Four bytes without a size indication (the receiver knows the type).
    pub const fn without_size(bytes: [u8; 4]) -> Expedited {
        Expedited { bytes, size: None }
    }
    /// All four bytes of the frame.
    pub const fn bytes(&self) -> &[u8; 4] {
        &self.bytes
    }
    /// The indicated size, if any.
    pub const fn size(&self) -> Option<u8> {
        self.size
    }
    /// The indicated bytes, or all four when no size is indicated.
    pub fn data(&self) -> &[u8] {
        &self.bytes[..self.size.unwrap_or(4) as usize]
    }
}

/// Up to 7 bytes of a segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chunk {
    bytes: [u8; 7],
    len: u8,
}

impl Chunk {
    /// The first (up to) 7 bytes of `data`.
    pub fn new(data: &[u8]) -> Chunk {
        let len = data.len().min(7);
        let mut bytes = [0u8; 7];
        bytes[..len].copy_from_slice(&data[..len]);
        Chunk { bytes, len: len as u8 }
    }
    pub fn data(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
    /// All 7 bytes, padding included (block segments carry no length).
    pub const fn bytes(&self) -> &[u8; 7] {
        &self.bytes
    }
    pub const fn len(&self) -> usize {
        self.len as usize
    }
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// How a download starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Download {
    /// The value is in this frame.
    Expedited(Expedited),
    /// Segments follow; the total size, if indicated.
    Segmented { size: Option<u32> },
}

/// A client's request (0x600 + node).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoRequest {
    InitiateDownload {
        at: Address,
        download: Download,
    },
    DownloadSegment {
        toggle: bool,
        chunk: Chunk,
        last: bool,
    },
    InitiateUpload {
        at: Address,
    },
    UploadSegment {
        toggle: bool,
    },
    BlockDownloadInitiate {
        at: Address,
        crc: bool,
        size: Option<u32>,
    },
    /// After the last sub-block: the bytes of the last segment that carry no data.
    BlockDownloadEnd {
        unused: u8,
        crc: u16,
    },
    BlockUploadInitiate {
        at: Address,
        crc: bool,
        blksize: u8,
        pst: u8,
    },
    BlockUploadStart,
    /// The client received a sub-block up to `ackseq` and takes `blksize` next.
    BlockUploadAck {
        ackseq: u8,
        blksize: u8,
    },
    /// The client's answer to the server's end of a block upload.
    BlockUploadEnded,
    Abort {
        at: Address,
        code: AbortCode,
    },
}

/// A server's response (0x580 + node).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoResponse {
    DownloadInitiated { at: Address },
    DownloadSegmentAck { toggle: bool },
    UploadExpedited { at: Address, data: Expedited },
    UploadSegmented { at: Address, size: Option<u32> },
    UploadSegment { toggle: bool, chunk: Chunk, last: bool },
    BlockDownloadInitiated { at: Address, crc: bool, blksize: u8 },
    BlockDownloadAck { ackseq: u8, blksize: u8 },
    BlockDownloadEnded,
    BlockUploadInitiated { at: Address, crc: bool, size: Option<u32> },
    BlockUploadEnd { unused: u8, crc: u16 },
    Abort { at: Address, code: AbortCode },
}

/// One data segment of a block transfer's sub-block: sequence number 1..=127, 7 bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockSegment {
    pub seq: u8,
    pub last: bool,
    pub data: [u8; 7],
}

/// A frame that is no SDO frame of its direction: wrong length, an unknown command
/// specifier or a reserved bit set. `at` is what its multiplexer bytes say (0:0 for a frame
/// too short to have them), for the abort that answers it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Malformed {
    pub at: Address,
}

impl core::fmt::Display for Malformed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("not a valid SDO frame")
    }
}

impl core::error::Error for Malformed {}

/// The largest sub-block (segments) CiA 301 allows.
pub const MAX_BLOCK_SIZE: u8 = 127;

/// The CRC of block transfers (CRC-16/XMODEM over the whole value).
pub fn block_crc(data: &[u8]) -> u16 {
    canopen_rs::sdo::block::crc16(data)
}

// The frame layout, private to this module: command byte, index (LE), sub-index, 4 bytes.

fn frame8(data: &[u8]) -> Result<&[u8; 8], Malformed> {
    <&[u8; 8]>::try_from(data).map_err(|_| Malformed { at: Address::new(0, 0) })
}

fn addressed(cmd: u8, at: Address, tail: [u8; 4]) -> [u8; 8] {
    let i = at.index.to_le_bytes();
    [cmd, i[0], i[1], at.sub, tail[0], tail[1], tail[2], tail[3]]
}

fn address(f: &[u8; 8]) -> Address {
    Address::new(u16::from_le_bytes([f[1], f[2]]), f[3])
}

fn tail_u32(f: &[u8; 8]) -> u32 {
    u32::from_le_bytes([f[4], f[5], f[6], f[7]])
}

fn tail(f: &[u8; 8]) -> [u8; 4] {
    [f[4], f[5], f[6], f[7]]
}

fn bit(f: &[u8; 8], mask: u8) -> bool {
    f[0] & mask != 0
}

fn with_chunk(cmd: u8, chunk: &Chunk) -> [u8; 8] {
    let mut f = [0u8; 8];
    f[0] = cmd;
    f[1..].copy_from_slice(&chunk.bytes);
    f
}

/// A segment's header: toggle (bit 4), unused bytes (bits 1-3), last (bit 0).
fn segment_cmd(cs: u8, toggle: bool, chunk: &Chunk, last: bool) -> u8 {
    (cs << 5) | (u8::from(toggle) << 4) | (((7 - chunk.len) & 7) << 1) | u8::from(last)
}

fn segment_chunk(f: &[u8; 8]) -> Chunk {
    let len = 7 - ((f[0] >> 1) & 7);
    let mut bytes = [0u8; 7];
    bytes[..len as usize].copy_from_slice(&f[1..1 + len as usize]);
    Chunk { bytes, len }
}

fn expedited_cmd(cs: u8, e: &Expedited) -> u8 {
    match e.size {
        Some(n) => (cs << 5) | ((4 - n) << 2) | 0x03,
        None => (cs << 5) | 0x02,
    }
}

/// An initiate frame's `n` (bits 2-3) counts unused bytes only when the frame is expedited
/// and sized (`e` and `s`); otherwise it is 0.
fn n_valid(f: &[u8; 8]) -> bool {
    f[0] & 0x03 == 0x03 || f[0] & 0x0C == 0
}

/// The bytes past an indicated size are padding, not data: they are dropped.
fn expedited(f: &[u8; 8]) -> Expedited {
    let size = bit(f, 0x01).then(|| 4 - ((f[0] >> 2) & 3));
    // A mask rather than a fill of a computed range: this runs for every expedited frame
    // (measured: 47 instructions a frame with the fill, tools/budget).
    let keep = u32::MAX >> (8 * (4 - size.unwrap_or(4) as u32));
    let bytes = (u32::from_le_bytes(tail(f)) & keep).to_le_bytes();
    Expedited { bytes, size }
}

fn end_frame(cmd: u8, unused: u8, crc: u16) -> [u8; 8] {
    let c = crc.to_le_bytes();
    [cmd | ((unused & 7) << 2), c[0], c[1], 0, 0, 0, 0, 0]
}

fn abort_frame(at: Address, code: AbortCode) -> [u8; 8] {
    addressed(0x80, at, code.0.to_le_bytes())
}

impl SdoRequest {
    pub fn encode(&self) -> [u8; 8] {
        match *self {
            SdoRequest::InitiateDownload { at, download: Download::Expedited(e) } => {
                addressed(expedited_cmd(1, &e), at, e.bytes)
            }
            SdoRequest::InitiateDownload { at, download: Download::Segmented { size } } => match size {
                Some(n) => addressed(0x21, at, n.to_le_bytes()),
                None => addressed(0x20, at, [0; 4]),
            },
            SdoRequest::DownloadSegment { toggle, chunk, last } => {
                with_chunk(segment_cmd(0, toggle, &chunk, last), &chunk)
            }
            SdoRequest::InitiateUpload { at } => addressed(0x40, at, [0; 4]),
            SdoRequest::UploadSegment { toggle } => [0x60 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0],
            SdoRequest::BlockDownloadInitiate { at, crc, size } => {
                let cmd = 0xC0 | (u8::from(crc) << 2) | (u8::from(size.is_some()) << 1);
                addressed(cmd, at, size.unwrap_or(0).to_le_bytes())
            }
            SdoRequest::BlockDownloadEnd { unused, crc } => end_frame(0xC1, unused, crc),
            SdoRequest::BlockUploadInitiate { at, crc, blksize, pst } => {
                addressed(0xA0 | (u8::from(crc) << 2), at, [blksize, pst, 0, 0])
            }
            SdoRequest::BlockUploadStart => [0xA3, 0, 0, 0, 0, 0, 0, 0],
            SdoRequest::BlockUploadAck { ackseq, blksize } => [0xA2, ackseq, blksize, 0, 0, 0, 0, 0],
            SdoRequest::BlockUploadEnded => [0xA1, 0, 0, 0, 0, 0, 0, 0],
            SdoRequest::Abort { at, code } => abort_frame(at, code),
        }
    }

    /// A request frame's data (exactly 8 bytes). Block download data segments are not
    /// requests: a server in a block download reads them with [`BlockSegment::decode`].
    // Inlined into the server's match: the enum is then never built in memory (tools/budget:
    // 646 instructions a served frame called, 517 inlined, and a smaller image).
    #[inline(always)]
    pub fn decode(data: &[u8]) -> Result<SdoRequest, Malformed> {
        let f = frame8(data)?;
        let at = address(f);
        Ok(match f[0] >> 5 {
            0 => SdoRequest::DownloadSegment { toggle: bit(f, 0x10), chunk: segment_chunk(f), last: bit(f, 0x01) },
            1 => {
                if f[0] & 0x10 != 0 || !n_valid(f) {
                    return Err(Malformed { at });
                }
                let download = if bit(f, 0x02) {
                    Download::Expedited(expedited(f))
                } else {
                    Download::Segmented { size: bit(f, 0x01).then(|| tail_u32(f)) }
                };
                SdoRequest::InitiateDownload { at, download }
            }
            2 if f[0] & 0x1F == 0 => SdoRequest::InitiateUpload { at },
            3 if f[0] & 0x0F == 0 => SdoRequest::UploadSegment { toggle: bit(f, 0x10) },
            // An abort is taken whatever its reserved bits: the transfer ends either way.
            4 => SdoRequest::Abort { at, code: AbortCode(tail_u32(f)) },
            5 => match f[0] & 0x1B {
                0x00 => SdoRequest::BlockUploadInitiate { at, crc: bit(f, 0x04), blksize: f[4], pst: f[5] },
                0x03 if f[0] & 0x04 == 0 => SdoRequest::BlockUploadStart,
                0x02 if f[0] & 0x04 == 0 => SdoRequest::BlockUploadAck { ackseq: f[1], blksize: f[2] },
                0x01 if f[0] & 0x04 == 0 => SdoRequest::BlockUploadEnded,
                _ => return Err(Malformed { at }),
            },
            6 if f[0] & 0x01 == 0 && f[0] & 0x18 == 0 => {
                SdoRequest::BlockDownloadInitiate { at, crc: bit(f, 0x04), size: bit(f, 0x02).then(|| tail_u32(f)) }
            }
            6 if f[0] & 0x03 == 0x01 => {
                SdoRequest::BlockDownloadEnd { unused: (f[0] >> 2) & 7, crc: u16::from_le_bytes([f[1], f[2]]) }
            }
            _ => return Err(Malformed { at }),
        })
    }
}

impl SdoResponse {
    // Inlined where the server builds each answer (see SdoRequest::decode).
    #[inline(always)]
    pub fn encode(&self) -> [u8; 8] {
        match *self {
            SdoResponse::DownloadInitiated { at } => addressed(0x60, at, [0; 4]),
            SdoResponse::DownloadSegmentAck { toggle } => [0x20 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0],
            SdoResponse::UploadExpedited { at, data } => addressed(expedited_cmd(2, &data), at, data.bytes),
            SdoResponse::UploadSegmented { at, size } => match size {
                Some(n) => addressed(0x41, at, n.to_le_bytes()),
                None => addressed(0x40, at, [0; 4]),
            },
            SdoResponse::UploadSegment { toggle, chunk, last } => {
                with_chunk(segment_cmd(0, toggle, &chunk, last), &chunk)
            }
            SdoResponse::BlockDownloadInitiated { at, crc, blksize } => {
                addressed(0xA0 | (u8::from(crc) << 2), at, [blksize, 0, 0, 0])
            }
            SdoResponse::BlockDownloadAck { ackseq, blksize } => [0xA2, ackseq, blksize, 0, 0, 0, 0, 0],
            SdoResponse::BlockDownloadEnded => [0xA1, 0, 0, 0, 0, 0, 0, 0],
            SdoResponse::BlockUploadInitiated { at, crc, size } => {
                let cmd = 0xC0 | (u8::from(crc) << 2) | (u8::from(size.is_some()) << 1);
                addressed(cmd, at, size.unwrap_or(0).to_le_bytes())
            }
            SdoResponse::BlockUploadEnd { unused, crc } => end_frame(0xC1, unused, crc),
            SdoResponse::Abort { at, code } => abort_frame(at, code),
        }
    }

    /// A response frame's data (exactly 8 bytes). Block upload data segments are not
    /// responses: a client in a block upload reads them with [`BlockSegment::decode`].
    pub fn decode(data: &[u8]) -> Result<SdoResponse, Malformed> {
        let f = frame8(data)?;
        let at = address(f);
        Ok(match f[0] >> 5 {
            0 => SdoResponse::UploadSegment { toggle: bit(f, 0x10), chunk: segment_chunk(f), last: bit(f, 0x01) },
            1 if f[0] & 0x0F == 0 => SdoResponse::DownloadSegmentAck { toggle: bit(f, 0x10) },
            2 if f[0] & 0x10 == 0 && n_valid(f) => {
                if bit(f, 0x02) {
                    SdoResponse::UploadExpedited { at, data: expedited(f) }
                } else {
                    SdoResponse::UploadSegmented { at, size: bit(f, 0x01).then(|| tail_u32(f)) }
                }
            }
            3 if f[0] & 0x1F == 0 => SdoResponse::DownloadInitiated { at },
            4 if f[0] & 0x1F == 0 => SdoResponse::Abort { at, code: AbortCode(tail_u32(f)) },
            5 => match f[0] & 0x1B {
                0x00 => SdoResponse::BlockDownloadInitiated { at, crc: bit(f, 0x04), blksize: f[4] },
                0x02 if f[0] & 0x04 == 0 => SdoResponse::BlockDownloadAck { ackseq: f[1], blksize: f[2] },
                0x01 if f[0] & 0x04 == 0 => SdoResponse::BlockDownloadEnded,
                _ => return Err(Malformed { at }),
            },
            6 if f[0] & 0x19 == 0 => {
                SdoResponse::BlockUploadInitiated { at, crc: bit(f, 0x04), size: bit(f, 0x02).then(|| tail_u32(f)) }
            }
            6 if f[0] & 0x03 == 0x01 => {
                SdoResponse::BlockUploadEnd { unused: (f[0] >> 2) & 7, crc: u16::from_le_bytes([f[1], f[2]]) }
            }
            _ => return Err(Malformed { at }),
        })
    }
}

impl BlockSegment {
    /// Segment `seq` (1..=127) of a sub-block, with up to 7 bytes of `data`.
    pub fn new(seq: u8, data: &[u8], last: bool) -> BlockSegment {
        let mut d = [0u8; 7];
        let n = data.len().min(7);
        d[..n].copy_from_slice(&data[..n]);
        BlockSegment { seq: seq & 0x7F, last, data: d }
    }
    pub fn encode(&self) -> [u8; 8] {
        let mut f = [0u8; 8];
        f[0] = (self.seq & 0x7F) | if self.last { 0x80 } else { 0 };
        f[1..].copy_from_slice(&self.data);
        f
    }
    /// Any 8 bytes are a segment; sequence number 0 is [`Malformed`].
    pub fn decode(data: &[u8]) -> Result<BlockSegment, Malformed> {
        let f = frame8(data)?;
        let seq = f[0] & 0x7F;
        if seq == 0 {
            return Err(Malformed { at: address(f) });
        }
        let mut d = [0u8; 7];
        d.copy_from_slice(&f[1..]);
        Ok(BlockSegment { seq, last: bit(f, 0x80), data: d })
    }
}

/// Is this frame a client's abort (command byte 0x80)? A block download's segment with
/// sequence 0 and no last flag has the same first byte: CiA 301 resolves it as an abort.
pub fn is_abort(data: &[u8]) -> bool {
    data.len() == 8 && data[0] == 0x80
}

#[cfg(test)]
mod tests;
