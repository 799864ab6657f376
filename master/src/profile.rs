//! Patient profiles: the prosthetist's settings of one fitting, in TOML.
//!
//! ```toml
//! [profile]
//! product = "myohand"
//! product_code = 1
//! firmware = "0.1.0"
//! serial = 7
//! comment = "left hand, fitted 2026-12-13"
//!
//! [values]
//! "grip.max-force.opposed" = "45.0 N"
//! "grip.timeout" = "300 ms"
//! ```
//!
//! The same profile can be a CiA 306 DCF (a file named `*.dcf`): the hand's EDS with a
//! `ParameterValue` (raw, as CANopen tools write it) for each setting and for the identity
//! (product code 0x1018:2, serial 0x1018:4, firmware 0x100A), a `[DeviceComissioning]`
//! section and the comment in `[Comments]`; python-canopen and other CANopen tools read and
//! write it. Any other entry with a `ParameterValue` is refused, as an unknown TOML key is.
//!
//! Import validates every value before anything is sent, shows the differences, asks, then
//! writes all or nothing (a refused write restores what was written before it), stores with
//! 0x1010 and reads everything back. Unstored writes do not survive a reset of the hand, so a
//! reset half way leaves the previous settings too.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use myohand_od::{by_name, entries, EntryRef, Storage};
use serde::{Deserialize, Serialize};

use crate::od_client::{cli, OdError, Sdo, Value};

/// Why a profile could not be read, written, checked or imported. Every problem a file has
/// is listed, not only the first.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error(transparent)]
    Od(#[from] OdError),
    /// A file operation failed (its cause is the error's source).
    #[error("cannot {action} {}", path.display())]
    Io { action: &'static str, path: std::path::PathBuf, source: std::io::Error },
    #[error("formatting the profile: {0}")]
    Format(#[from] toml::ser::Error),
    #[error("{} is not a valid profile: {reason}", path.display())]
    Invalid { path: std::path::PathBuf, reason: String },
    #[error("{} is not a valid DCF profile: {}", path.display(), problems.join("\n  "))]
    InvalidDcf { path: std::path::PathBuf, problems: Vec<String> },
    /// A DCF's problems, before it is named by its path.
    #[error("{}", .0.join("\n  "))]
    Dcf(Vec<String>),
    #[error("the profile has bad values:\n  {}", .0.join("\n  "))]
    BadValues(Vec<String>),
    #[error("the profile cannot be imported, nothing was written:\n  {}", .0.join("\n  "))]
    NotImportable(Vec<String>),
    #[error("stored, but the hand had not committed it to memory after 15 s (0x2900:1): check again")]
    NotCommitted,
    #[error("{name} reads back {got}, not {want}")]
    ReadBack { name: String, got: String, want: String },
    #[error("{cause}; the import was undone: the hand has its previous settings")]
    Undone { cause: Box<ProfileError> },
    #[error(
        "{cause}; undoing failed for {} (the hand may have been reset: unstored values are gone \
         at a reset, the stored previous settings are what it runs)",
        failed.join(", ")
    )]
    NotUndone { cause: Box<ProfileError>, failed: Vec<String> },
}

