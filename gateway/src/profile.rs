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
//! Import validates every value before anything is sent, shows the differences, asks, then
//! writes all or nothing (a refused write restores what was written before it), stores with
//! 0x1010 and reads everything back. Unstored writes do not survive a reset of the hand, so a
//! reset half way leaves the previous settings too.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::{anyhow, bail, Context};
use myohand_od::{by_name, entries, EntryRef, Storage};
use serde::{Deserialize, Serialize};

use crate::access::{cli, Sdo, Value};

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

fn int(c: &mut dyn Sdo, name: &str) -> anyhow::Result<i64> {
    match c.read(&by_name(name).expect("identity entry"))? {
        Value::Int(v) => Ok(v),
        Value::Text(_) => Ok(0),
    }
}

fn firmware(c: &mut dyn Sdo) -> anyhow::Result<String> {
    match c.read(&by_name("software-version").expect("entry"))? {
        Value::Text(t) => Ok(t),
        Value::Int(v) => Ok(v.to_string()),
    }
}

/// Reads the hand's profile.
pub fn read(c: &mut dyn Sdo, comment: &str) -> anyhow::Result<Profile> {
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
    })
}

/// Writes a file atomically: a temporary file beside it, synced, then renamed over it.
pub fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("profile"),
        std::process::id()
    ));
    let mut f = std::fs::File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))?;
    Ok(())
}

pub fn export(c: &mut dyn Sdo, path: &Path, comment: &str) -> anyhow::Result<usize> {
    let p = read(c, comment)?;
    let text = format!(
        "# myohand patient profile: `myohand profile import {}` restores it\n{}",
        path.display(),
        toml::to_string_pretty(&p).context("formatting the profile")?
    );
    write_atomic(path, &text)?;
    Ok(p.values.len())
}

/// Reads and checks a profile file; every problem is listed, none is written.
pub fn load(path: &Path) -> anyhow::Result<Profile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow!("{} is not a valid profile: {e}", path.display()))
}

/// One setting to change: (entry, raw now, raw wanted) for numbers; text as raw text.
#[derive(Clone, Debug)]
pub struct Change {
    pub entry: EntryRef,
    pub old: Value,
    pub new: Value,
}

/// Validates a profile against the hand and the dictionary; returns the changes.
pub fn plan(c: &mut dyn Sdo, p: &Profile) -> anyhow::Result<Vec<Change>> {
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
        bail!("the profile cannot be imported, nothing was written:\n  {}", errors.join("\n  "));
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

fn put(c: &mut dyn Sdo, e: &EntryRef, v: &Value) -> anyhow::Result<()> {
    match v {
        Value::Int(raw) => c.write(e, *raw),
        Value::Text(t) => c.write_text(e, t),
    }
}

/// Writes the changes all or nothing, stores them and reads them back.
pub fn apply(c: &mut dyn Sdo, changes: &[Change], key: u32) -> anyhow::Result<()> {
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
            return Err(rollback(c, &done, key, err));
        }
        todo = refused;
    }
    c.download(0x1010, 3, &myohand_od::table::STORE_SIGNATURE.to_le_bytes())
        .map_err(|e| rollback(c, &done, key, anyhow!("storing: {e}")))?;
    for ch in changes {
        let back = c.read(&ch.entry)?;
        if back != ch.new {
            bail!("{} reads back {}, not {}", cli(&ch.entry), text_of(&ch.entry, &back), text_of(&ch.entry, &ch.new));
        }
    }
    Ok(())
}

fn rollback(c: &mut dyn Sdo, done: &[&Change], key: u32, cause: anyhow::Error) -> anyhow::Error {
    let _ = c.unlock(key);
    let mut failed = Vec::new();
    for ch in done.iter().rev() {
        if put(c, &ch.entry, &ch.old).is_err() {
            failed.push(cli(&ch.entry));
        }
    }
    if failed.is_empty() {
        anyhow!("{cause:#}; the import was undone: the hand has its previous settings")
    } else {
        anyhow!(
            "{cause:#}; undoing failed for {} (the hand may have been reset: unstored values are gone \
             at a reset, the stored previous settings are what it runs)",
            failed.join(", ")
        )
    }
}
