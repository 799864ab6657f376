//! The CiA 306 electronic data sheet, generated from the declaration.
//!
//! `od/myohand.eds` is this function's output, checked in; a test fails when they differ.

use std::fmt::Write;

use crate::entry::{DefaultValue, Object, Sub};
use crate::table::{PRODUCT_CODE, REVISION, VENDOR_ID};
use crate::types::{DataType, ObjectKind};
use crate::OBJECTS;

/// The date written into the file: fixed, so the generated file is reproducible.
const FILE_DATE: &str = "12-13-2026";

/// The EDS text of the whole dictionary.
pub fn generate() -> String {
    let mut out = String::new();
    let w = &mut out;
    section(w, "FileInfo");
    kv(w, "FileName", "myohand.eds");
    kv(w, "FileVersion", "1");
    kv(w, "FileRevision", "0");
    kv(w, "EDSVersion", "4.0");
    kv(w, "Description", "myohand: one-motor myoelectric hand with passive thumb retropulsion (CiA 301 node)");
    kv(w, "CreationTime", "12:00PM");
    kv(w, "CreationDate", FILE_DATE);
    kv(w, "CreatedBy", "myohand-od");
    kv(w, "ModificationTime", "12:00PM");
    kv(w, "ModificationDate", FILE_DATE);
    kv(w, "ModifiedBy", "myohand-od");

    section(w, "DeviceInfo");
    kv(w, "VendorName", "myohand project (ORTHOPUS 01-myohand mechanics)");
    kv(w, "VendorNumber", &format!("0x{VENDOR_ID:08X}"));
    kv(w, "ProductName", "myohand");
    kv(w, "ProductNumber", &format!("0x{PRODUCT_CODE:08X}"));
    kv(w, "RevisionNumber", &format!("0x{REVISION:08X}"));
    kv(w, "OrderCode", "myohand-v1.2");
    for rate in [10, 20, 50, 125, 250, 500, 800, 1000] {
        kv(w, &format!("BaudRate_{rate}"), "1");
    }
    kv(w, "SimpleBootUpMaster", "0");
    kv(w, "SimpleBootUpSlave", "1");
    kv(w, "Granularity", "8");
    kv(w, "DynamicChannelsSupported", "0");
    kv(w, "CompactPDO", "0");
    kv(w, "GroupMessaging", "0");
    kv(w, "NrOfRXPDO", "4");
    kv(w, "NrOfTXPDO", "4");
    kv(w, "LSS_Supported", "1");

    section(w, "DummyUsage");
    for d in 1..=7 {
        kv(w, &format!("Dummy{d:04X}"), "0");
    }

    section(w, "Comments");
    kv(w, "Lines", "2");
    kv(w, "Line1", "Generated from od/src/table.rs; do not edit by hand.");
    kv(w, "Line2", "Scales: forces 0.1 N, apertures 0.1 mm, angles 0.01 deg, speeds per mille.");

    let mandatory = [0x1000u16, 0x1001, 0x1018];
    let lists: [(&str, Vec<u16>); 3] = [
        ("MandatoryObjects", OBJECTS.iter().map(|o| o.index).filter(|i| mandatory.contains(i)).collect()),
        (
            "OptionalObjects",
            OBJECTS
                .iter()
                .map(|o| o.index)
                .filter(|i| !mandatory.contains(i) && (*i < 0x2000 || *i >= 0x6000))
                .collect(),
        ),
        ("ManufacturerObjects", OBJECTS.iter().map(|o| o.index).filter(|i| (0x2000..0x6000).contains(i)).collect()),
    ];
    for (name, list) in lists {
        section(w, name);
        kv(w, "SupportedObjects", &list.len().to_string());
        for (n, i) in list.iter().enumerate() {
            kv(w, &(n + 1).to_string(), &format!("0x{i:04X}"));
        }
        for i in list {
            let o = OBJECTS.iter().find(|o| o.index == i).expect("listed object exists");
            object(w, o);
        }
    }
    out
}

fn section(w: &mut String, name: &str) {
    if !w.is_empty() {
        w.push('\n');
    }
    let _ = writeln!(w, "[{name}]");
}

fn kv(w: &mut String, k: &str, v: &str) {
    let _ = writeln!(w, "{k}={v}");
}

fn object(w: &mut String, o: &Object) {
    if o.kind == ObjectKind::Var {
        section(w, &format!("{:04X}", o.index));
        var_body(w, o.subs[0].name, &o.subs[0]);
        return;
    }
    section(w, &format!("{:04X}", o.index));
    kv(w, "ParameterName", o.name);
    kv(w, "ObjectType", &format!("0x{:X}", o.kind.code()));
    kv(w, "SubNumber", &format!("0x{:X}", o.subs.len()));
    for s in o.subs {
        section(w, &format!("{:04X}sub{:X}", o.index, s.sub));
        var_body(w, s.name, s);
    }
}

fn var_body(w: &mut String, name: &str, s: &Sub) {
    if s.needs_unlock() {
        // CiA 306 has no key for it: a comment line, which every INI reader skips.
        let _ = writeln!(w, "; Locked: write the {}'s key to 0x2F00:1 first (else abort 0x08000020)", s.lock.role());
    }
    kv(w, "ParameterName", name);
    kv(w, "ObjectType", "0x7");
    kv(w, "DataType", &format!("0x{:04X}", s.data_type.code()));
    kv(w, "AccessType", s.access.eds());
    kv(w, "DefaultValue", &default_text(s));
    if let Some(min) = s.min {
        kv(w, "LowLimit", &number(s.data_type, min));
    }
    if let Some(max) = s.max {
        kv(w, "HighLimit", &number(s.data_type, max));
    }
    kv(w, "PDOMapping", if s.pdo_mappable { "1" } else { "0" });
}

fn number(t: DataType, v: i64) -> String {
    if t == DataType::Unsigned32 && v >= 0x1000 {
        format!("0x{v:08X}")
    } else {
        v.to_string()
    }
}

fn default_text(s: &Sub) -> String {
    match s.default {
        DefaultValue::Int(v) => number(s.data_type, v),
        DefaultValue::NodeIdPlus(v) => format!("$NODEID+0x{v:X}"),
        DefaultValue::Text(t) => t.to_string(),
    }
}
