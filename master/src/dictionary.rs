//! The dictionary's entries as tools show them: rows with names, units, limits and defaults
//! in the entry's unit, for people and JSON (`myohand dictionary --json`, `params --json`,
//! the gateway's `/api/dictionary` and settings).

use myohand_od::{DefaultValue, EntryRef};
use serde::Serialize;

/// One entry as printed by `dictionary --json` and `params --json`.
#[derive(Debug, Serialize)]
pub struct Row {
    /// CLI name, e.g. `grip.max-force.opposed`.
    pub name: String,
    pub index: u16,
    pub subindex: u8,
    /// EDS parameter name.
    pub parameter_name: &'static str,
    /// Current value in `unit` (the default when read from the declaration).
    pub value: serde_json::Value,
    pub unit: &'static str,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub default: serde_json::Value,
    #[serde(rename = "type")]
    pub data_type: &'static str,
    pub access: &'static str,
    pub pdo: bool,
    pub stored: bool,
    pub needs_unlock: bool,
    /// Whose key a write needs: "", "prosthetist" or "manufacturer".
    pub lock: &'static str,
    pub description: &'static str,
    /// Raw integers as on the bus (scale applied by the fields above).
    pub value_raw: serde_json::Value,
    pub default_raw: serde_json::Value,
    pub min_raw: Option<i64>,
    pub max_raw: Option<i64>,
}

/// The declared default of an entry for a node id, as raw JSON (number or text).
pub fn default_raw(e: &EntryRef, node_id: u8) -> serde_json::Value {
    match e.sub.default {
        DefaultValue::Text(t) => t.into(),
        d => d.resolve(node_id).into(),
    }
}

/// Converts a raw JSON value to the entry's unit (numbers are scaled; text stays).
pub fn physical(e: &EntryRef, raw: &serde_json::Value) -> serde_json::Value {
    match raw.as_i64() {
        Some(v) if e.sub.scale != 1.0 => {
            let d = e.sub.decimals() as i32;
            let x = e.sub.to_physical(v);
            let p = 10f64.powi(d);
            ((x * p).round() / p).into()
        }
        _ => raw.clone(),
    }
}

/// Builds a row; `value_raw` is the value read from a hand, or the default.
pub fn row(e: &EntryRef, value_raw: serde_json::Value, node_id: u8) -> Row {
    let mut buf = [0u8; 64];
    let d = default_raw(e, node_id);
    Row {
        name: e.cli_name(&mut buf).to_string(),
        index: e.index(),
        subindex: e.subindex(),
        parameter_name: e.sub.name,
        value: physical(e, &value_raw),
        unit: e.sub.unit.symbol(),
        min: e.sub.min.map(|m| e.sub.to_physical(m)),
        max: e.sub.max.map(|m| e.sub.to_physical(m)),
        default: physical(e, &d),
        data_type: e.sub.data_type.short_name(),
        access: e.sub.access.eds(),
        pdo: e.sub.pdo_mappable,
        stored: e.sub.storage != myohand_od::Storage::Volatile,
        needs_unlock: e.sub.needs_unlock(),
        lock: e.sub.lock.role(),
        description: e.sub.description,
        value_raw,
        default_raw: d,
        min_raw: e.sub.min,
        max_raw: e.sub.max,
    }
}
