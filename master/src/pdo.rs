//! PDOs decoded into named signals with units: the hand's from `od/` (names, units and
//! resolutions of the dictionary), any other node's from its EDS (names, raw values).
//! Layouts are resolved once per node; decoding a frame is a table lookup and bit slicing.

use std::collections::HashMap;
use std::sync::Arc;

use myohand_od::DataType;

use crate::eds::Eds;

/// One mapped field of a PDO.
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    pub name: Arc<str>,
    pub unit: &'static str,
    /// Physical value = raw x scale.
    pub scale: f64,
    pub bit_offset: u16,
    pub bits: u8,
    pub signed: bool,
}

/// A PDO's layout: which node sends it and what it carries.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    pub node: u8,
    pub pdo: u8,
    pub fields: Vec<Field>,
}

/// One decoded value.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Signal {
    pub name: Arc<str>,
    pub raw: i64,
    pub value: f64,
    pub unit: &'static str,
}

/// The decoder: layouts by COB-ID.
#[derive(Clone, Debug, Default)]
pub struct PdoDecoder {
    by_cob: HashMap<u16, Layout>,
}

fn field_of(word: u32, bit_offset: u16, name: Arc<str>, unit: &'static str, scale: f64, ty: Option<DataType>) -> Field {
    Field { name, unit, scale, bit_offset, bits: (word & 0xFF) as u8, signed: ty.is_some_and(|t| t.is_signed()) }
}

impl PdoDecoder {
    pub fn new() -> PdoDecoder {
        PdoDecoder::default()
    }

    /// The hand's four TPDOs at `node`, with the dictionary's default mapping.
    pub fn add_hand(&mut self, node: u8) {
        for pdo in 0..4u16 {
            let cob = myohand_od::entry(0x1800 + pdo, 1).map(|e| e.sub.default.resolve(node));
            let count = myohand_od::entry(0x1A00 + pdo, 0).map(|e| e.sub.default.resolve(node));
            let (Ok(cob), Ok(count)) = (cob, count) else { continue };
            // A PDO off by default (TPDO3, TPDO4) is still decoded: a tool may switch it on
            // (its COB-ID's bit 31), and a frame on its identifier from the hand is it.
            if count == 0 {
                continue;
            }
            let mut fields = Vec::new();
            let mut offset = 0u16;
            for k in 1..=count as u8 {
                let Ok(m) = myohand_od::entry(0x1A00 + pdo, k) else { break };
                let word = m.sub.default.resolve(node) as u32;
                if let Ok(e) = myohand_od::entry((word >> 16) as u16, (word >> 8) as u8) {
                    let mut buf = [0u8; 64];
                    let name: Arc<str> = e.cli_name(&mut buf).into();
                    fields.push(field_of(word, offset, name, e.sub.unit.symbol(), e.sub.scale, Some(e.sub.data_type)));
                }
                offset += (word & 0xFF) as u16;
            }
            self.by_cob.insert((cob & 0x7FF) as u16, Layout { node, pdo: pdo as u8 + 1, fields });
        }
    }

    /// Another node's TPDOs from its EDS (default COB-IDs and mappings; names from the EDS,
    /// values raw).
    pub fn add_eds(&mut self, node: u8, eds: &Eds) -> usize {
        let mut added = 0;
        for pdo in 0..512u16 {
            let Some(cob) = eds.default_of(0x1800 + pdo, 1, node) else { continue };
            let count = eds.default_of(0x1A00 + pdo, 0, node).unwrap_or(0);
            if cob & 0x8000_0000 != 0 || count <= 0 {
                continue;
            }
            let mut fields = Vec::new();
            let mut offset = 0u16;
            for k in 1..=count.min(64) as u8 {
                let Some(word) = eds.default_of(0x1A00 + pdo, k, node) else { break };
                let word = word as u32;
                let target = eds.entries.get(&(((word >> 16) as u16), (word >> 8) as u8));
                let name: Arc<str> = match target {
                    Some(t) if !t.name.is_empty() => t.name.as_str().into(),
                    _ => format!("0x{:04X}:{}", word >> 16, (word >> 8) & 0xFF).into(),
                };
                fields.push(field_of(word, offset, name, "", 1.0, target.and_then(|t| t.data_type)));
                offset += (word & 0xFF) as u16;
            }
            self.by_cob.insert((cob & 0x7FF) as u16, Layout { node, pdo: pdo as u8 + 1, fields });
            added += 1;
        }
        added
    }