/// A file operation's error, with what it was doing and to which path.
fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> ProfileError {
    let path = path.to_path_buf();
    move |source| ProfileError::Io { action, path, source }
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Header {
    pub product: String,
    pub product_code: u32,
    pub firmware: String,
    pub serial: u32,
    #[serde(default)]
    pub comment: String,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Profile {
    pub profile: Header,
    pub values: BTreeMap<String, String>,
    /// The last EMG fitting (`myohand fit`, the fitting page): its date, figures, what was
    /// written and the training scores. The clinical record's, not a setting: import
    /// ignores it, a DCF does not carry it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fitting: Option<crate::fitting::Record>,
}

/// The entries a profile carries: the stored application settings a prosthetist tunes.
pub fn profile_entries() -> Vec<EntryRef> {
    entries().filter(|e| e.sub.storage == Storage::Application && e.sub.access.writable()).collect()
}

fn text_of(e: &EntryRef, v: &Value) -> String {
    match v {
        Value::Int(raw) => e.display(*raw).to_string(),
        Value::Text(t) => t.clone(),
    }
}

fn int(c: &mut dyn Sdo, name: &str) -> Result<i64, OdError> {
    match c.read(&by_name(name).expect("identity entry"))? {
        Value::Int(v) => Ok(v),
        Value::Text(_) => Ok(0),
    }
}

fn firmware(c: &mut dyn Sdo) -> Result<String, OdError> {
    match c.read(&by_name("software-version").expect("entry"))? {
        Value::Text(t) => Ok(t),
        Value::Int(v) => Ok(v.to_string()),
    }
}

/// Reads the hand's profile.
pub fn read(c: &mut dyn Sdo, comment: &str) -> Result<Profile, ProfileError> {
    let mut values = BTreeMap::new();
    for e in profile_entries() {
        let v = c.read(&e)?;
        values.insert(cli(&e), text_of(&e, &v));
    }
    Ok(Profile {
        profile: Header {
            product: "myohand".into(),
            product_code: int(c, "identity.product-code")? as u32,
            firmware: firmware(c)?,
            serial: int(c, "identity.serial")? as u32,
            comment: comment.into(),
        },
        values,
        fitting: None,
    })
}

/// Writes a file atomically: a temporary file beside it (a unique name, created exclusively,
/// removed on any failure), synced, renamed over it, then the directory synced so that the
/// rename itself survives a power cut. The old file stays whole until the rename.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), ProfileError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("profile");
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io("write a temporary file in", dir))?;
    let tmp_path = tmp.path().to_path_buf();
    tmp.write_all(text.as_bytes()).map_err(io("write", &tmp_path))?;
    tmp.as_file().sync_all().map_err(io("sync", &tmp_path))?;
    // On failure the temporary file is deleted (tempfile's drop), never left behind.
    tmp.persist(path).map_err(|e| e.error).map_err(io("replace", path))?;
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(io("sync the directory", dir))?;
    Ok(())
}

/// Whether a path names a DCF (`*.dcf`) rather than a TOML profile.
pub fn is_dcf(path: &Path) -> bool {
    path.extension().is_some_and(|x| x.eq_ignore_ascii_case("dcf"))
}

/// Writes a profile to `path` atomically, as a DCF for `*.dcf` (for node `node`), else TOML
/// under the `title` comment line.
pub fn save(path: &Path, p: &Profile, node: u8, title: &str) -> Result<(), ProfileError> {
    let text = if is_dcf(path) {
        to_dcf(p, node, path.file_name().and_then(|n| n.to_str()).unwrap_or("myohand.dcf"))?
    } else {
        to_toml(p, title)?
    };
    write_atomic(path, &text)
}

/// Reads the hand's profile into `path` (TOML, or a DCF for `*.dcf`).
pub fn export(c: &mut dyn Sdo, path: &Path, comment: &str, node: u8) -> Result<usize, ProfileError> {
    let p = read(c, comment)?;
    let title = format!("myohand patient profile: `myohand profile import {}` restores it", path.display());
    save(path, &p, node, &title)?;
    Ok(p.values.len())
}

/// Parses a profile's text (TOML, or a DCF), as uploaded rather than read from a file.
pub fn parse(text: &str, dcf: bool) -> Result<Profile, ProfileError> {
    if dcf {
        return from_dcf(text);
    }
    toml::from_str(text).map_err(|e| ProfileError::Invalid { path: "the upload".into(), reason: e.to_string() })
}

/// The profile as TOML text, under a comment line.
pub fn to_toml(p: &Profile, title: &str) -> Result<String, ProfileError> {
    Ok(format!("# {title}\n{}", toml::to_string_pretty(p)?))
}

/// Reads and checks a profile file (TOML, or a DCF for `*.dcf`); every problem is listed,
/// none is written.
pub fn load(path: &Path) -> Result<Profile, ProfileError> {
    let text = std::fs::read_to_string(path).map_err(io("read", path))?;
    if is_dcf(path) {
        return from_dcf(&text).map_err(|e| match e {
            ProfileError::Dcf(problems) => ProfileError::InvalidDcf { path: path.to_path_buf(), problems },
            other => other,
        });
    }
    toml::from_str(&text).map_err(|e| ProfileError::Invalid { path: path.to_path_buf(), reason: e.to_string() })
}

