//! The dictionary as the CLI shows it: rows with names, units and limits, for people and JSON.

use myohand_od::{entries, EntryRef};

pub use myohand_master::dictionary::{default_raw, row, Row};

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
                match r.lock {
                    "manufacturer" => format!("{} calibration", r.access),
                    "" => r.access.to_string(),
                    _ => format!("{} lock", r.access),
                },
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
