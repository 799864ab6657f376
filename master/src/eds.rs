//! Reading an EDS (CiA 306) for what the gateway needs of a node it did not build: object
//! names and types, and the default TPDO layout, so its PDOs decode into named signals; and
//! a DCF (an EDS with the configured `ParameterValue`s), which `profile` reads as a profile.
//! Strict: a malformed line or value is an error naming the line.

use std::collections::BTreeMap;

use myohand_od::DataType;

/// One object entry of the file (`[1A00sub1]` or a VAR `[6000]`).
#[derive(Clone, Debug, PartialEq)]
pub struct EdsEntry {
    pub name: String,
    pub data_type: Option<DataType>,
    /// The default value as written (`$NODEID+0x180`, `0x20000108`, `12`).
    pub default: Option<String>,
    /// The configured value of a DCF, as written (and the line it is on).
    pub value: Option<(String, usize)>,
}

/// A parsed EDS.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Eds {
    /// Keyed by (index, sub); a VAR object is sub 0.
    pub entries: BTreeMap<(u16, u8), EdsEntry>,
    pub product_name: String,
    /// The `[Comments]` lines.
    pub comments: Vec<String>,
}

/// Why a file is not an EDS we can use.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("EDS line {line}: {why}")]
pub struct EdsError {
    pub line: usize,
    pub why: String,
}

/// A section name's object key: `[2100sub3]` -> (0x2100, 3), `[1017]` -> (0x1017, 0).
pub fn section_key(name: &str) -> Option<(u16, u8)> {
    let n = name.to_ascii_lowercase();
    let (idx, sub) = match n.split_once("sub") {
        Some((i, s)) => (i.to_string(), u8::from_str_radix(s, 16).ok()?),
        None => (n.clone(), 0),
    };
    if idx.len() != 4 {
        return None;
    }
    Some((u16::from_str_radix(&idx, 16).ok()?, sub))
}

/// Parses an EDS value: decimal, `0x` hex, `0` octal (CiA 306), or `$NODEID+...` resolved
/// for `node`.
pub fn resolve(value: &str, node: u8) -> Option<i64> {
    let v = value.trim().replace(' ', "");
    let (base, rest) = match v.to_ascii_uppercase().strip_prefix("$NODEID") {
        Some(r) => (node as i64, r.trim_start_matches('+').to_string()),
        None => (0, v.clone()),
    };
    if rest.is_empty() {
        return Some(base);
    }
    let (sign, digits) = match rest.strip_prefix('-') {
        Some(d) => (-1, d),
        None => (1, rest.as_str()),
    };
    let n = match digits.strip_prefix("0X").or_else(|| digits.strip_prefix("0x")) {
        Some(h) => i64::from_str_radix(h, 16).ok()?,
        None if digits.len() > 1 && digits.starts_with('0') => i64::from_str_radix(&digits[1..], 8).ok()?,
        None => digits.parse::<i64>().ok()?,
    } * sign;
    base.checked_add(n)
}