const PRODUCT_CODE: (u16, u8) = (0x1018, 2);
const SERIAL: (u16, u8) = (0x1018, 4);
const FIRMWARE: (u16, u8) = (0x100A, 0);

/// The profile as a DCF: the hand's EDS with the values of the profile.
pub fn to_dcf(p: &Profile, node: u8, file_name: &str) -> Result<String, ProfileError> {
    let mut values = BTreeMap::new();
    values.insert(PRODUCT_CODE, p.profile.product_code.to_string());
    values.insert(SERIAL, p.profile.serial.to_string());
    values.insert(FIRMWARE, p.profile.firmware.clone());
    let mut errors = Vec::new();
    for (name, text) in &p.values {
        match by_name(name) {
            None => errors.push(format!("{name}: no such entry")),
            Some(e) if e.sub.data_type == myohand_od::DataType::VisibleString => {
                values.insert((e.index(), e.subindex()), text.clone());
            }
            Some(e) => match e.parse_value(text) {
                Ok(raw) => {
                    values.insert((e.index(), e.subindex()), raw.to_string());
                }
                Err(err) => errors.push(format!("{name} = {text}: {err}")),
            },
        }
    }
    if !errors.is_empty() {
        return Err(ProfileError::BadValues(errors));
    }
    let mut out = String::new();
    let mut in_comments = false;
    for line in myohand_od::eds::generate().lines() {
        // The EDS's own comments give way to the profile's (one [Comments] section).
        if line.starts_with('[') {
            in_comments = line.eq_ignore_ascii_case("[Comments]");
        }
        if in_comments {
            continue;
        }
        if line.starts_with("FileName=") {
            out.push_str(&format!("FileName={file_name}\n"));
            continue;
        }
        out.push_str(line);
        out.push('\n');
        let key = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')).and_then(crate::eds::section_key);
        if let Some(v) = key.and_then(|k| values.get(&k)) {
            out.push_str(&format!("ParameterValue={v}\n"));
        }
    }
    out.push_str(&format!("\n[DeviceComissioning]\nNodeID={node}\nNodeName=myohand\n"));
    let comments: Vec<&str> = p.profile.comment.lines().collect();
    out.push_str(&format!("\n[Comments]\nLines={}\n", comments.len()));
    for (i, l) in comments.iter().enumerate() {
        out.push_str(&format!("Line{}={l}\n", i + 1));
    }
    Ok(out)
}

/// A raw DCF value of an entry of this type: decimal, hex or octal (a hex value of a signed
/// type is its two's complement, as tools write it).
fn dcf_raw(data_type: myohand_od::DataType, text: &str) -> Option<i64> {
    let v = crate::eds::resolve(text, 0)?;
    let bits = data_type.size_bits() as u32;
    let hex = text.trim().to_ascii_lowercase().starts_with("0x");
    if data_type.is_signed() && hex && bits < 64 && v >= 1 << (bits - 1) && v < 1 << bits {
        return Some(v - (1 << bits));
    }
    Some(v)
}

