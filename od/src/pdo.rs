//! The hand's grip command as a typed value: RPDO1 (CiA 301's pre-defined connection set,
//! 0x200 + node) in the order and widths its default mapping (0x1600, [`crate::table`])
//! declares. The tools, the scenarios and the tests build the frame here, never by byte
//! offset. The firmware itself reads RPDOs through their mapping, whatever a master has
//! mapped; this codec is the default mapping's.

/// RPDO1's COB-ID for `node` (the pre-defined connection set).
pub const fn rpdo1_cob_id(node: u8) -> u16 {
    0x200 + node as u16
}

/// 0x2000 "Grip command": what RPDO1 carries by default.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GripCommand {
    /// 0x2000:1 ([`crate::table::command`]'s codes).
    pub code: u8,
    /// 0x2000:2, per mille of the tuned maximum speed.
    pub speed_permille: u16,
    /// 0x2000:3, 0.1 mm.
    pub aperture_dmm: u16,
    /// 0x2000:4, 0.1 N.
    pub force_dn: u16,
}

impl GripCommand {
    /// The frame's data length: 8 + 16 + 16 + 16 bits.
    pub const LEN: usize = 7;

    /// A command at full speed with no aperture or force target.
    pub const fn new(code: u8) -> GripCommand {
        GripCommand { code, speed_permille: 1000, aperture_dmm: 0, force_dn: 0 }
    }

    pub fn encode(&self) -> [u8; Self::LEN] {
        let [s0, s1] = self.speed_permille.to_le_bytes();
        let [a0, a1] = self.aperture_dmm.to_le_bytes();
        let [f0, f1] = self.force_dn.to_le_bytes();
        [self.code, s0, s1, a0, a1, f0, f1]
    }

    /// The command in an RPDO1's data; `None` unless it is exactly [`Self::LEN`] bytes (the
    /// length the mapping gives, as the node checks it).
    pub fn decode(data: &[u8]) -> Option<GripCommand> {
        let d: &[u8; Self::LEN] = data.try_into().ok()?;
        let u16_at = |i: usize| u16::from_le_bytes([d[i], d[i + 1]]);
        Some(GripCommand { code: d[0], speed_permille: u16_at(1), aperture_dmm: u16_at(3), force_dn: u16_at(5) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The codec agrees with the mapping declared in the table: each field at the bit offset
    /// and width 0x1600's entries give, for the sub they name.
    #[test]
    fn the_codec_is_rpdo1s_default_mapping() {
        let c = GripCommand { code: 0x11, speed_permille: 0x2233, aperture_dmm: 0x4455, force_dn: 0x6677 };
        let field = |sub: u8| -> u64 {
            match sub {
                1 => c.code as u64,
                2 => c.speed_permille as u64,
                3 => c.aperture_dmm as u64,
                4 => c.force_dn as u64,
                _ => panic!("0x2000:{sub} is not a command field"),
            }
        };
        let bits = u64::from_le_bytes({
            let mut b = [0u8; 8];
            b[..GripCommand::LEN].copy_from_slice(&c.encode());
            b
        });
        let mut offset = 0;
        for m in crate::table::RPDO1_MAP.iter().take_while(|&&m| m != 0) {
            let (index, sub, width) = ((m >> 16) as u16, (m >> 8) as u8, m & 0xFF);
            assert_eq!(index, 0x2000);
            assert_eq!(crate::entry(index, sub).unwrap().sub.data_type.size_bits() as u32, width);
            assert_eq!((bits >> offset) & ((1 << width) - 1), field(sub), "0x2000:{sub} at bit {offset}");
            offset += width;
        }
        assert_eq!(offset as usize, 8 * GripCommand::LEN);
    }

    proptest::proptest! {
        #[test]
        fn decode_inverts_encode_and_refuses_other_lengths(
            code: u8, speed_permille: u16, aperture_dmm: u16, force_dn: u16, len in 0usize..9,
        ) {
            let c = GripCommand { code, speed_permille, aperture_dmm, force_dn };
            proptest::prop_assert_eq!(GripCommand::decode(&c.encode()), Some(c));
            let mut data = [0u8; 8];
            data[..GripCommand::LEN].copy_from_slice(&c.encode());
            let d = GripCommand::decode(&data[..len]);
            proptest::prop_assert_eq!(d.is_some(), len == GripCommand::LEN);
        }
    }
}