    pub fn layout(&self, cob: u16) -> Option<&Layout> {
        self.by_cob.get(&cob)
    }

    /// Decodes a frame if it is a known PDO; fields beyond the frame's length are left out
    /// (a short PDO is reported as such by its sender's EMCY, not guessed at here).
    pub fn decode(&self, cob: u16, data: &[u8]) -> Option<(&Layout, Vec<Signal>)> {
        let layout = self.by_cob.get(&cob)?;
        let bits_in = data.len() as u16 * 8;
        let mut word = [0u8; 8];
        word[..data.len()].copy_from_slice(data);
        let all = u64::from_le_bytes(word);
        let signals = layout
            .fields
            .iter()
            .filter(|f| f.bits > 0 && f.bits <= 64 && f.bit_offset + f.bits as u16 <= bits_in)
            .map(|f| {
                let mut raw = (all >> f.bit_offset) & (u64::MAX >> (64 - f.bits as u32));
                if f.signed && f.bits < 64 && raw >> (f.bits - 1) & 1 == 1 {
                    raw |= u64::MAX << f.bits;
                }
                let raw = raw as i64;
                Signal { name: f.name.clone(), raw, value: raw as f64 * f.scale, unit: f.unit }
            })
            .collect();
        Some((layout, signals))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hands_tpdo1_decodes_by_the_dictionary() {
        let mut d = PdoDecoder::new();
        d.add_hand(16);
        let l = d.layout(0x190).expect("TPDO1 at 0x180 + 16");
        assert_eq!(l.fields.len(), 5);
        // Bytes as the hand packs them: 8 + 8 + 16 + 16 + 16 bits.
        let (_, s) = d.decode(0x190, &[2, 1, 0x10, 0x27, 0xC2, 0x01, 0, 0]).unwrap();
        let names: Vec<&str> = s.iter().map(|s| &*s.name).collect();
        assert_eq!(names.len(), 5, "{names:?}");
        assert!(names.iter().all(|n| n.starts_with("status.")), "{names:?}");
        assert_eq!(s[2].raw, 10000);
        assert_eq!(s[3].raw, 450);
    }

    #[test]
    fn an_eds_node_decodes_raw_with_names_and_signs() {
        let eds = crate::eds::Eds::parse(
            "[1800sub1]\nDefaultValue=$NODEID+0x180\n[1A00sub0]\nDefaultValue=2\n[1A00sub1]\nDefaultValue=0x60640020\n[1A00sub2]\nDefaultValue=0x60410010\n[6064]\nParameterName=Position actual value\nDataType=0x0004\n",
        )
        .unwrap();
        let mut d = PdoDecoder::new();
        assert_eq!(d.add_eds(0x20, &eds), 1);
        let (l, s) = d.decode(0x1A0, &[0xFE, 0xFF, 0xFF, 0xFF, 0x37, 0x06]).unwrap();
        assert_eq!(l.node, 0x20);
        assert_eq!((&*s[0].name, s[0].raw), ("Position actual value", -2));
        assert_eq!((&*s[1].name, s[1].raw), ("0x6041:0", 0x0637));
        // A short frame: only what fits.
        assert_eq!(d.decode(0x1A0, &[1, 0, 0, 0]).unwrap().1.len(), 1);
        assert!(d.decode(0x1A1, &[]).is_none());
    }
}