/// Reads a DCF as a profile; every problem is listed.
pub fn from_dcf(text: &str) -> Result<Profile, ProfileError> {
    let dcf = crate::eds::Eds::parse(text).map_err(|e| ProfileError::Dcf(vec![e.to_string()]))?;
    let mut errors = Vec::new();
    let mut values = BTreeMap::new();
    let (mut code, mut serial, mut firmware) = (None, None, None);
    for (&(index, sub), entry) in &dcf.entries {
        let Some((text, line)) = &entry.value else { continue };
        let at = format!("line {line}, 0x{index:04X}:{sub}");
        let Ok(e) = myohand_od::entry(index, sub) else {
            errors.push(format!("{at}: not in the hand's dictionary"));
            continue;
        };
        if (index, sub) == FIRMWARE {
            firmware = Some(text.clone());
            continue;
        }
        if e.sub.data_type == myohand_od::DataType::VisibleString {
            values.insert(cli(&e), text.clone());
            continue;
        }
        let Some(raw) = dcf_raw(e.sub.data_type, text) else {
            errors.push(format!("{at} ({}): `{text}` is not a number", cli(&e)));
            continue;
        };
        match (index, sub) {
            PRODUCT_CODE => code = Some(raw as u32),
            SERIAL => serial = Some(raw as u32),
            _ => {
                if let Err(err) = e.check_raw(raw) {
                    let limit = if err == myohand_od::units::RangeError::TooHigh { "above" } else { "below" };
                    errors.push(format!("{at} ({}): {raw} is {limit} the entry's limits", cli(&e)));
                } else {
                    values.insert(cli(&e), e.display(raw).to_string());
                }
            }
        }
    }
    // Entries the profile does not carry are refused by `plan`, with the others' problems;
    // here only what a profile header needs.
    if code.is_none() {
        errors.push("no ParameterValue for the product code (0x1018:2)".into());
    }
    if firmware.is_none() {
        errors.push("no ParameterValue for the firmware version (0x100A)".into());
    }
    if !errors.is_empty() {
        return Err(ProfileError::Dcf(errors));
    }
    Ok(Profile {
        profile: Header {
            product: if dcf.product_name.is_empty() { "myohand".into() } else { dcf.product_name.clone() },
            product_code: code.unwrap_or(0),
            firmware: firmware.unwrap_or_default(),
            serial: serial.unwrap_or(0),
            comment: dcf.comments.join("\n"),
        },
        values,
        fitting: None,
    })
}

/// One setting to change: (entry, raw now, raw wanted) for numbers; text as raw text.
#[derive(Clone, Debug)]
pub struct Change {
    pub entry: EntryRef,
    pub old: Value,
    pub new: Value,
}

/// Validates a profile against the hand and the dictionary; returns the changes.
pub fn plan(c: &mut dyn Sdo, p: &Profile) -> Result<Vec<Change>, ProfileError> {
    let mut errors = Vec::new();
    if p.profile.product != "myohand" {
        errors.push(format!("the profile is for `{}`, not a myohand", p.profile.product));
    }
    let code = int(c, "identity.product-code")? as u32;
    if p.profile.product_code != code {
        errors.push(format!("the profile is for product code {}, this hand is {code}", p.profile.product_code));
    }
    let fw = firmware(c)?;
    let major_minor = |v: &str| v.split('.').take(2).collect::<Vec<_>>().join(".");
    if major_minor(&p.profile.firmware) != major_minor(&fw) {
        errors.push(format!("the profile is for firmware {}, this hand runs {fw}", p.profile.firmware));
    }
    let allowed = profile_entries();
    let mut wanted = Vec::new();
    for (name, text) in &p.values {
        let Some(e) = by_name(name) else {
            errors.push(format!("{name}: no such entry"));
            continue;
        };
        if e.sub.storage == Storage::Calibration {
            errors.push(format!(
                "{name}: the unit's own calibration (the manufacturer's, per hand): a patient profile never carries it, \
                 so that a profile restored to a replacement hand cannot bring the old unit's calibration"
            ));
            continue;
        }
        if !allowed.contains(&e) {
            errors.push(format!("{name}: not a profile setting (not a stored, writable setting)"));
            continue;
        }
        if e.sub.data_type == myohand_od::DataType::VisibleString {
            if text.len() > myohand_od::table::TEXT_CAPACITY {
                errors.push(format!("{name}: longer than {} bytes", myohand_od::table::TEXT_CAPACITY));
            }
            wanted.push((e, Value::Text(text.clone())));
            continue;
        }
        match e.parse_value(text) {
            Ok(raw) => wanted.push((e, Value::Int(raw))),
            Err(err) => errors.push(format!("{name} = {text}: {err}")),
        }
    }
    if !errors.is_empty() {
        return Err(ProfileError::NotImportable(errors));
    }
    let mut changes = Vec::new();
    for (e, new) in wanted {
        let old = c.read(&e)?;
        if old != new {
            changes.push(Change { entry: e, old, new });
        }
    }
    Ok(changes)
}

