//! The dictionary as the CLI shows it: rows with names, units and limits, for people and JSON.

use myohand_od::{entries, DefaultValue, EntryRef};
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
        needs_unlock: e.sub.needs_unlock,
        description: e.sub.description,
        value_raw,
        default_raw: d,
        min_raw: e.sub.min,
        max_raw: e.sub.max,
    }
}

/// Entries whose CLI name starts with `group` (all when `None`).
pub fn select(group: Option<&str>) -> anyhow::Result<Vec<EntryRef>> {
    let all: Vec<EntryRef> = entries().collect();
    let Some(g) = group else { return Ok(all) };
    let picked: Vec<EntryRef> = all
        .into_iter()
        .filter(|e| {
            let mut buf = [0u8; 64];
            let n = e.cli_name(&mut buf);
            n == g || n.starts_with(&format!("{g}."))
        })
        .collect();
    if picked.is_empty() {
        let hint = myohand_od::suggest(g)
            .map(|e| {
                let mut buf = [0u8; 64];
                format!(" (did you mean `{}`?)", e.cli_name(&mut buf))
            })
            .unwrap_or_default();
        anyhow::bail!("no entry or group named `{g}`{hint}; `myohand dictionary` lists them all");
    }
    Ok(picked)
}

/// Aligned text table of rows for people.
pub fn table(rows: &[Row]) -> String {
    table_with(rows, false)
}

/// Whether to colour: a terminal, and `NO_COLOR` unset (no-color.org).
pub fn colour_wanted() -> bool {
    std::io::IsTerminal::is_terminal(&std::io::stdout()) && std::env::var_os("NO_COLOR").is_none()
}

/// The table; with `colour`, the header bold and the values that differ from their default
/// in yellow (what was tuned for this patient stands out).
pub fn table_with(rows: &[Row], colour: bool) -> String {
    let fmt = |v: &serde_json::Value| match v {
        serde_json::Value::String(s) => format!("\"{s}\""),
        serde_json::Value::Null => String::new(),
        other => other.to_string(),
    };
    let cells: Vec<[String; 6]> = rows
        .iter()
        .map(|r| {
            let limits = match (r.min, r.max) {
                (Some(a), Some(b)) => format!("{a}..{b}"),
                _ => String::new(),
            };
            [
                r.name.clone(),
                format!("0x{:04X}:{}", r.index, r.subindex),
                format!("{} {}", fmt(&r.value), r.unit).trim().to_string(),
                fmt(&r.default),
                limits,
                format!("{}{}", r.access, if r.needs_unlock { " lock" } else { "" }),
            ]
        })
        .collect();
    let head = ["NAME", "ADDRESS", "VALUE", "DEFAULT", "LIMITS", "ACCESS"];
    let mut width = head.map(str::len);
    for c in &cells {
        for (w, s) in width.iter_mut().zip(c) {
            *w = (*w).max(s.chars().count());
        }
    }
    let mut out = String::new();
    let line = |out: &mut String, c: [&str; 6], style: [Option<&str>; 6]| {
        for (i, s) in c.iter().enumerate() {
            match style[i].filter(|_| colour) {
                Some(code) => out.push_str(&format!("\x1b[{code}m{s}\x1b[0m")),
                None => out.push_str(s),
            }
            if i < 5 {
                out.push_str(&" ".repeat(width[i] - s.chars().count() + 2));
            }
        }
        out.push('\n');
    };
    line(&mut out, head, [Some("1"); 6]);
    for (r, c) in rows.iter().zip(&cells) {
        let changed = !r.default.is_null() && r.value != r.default && r.access != "ro" && r.access != "const";
        let value_style = if changed { Some("33") } else { None };
        line(&mut out, [&c[0], &c[1], &c[2], &c[3], &c[4], &c[5]], [None, None, value_style, None, None, None]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_colour_the_header_is_bold_and_tuned_values_stand_out() {
        let rows = || {
            [
                row(&myohand_od::by_name("grip.timeout").unwrap(), 250.into(), 16),
                row(&myohand_od::by_name("grip.accel").unwrap(), 35.into(), 16),
            ]
        };
        let t = table_with(&rows(), true);
        assert!(t.starts_with("\x1b[1mNAME\x1b[0m"));
        assert!(t.contains("\x1b[33m250 ms\x1b[0m"), "{t}");
        assert!(!t.contains("\x1b[33m35"), "an untouched value is plain: {t}");
        // Without colour, no escape at all; the same columns.
        let plain = table_with(&rows(), false);
        assert!(!plain.contains('\x1b'));
        let strip = |s: &str| s.replace("\x1b[1m", "").replace("\x1b[33m", "").replace("\x1b[0m", "");
        assert_eq!(strip(&t), plain);
    }
}
