//! `od/OBJECTS.md`: the dictionary as a reference table for people, generated.

use std::fmt::Write;

use crate::entry::DefaultValue;
use crate::types::{Access, Storage};
use crate::{entries, OBJECTS};

/// The Markdown reference of every object and entry.
pub fn generate() -> String {
    let mut w = String::new();
    let _ = writeln!(w, "# myohand object dictionary\n");
    let _ = writeln!(
        w,
        "Generated from `od/src/table.rs` by `myohand objects`; do not edit. \
         Values are integers in the scale shown (`45 N` is written 450 to a 0.1 N entry); \
         the CLI converts units. Stored: `comm`/`app` = saved by 0x1010 sub 2/3, \
         `persistent` = kept by the hand itself, `calibration` = the unit's own, saved by 0x1010 \
         sub 4 and never in a profile. Lock: the key 0x2F00:1 needs first, the prosthetist's \
         or the manufacturer's.\n"
    );
    for o in OBJECTS {
        let _ = writeln!(w, "## 0x{:04X} {} (`{}`)\n", o.index, o.name, o.cli);
        let _ = writeln!(w, "| sub | CLI name | name | type | access | unit (scale) | min | max | default | PDO | stored | lock | description |");
        let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for e in entries().filter(|e| e.object.index == o.index) {
            let s = e.sub;
            let mut buf = [0u8; 64];
            let unit = if s.unit.symbol().is_empty() {
                String::new()
            } else if s.scale == 1.0 {
                s.unit.symbol().to_string()
            } else {
                format!("{} {}", s.scale, s.unit.symbol())
            };
            let default = match s.default {
                DefaultValue::Int(v) => v.to_string(),
                DefaultValue::NodeIdPlus(v) => format!("node id + 0x{v:X}"),
                DefaultValue::Text(t) => format!("\"{t}\""),
            };
            let _ = writeln!(
                w,
                "| {} | `{}` | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                s.sub,
                e.cli_name(&mut buf),
                s.name,
                s.data_type.short_name(),
                match s.access {
                    Access::Const => "const",
                    Access::ReadOnly => "ro",
                    Access::WriteOnly => "wo",
                    Access::ReadWrite => "rw",
                },
                unit,
                s.min.map(|v| v.to_string()).unwrap_or_default(),
                s.max.map(|v| v.to_string()).unwrap_or_default(),
                default,
                if s.pdo_mappable { "yes" } else { "" },
                match s.storage {
                    Storage::Volatile => "",
                    Storage::Communication => "comm",
                    Storage::Application => "app",
                    Storage::Persistent => "persistent",
                    Storage::Calibration => "calibration",
                },
                s.lock.role(),
                s.description.replace('|', "/"),
            );
        }
        w.push('\n');
    }
    w
}