pub fn describe(changes: &[Change]) -> String {
    let mut out = String::new();
    for ch in changes {
        let n = cli(&ch.entry);
        out.push_str(&format!("  {n:<40} {} -> {}\n", text_of(&ch.entry, &ch.old), text_of(&ch.entry, &ch.new)));
    }
    out
}

fn put(c: &mut dyn Sdo, e: &EntryRef, v: &Value) -> Result<(), OdError> {
    match v {
        Value::Int(raw) => c.write(e, *raw),
        Value::Text(t) => c.write_text(e, t),
    }
}

/// Writes the changes all or nothing, stores them and reads them back.
pub fn apply(c: &mut dyn Sdo, changes: &[Change], key: u32) -> Result<(), ProfileError> {
    c.unlock(key)?;
    // Consistency rules between entries (a dead zone below its full scale...) can need an
    // order: writes the hand refuses are retried after the others while a round progresses.
    let mut todo: Vec<&Change> = changes.iter().collect();
    let mut done: Vec<&Change> = Vec::new();
    while !todo.is_empty() {
        let before = todo.len();
        let mut refused = Vec::new();
        let mut last_err = None;
        for ch in todo {
            match put(c, &ch.entry, &ch.new) {
                Ok(()) => done.push(ch),
                Err(e) => {
                    last_err = Some(e);
                    refused.push(ch);
                }
            }
        }
        if let Some(err) = last_err.filter(|_| refused.len() == before) {
            return Err(rollback(c, &done, key, err.into()));
        }
        todo = refused;
    }
    match c.store(3, std::time::Duration::from_secs(15)) {
        Ok(true) => {}
        Ok(false) => return Err(ProfileError::NotCommitted),
        Err(e) => return Err(rollback(c, &done, key, e.into())),
    }
    for ch in changes {
        let back = c.read(&ch.entry)?;
        if back != ch.new {
            let (got, want) = (text_of(&ch.entry, &back), text_of(&ch.entry, &ch.new));
            return Err(ProfileError::ReadBack { name: cli(&ch.entry), got, want });
        }
    }
    Ok(())
}

