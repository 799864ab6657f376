//! The dictionary as a master reads and writes it: entries by SDO, decoded by their type,
//! with every failure in words. One trait ([`Sdo`]) over whatever carries the transfers: the
//! CLI's client on a bus, the gateway's core, the 309-3 client of the gateway.

use myohand_od::{DataType, EntryRef};

use crate::sdo_client::SdoError;
use myohand_wire::AbortCode;

/// A value read from the hand.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Int(i64),
    Text(String),
}

impl Value {
    pub fn json(&self) -> serde_json::Value {
        match self {
            Value::Int(v) => (*v).into(),
            Value::Text(t) => t.clone().into(),
        }
    }
}

/// Why reading or writing the dictionary of a node failed.
#[derive(Debug, thiserror::Error)]
pub enum OdError {
    /// The transfer of an entry failed (the node's abort, a timeout, a protocol error).
    /// (The cause is in the message, not a `source`: a chain would print it twice.)
    #[error("{name} (0x{index:04X}:{sub}): {cause}")]
    Transfer { name: String, index: u16, sub: u8, cause: SdoError },
    #[error("{0} is text, not a number")]
    Text(String),
    #[error("the hand refused to store: the access key is needed")]
    StoreLocked,
    #[error("storing: {0}")]
    Store(SdoError),
    #[error("the hand refused to restore its defaults: the access key is needed")]
    RestoreLocked,
    #[error("restoring the defaults: {0}")]
    Restore(SdoError),
    #[error("the hand refused the access key (wrong key; attempts are counted)")]
    KeyRefused,
    #[error("unlocking: {0}")]
    Unlock(SdoError),
    #[error("cannot read the key file {path}: {source}")]
    KeyFile { path: std::path::PathBuf, source: std::io::Error },
    #[error("the access key must be a number (decimal or 0x hex), not `{0}`")]
    BadKey(String),
}

/// SDO transfers to one node.
pub trait Sdo {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError>;
    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError>;

    /// Reads an entry and decodes it by its type.
    fn read(&mut self, e: &EntryRef) -> Result<Value, OdError> {
        let bytes = self.upload(e.index(), e.subindex()).map_err(|err| explain(e, err))?;
        Ok(decode(e.sub.data_type, &bytes))
    }

    /// Writes a raw value (already checked against the entry's limits).
    fn write(&mut self, e: &EntryRef, raw: i64) -> Result<(), OdError> {
        let n = e.sub.data_type.size_bytes().ok_or_else(|| OdError::Text(cli(e)))?;
        let bytes = (raw as u32).to_le_bytes();
        self.download(e.index(), e.subindex(), &bytes[..n]).map_err(|err| explain(e, err))
    }

    fn write_text(&mut self, e: &EntryRef, text: &str) -> Result<(), OdError> {
        self.download(e.index(), e.subindex(), text.as_bytes()).map_err(|err| explain(e, err))
    }

    /// Stores (0x1010 `sub`: 1 all, 2 communication, 3 application) and waits until the hand
    /// has committed it to its memory (0x2900:1 back to 0: it commits while the motor is
    /// idle, a group at most every 10 s), up to `wait`. `Ok(false)`: still pending then; a
    /// device without 0x2900 counts as committed.
    fn store(&mut self, sub: u8, wait: std::time::Duration) -> Result<bool, OdError> {
        self.download(0x1010, sub, &myohand_od::table::STORE_SIGNATURE.to_le_bytes()).map_err(|e| match e {
            SdoError::Aborted(c) if c == AbortCode::CANNOT_STORE => OdError::StoreLocked,
            e => OdError::Store(e),
        })?;
        let end = std::time::Instant::now() + wait;
        loop {
            match self.upload(0x2900, 1) {
                Ok(b) if b.first() == Some(&0) => return Ok(true),
                Ok(_) if std::time::Instant::now() < end => std::thread::sleep(std::time::Duration::from_millis(20)),
                Ok(_) => return Ok(false),
                Err(_) => return Ok(true), // no storage status: nothing to wait for
            }
        }
    }

    /// Restores the factory defaults (0x1011:1), in force from the hand's next reset.
    fn restore_defaults(&mut self) -> Result<(), OdError> {
        self.download(0x1011, 1, &myohand_od::table::RESTORE_SIGNATURE.to_le_bytes()).map_err(|e| match e {
            SdoError::Aborted(c) if c == AbortCode::CANNOT_STORE => OdError::RestoreLocked,
            e => OdError::Restore(e),
        })
    }

    /// Enters the access key (0x2F00:1).
    fn unlock(&mut self, key: u32) -> Result<(), OdError> {
        match self.download(0x2F00, 1, &key.to_le_bytes()) {
            Ok(()) => Ok(()),
            Err(SdoError::Aborted(c)) if c == AbortCode::CANNOT_STORE => Err(OdError::KeyRefused),
            Err(e) => Err(OdError::Unlock(e)),
        }
    }
}

/// The access key given without a prompt: `key_file`'s contents, else `MYOHAND_KEY`, else
/// none. The one place the daemon and the CLI source it (the CLI then prompts on a
/// terminal).
pub fn given_key(key_file: Option<&std::path::Path>) -> Result<Option<u32>, OdError> {
    if let Some(p) = key_file {
        let text = std::fs::read_to_string(p).map_err(|source| OdError::KeyFile { path: p.to_path_buf(), source })?;
        return parse_key(&text).map(Some);
    }
    std::env::var("MYOHAND_KEY").ok().map(|k| parse_key(&k)).transpose()
}

/// An access key as typed or stored in a key file: decimal or `0x` hex.
pub fn parse_key(text: &str) -> Result<u32, OdError> {
    let t = text.trim();
    myohand_od::parse_integer(t).and_then(|v| u32::try_from(v).ok()).ok_or_else(|| OdError::BadKey(t.to_string()))
}

pub fn cli(e: &EntryRef) -> String {
    let mut buf = [0u8; 64];
    e.cli_name(&mut buf).to_string()
}

pub fn explain(e: &EntryRef, err: SdoError) -> OdError {
    OdError::Transfer { name: cli(e), index: e.index(), sub: e.subindex(), cause: err }
}

pub fn decode(t: DataType, bytes: &[u8]) -> Value {
    match t {
        DataType::VisibleString => Value::Text(String::from_utf8_lossy(bytes).trim_end_matches('\0').to_string()),
        _ => Value::Int(t.from_raw_u32(le_u32(bytes))),
    }
}

/// The little-endian number in an SDO answer of up to 4 bytes (a shorter one zero-extended).
pub fn le_u32(bytes: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    let n = bytes.len().min(4);
    b[..n].copy_from_slice(&bytes[..n]);
    u32::from_le_bytes(b)
}