impl Eds {
    pub fn parse(text: &str) -> Result<Eds, EdsError> {
        let mut eds = Eds::default();
        let mut current: Option<(u16, u8)> = None;
        let mut in_device_info = false;
        let mut in_comments = false;
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            let err = |why: &str| EdsError { line: i + 1, why: why.to_string() };
            if line.is_empty() || line.starts_with(';') {
                continue;
            }
            if let Some(name) = line.strip_prefix('[') {
                let name = name.strip_suffix(']').ok_or_else(|| err("a section name is not closed by `]`"))?;
                in_device_info = name.eq_ignore_ascii_case("DeviceInfo");
                in_comments = name.eq_ignore_ascii_case("Comments");
                current = section_key(name);
                if let Some(k) = current {
                    eds.entries
                        .insert(k, EdsEntry { name: String::new(), data_type: None, default: None, value: None });
                }
                continue;
            }
            let (key, value) =
                line.split_once('=').ok_or_else(|| err("a line is neither `[section]` nor `key=value`"))?;
            let (key, value) = (key.trim(), value.trim());
            if in_device_info && key.eq_ignore_ascii_case("ProductName") {
                eds.product_name = value.to_string();
            }
            // (By `get`: a key whose 4th byte is inside a character is no `LineN`, not a panic;
            // found by fuzz/profiles.)
            let numbered_line = key.len() > 4
                && key.get(..4).is_some_and(|p| p.eq_ignore_ascii_case("line"))
                && key.bytes().skip(4).all(|b| b.is_ascii_digit());
            if in_comments && numbered_line {
                eds.comments.push(value.to_string());
            }
            let Some(k) = current else { continue };
            let e = eds.entries.get_mut(&k).expect("inserted with its section");
            let twice =
                |set: bool| if set { Err(err(&format!("`{key}` is given twice in the section"))) } else { Ok(()) };
            match key.to_ascii_lowercase().as_str() {
                "parametername" => e.name = value.to_string(),
                "datatype" => {
                    let code = resolve(value, 0).ok_or_else(|| err("DataType is not a number"))?;
                    e.data_type = DataType::from_code(code as u16);
                }
                "defaultvalue" => {
                    twice(e.default.is_some())?;
                    e.default = Some(value.to_string());
                }
                "parametervalue" => {
                    twice(e.value.is_some())?;
                    e.value = Some((value.to_string(), i + 1));
                }
                _ => {}
            }
        }
        if eds.entries.is_empty() {
            return Err(EdsError { line: 0, why: "no object sections: not an EDS".into() });
        }
        Ok(eds)
    }

    /// An entry's default value resolved for `node`.
    pub fn default_of(&self, index: u16, sub: u8, node: u8) -> Option<i64> {
        self.entries.get(&(index, sub))?.default.as_deref().and_then(|v| resolve(v, node))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WRIST: &str = "[DeviceInfo]\nProductName=Wrist rotator\n\n[1800sub1]\nParameterName=COB-ID\nDataType=0x0007\nDefaultValue=$NODEID+0x180\n\n[1A00sub0]\nParameterName=Count\nDataType=0x0005\nDefaultValue=2\n[1A00sub1]\nParameterName=Map 1\nDataType=0x0007\nDefaultValue=0x60640020\n[1A00sub2]\nParameterName=Map 2\nDataType=0x0007\nDefaultValue=0x60410010\n[6064]\nParameterName=Position actual value\nDataType=0x0004\n[6041]\nParameterName=Statusword\nDataType=0x0006\n";

    #[test]
    fn an_eds_gives_names_types_and_defaults() {
        let eds = Eds::parse(WRIST).unwrap();
        assert_eq!(eds.product_name, "Wrist rotator");
        assert_eq!(eds.default_of(0x1800, 1, 0x20), Some(0x1A0));
        assert_eq!(eds.default_of(0x1A00, 1, 0x20), Some(0x6064_0020));
        assert_eq!(eds.entries[&(0x6064, 0)].name, "Position actual value");
        assert_eq!(eds.entries[&(0x6064, 0)].data_type, Some(DataType::Integer32));
    }

    #[test]
    fn the_hands_own_eds_parses() {
        let eds = Eds::parse(&myohand_od::eds::generate()).unwrap();
        assert_eq!(eds.entries.len(), myohand_od::entries().count());
    }

    #[test]
    fn values_are_decimal_hex_octal_or_relative_to_the_node_id() {
        assert_eq!(resolve("12", 0), Some(12));
        assert_eq!(resolve("-12", 0), Some(-12));
        assert_eq!(resolve("0x1F", 0), Some(31));
        assert_eq!(resolve("017", 0), Some(15));
        assert_eq!(resolve("0", 0), Some(0));
        assert_eq!(resolve("$NODEID+0x180", 5), Some(0x185));
        assert_eq!(resolve("08", 0), None);
        assert_eq!(resolve("1x", 0), None);
    }

    #[test]
    fn malformed_files_name_the_line() {
        assert_eq!(Eds::parse("[1000\nx=1").unwrap_err().line, 1);
        assert_eq!(Eds::parse("[1000]\nnonsense").unwrap_err().line, 2);
        assert_eq!(Eds::parse("[1000]\nDataType=zz").unwrap_err().line, 2);
        assert_eq!(Eds::parse("[1000]\nParameterValue=1\nParameterValue=2").unwrap_err().line, 3);
        assert!(Eds::parse("").is_err());
    }

    /// What fuzz/profiles found: a key whose 4th byte falls inside a character (it panicked
    /// slicing it), and a value past i64 once the node id is added (it overflowed).
    #[test]
    fn hostile_keys_and_values_are_errors_not_panics() {
        let eds = Eds::parse("[Comments]\n\0\0\0\u{738}=1\n[1000]\nDefaultValue=$NODEID+0x7FFFFFFFFFFFFFFF").unwrap();
        assert!(eds.comments.is_empty());
        assert_eq!(eds.default_of(0x1000, 0, 16), None);
        assert_eq!(resolve("$NODEID+9223372036854775807", 1), None);
        assert_eq!(resolve("$NODEID+9223372036854775806", 1), Some(i64::MAX));
    }
}