fn rollback(c: &mut dyn Sdo, done: &[&Change], key: u32, cause: ProfileError) -> ProfileError {
    let _ = c.unlock(key);
    let mut failed = Vec::new();
    for ch in done.iter().rev() {
        if put(c, &ch.entry, &ch.old).is_err() {
            failed.push(cli(&ch.entry));
        }
    }
    let cause = Box::new(cause);
    if failed.is_empty() {
        ProfileError::Undone { cause }
    } else {
        ProfileError::NotUndone { cause, failed }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn defaults() -> Profile {
        let values = profile_entries()
            .into_iter()
            .map(|e| {
                let text = match e.sub.data_type {
                    myohand_od::DataType::VisibleString => "patient A".to_string(),
                    _ => e.display(e.sub.default.resolve(16)).to_string(),
                };
                (cli(&e), text)
            })
            .collect();
        let header = Header {
            product: "myohand".into(),
            product_code: 1,
            firmware: "0.1.0".into(),
            serial: 7,
            comment: "left hand\nfitted 2026-12-13".into(),
        };
        Profile { profile: header, values, fitting: None }
    }

    #[test]
    fn a_profile_survives_the_dcf_and_back() {
        let p = defaults();
        let text = to_dcf(&p, 16, "node-16.dcf").unwrap();
        assert!(text.contains("FileName=node-16.dcf") && text.contains("NodeID=16"));
        assert_eq!(text.matches("[Comments]").count(), 1);
        let back = from_dcf(&text).unwrap();
        assert_eq!(back.values, p.values);
        assert_eq!(
            (back.profile.product.as_str(), back.profile.product_code, back.profile.firmware.as_str()),
            ("myohand", 1, "0.1.0")
        );
        assert_eq!((back.profile.serial, back.profile.comment.as_str()), (7, "left hand\nfitted 2026-12-13"));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(if std::env::var("MYOHAND_FUZZ").is_ok() { 5_000 } else { 64 }))]
        /// Any edit of a DCF's lines (garbage, values of any text, sections cut) gives a
        /// profile whose every value is within its entry's limits, or an error: no panic.
        #[test]
        fn an_edited_dcf_reads_as_a_valid_profile_or_an_error(
            edits in proptest::collection::vec((0usize..3000, "[ -~]{0,24}", 0u8..4), 1..12)
        ) {
            let text = to_dcf(&defaults(), 16, "x.dcf").unwrap();
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            for (at, junk, how) in edits {
                let i = at % lines.len();
                match how {
                    0 => lines[i] = junk,
                    1 => lines[i] = format!("ParameterValue={junk}"),
                    2 => { lines.remove(i); }
                    _ => lines.insert(i, format!("[{junk}]")),
                }
            }
            if let Ok(p) = from_dcf(&lines.join("\n")) {
                for (name, text) in &p.values {
                    let e = by_name(name).unwrap();
                    if e.sub.data_type != myohand_od::DataType::VisibleString {
                        proptest::prop_assert!(e.parse_value(text).is_ok(), "{name} = {text}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_signed_value_in_hex_is_its_twos_complement() {
        use myohand_od::DataType::*;
        assert_eq!(dcf_raw(Integer16, "0xFFFF"), Some(-1));
        assert_eq!(dcf_raw(Integer16, "-1"), Some(-1));
        assert_eq!(dcf_raw(Integer8, "0x80"), Some(-128));
        assert_eq!(dcf_raw(Unsigned16, "0xFFFF"), Some(65535));
        assert_eq!(dcf_raw(Integer32, "0x7FFFFFFF"), Some(i32::MAX as i64));
        assert_eq!(dcf_raw(Unsigned8, "twelve"), None);
    }

    #[test]
    fn a_dcf_without_identity_or_with_foreign_entries_is_refused_with_every_reason() {
        let p = defaults();
        let text = to_dcf(&p, 16, "x.dcf").unwrap().replace("ParameterValue=0.1.0\n", "");
        let at = text.find("[1018sub2]\n").unwrap();
        let v = at + text[at..].find("ParameterValue=1\n").unwrap();
        let text = format!("{}ParameterValue=one{}", &text[..v], &text[v + "ParameterValue=1".len()..]);
        let err = format!("{:#}", from_dcf(&text).unwrap_err());
        assert!(err.contains("firmware version (0x100A)"), "{err}");
        assert!(err.contains("0x1018:2") && err.contains("is not a number"), "{err}");
        let foreign =
            to_dcf(&p, 16, "x.dcf").unwrap() + "\n[6000]\nParameterName=x\nDataType=0x0005\nParameterValue=1\n";
        let err = format!("{:#}", from_dcf(&foreign).unwrap_err());
        assert!(err.contains("0x6000:0: not in the hand's dictionary"), "{err}");
    }

    #[test]
    fn an_atomic_write_replaces_the_file_whole_and_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("node-16.toml");
        write_atomic(&path, "first").unwrap();
        write_atomic(&path, "second").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "second");
        let names = |d: &Path| std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name()).collect::<Vec<_>>();
        assert_eq!(names(dir.path()), vec![std::ffi::OsString::from("node-16.toml")], "no temporary file left");
        // The rename fails (a directory where the file should go): an error naming the
        // path, the directory as it was, and no temporary file left behind.
        let blocked = dir.path().join("blocked.toml");
        std::fs::create_dir(&blocked).unwrap();
        std::fs::write(blocked.join("inside"), "kept").unwrap();
        let err = format!("{:#}", write_atomic(&blocked, "new").unwrap_err());
        assert!(err.contains("cannot replace") && err.contains("blocked.toml"), "{err}");
        assert_eq!(std::fs::read_to_string(blocked.join("inside")).unwrap(), "kept");
        let mut left = names(dir.path());
        left.sort();
        assert_eq!(left, vec![std::ffi::OsString::from("blocked.toml"), "node-16.toml".into()]);
        // A directory that cannot be written: a clear error, nothing changed.
        let err = format!("{:#}", write_atomic(&dir.path().join("missing/x.toml"), "x").unwrap_err());
        assert!(err.contains("cannot write a temporary file in"), "{err}");
    }
}
