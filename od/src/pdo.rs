//! The hand's process data as typed values: the default mappings of RPDO1 (the grip
//! command) and TPDO1-3 (the status), in the order and widths the mapping records
//! ([`crate::table`], 0x1600 and 0x1A00-0x1A02) declare, on the pre-defined connection
//! set's identifiers. The tools, the scenarios and the tests build and read these frames
//! here, never by byte offset. The firmware itself packs and reads PDOs through their
//! mapping, whatever a master has mapped; these codecs are the default mappings'. A test
//! holds each against its mapping record.

/// RPDO1's COB-ID for `node` (the pre-defined connection set).
pub const fn rpdo1_cob_id(node: u8) -> u16 {
    0x200 + node as u16
}

/// TPDO `n`'s (1-4) COB-ID for `node` (the pre-defined connection set).
pub const fn tpdo_cob_id(n: u8, node: u8) -> u16 {
    0x180 + 0x100 * (n as u16 - 1) + node as u16
}

/// A fixed-layout PDO codec: the fields in mapping order, each the raw value of one entry
/// (little-endian, the entry's width). `encode` gives the frame's data; `decode` takes
/// exactly [`LEN`](GripCommand::LEN) bytes, the length the mapping gives, as the node checks it.
macro_rules! pdo_codec {
    (
        $(#[$doc:meta])*
        $name:ident, map $map:ident {
            $( $(#[$fdoc:meta])* $field:ident : $ty:ty = $index:literal : $sub:literal ),+ $(,)?
        }
    ) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
        pub struct $name {
            $( $(#[$fdoc])* pub $field: $ty, )+
        }

        impl $name {
            /// The frame's data length.
            pub const LEN: usize = 0 $( + core::mem::size_of::<$ty>() )+;

            pub fn encode(&self) -> [u8; Self::LEN] {
                let mut out = [0u8; Self::LEN];
                let mut at = 0;
                $(
                    let b = self.$field.to_le_bytes();
                    out[at..at + b.len()].copy_from_slice(&b);
                    at += b.len();
                )+
                debug_assert_eq!(at, Self::LEN);
                out
            }

            /// The value in a frame's data; `None` unless it is exactly [`Self::LEN`] bytes.
            pub fn decode(data: &[u8]) -> Option<$name> {
                if data.len() != Self::LEN {
                    return None;
                }
                let mut at = 0;
                $(
                    let $field = {
                        const N: usize = core::mem::size_of::<$ty>();
                        let mut b = [0u8; N];
                        b.copy_from_slice(&data[at..at + N]);
                        at += N;
                        <$ty>::from_le_bytes(b)
                    };
                )+
                let _ = at;
                Some($name { $( $field, )+ })
            }
        }

        #[cfg(test)]
        impl crate::pdo::Mapped for $name {
            const MAP: [u32; 8] = crate::table::$map;
            fn fields(&self) -> std::vec::Vec<(u16, u8, u64)> {
                std::vec![ $( ($index, $sub, self.$field as u64 & (u64::MAX >> (64 - 8 * core::mem::size_of::<$ty>()))), )+ ]
            }
            fn bytes(&self) -> std::vec::Vec<u8> {
                self.encode().to_vec()
            }
        }
    };
}

pdo_codec! {
    /// 0x2000 "Grip command": what RPDO1 carries by default.
    GripCommand, map RPDO1_MAP {
        /// 0x2000:1 ([`crate::table::command`]'s codes).
        code: u8 = 0x2000:1,
        /// 0x2000:2, per mille of the tuned maximum speed.
        speed_permille: u16 = 0x2000:2,
        /// 0x2000:3, 0.1 mm.
        aperture_dmm: u16 = 0x2000:3,
        /// 0x2000:4, 0.1 N.
        force_dn: u16 = 0x2000:4,
    }
}

impl GripCommand {
    /// A command at full speed with no aperture or force target.
    pub const fn new(code: u8) -> GripCommand {
        GripCommand { code, speed_permille: 1000, aperture_dmm: 0, force_dn: 0 }
    }
}

pdo_codec! {
    /// TPDO1 by default: the hand's motion status (0x2001).
    HandStatus, map TPDO1_MAP {
        /// 0x2001:1 ([`crate::table::state`]'s codes).
        state: u8 = 0x2001:1,
        /// 0x2001:2 ([`crate::table::grip_mode`]'s codes).
        grip_mode: u8 = 0x2001:2,
        /// 0x2001:3, 0.1 mm.
        aperture_dmm: u16 = 0x2001:3,
        /// 0x2001:4, 0.1 N.
        force_dn: u16 = 0x2001:4,
        /// 0x2001:7, mA.
        current_ma: i16 = 0x2001:7,
    }
}

pdo_codec! {
    /// TPDO2 by default: faults, battery and finger position (0x2001).
    HandHealth, map TPDO2_MAP {
        /// 0x2001:9 ([`crate::table::fault`]'s bits).
        faults: u32 = 0x2001:9,
        /// 0x2001:8, mV.
        battery_mv: u16 = 0x2001:8,
        /// 0x2001:5, 0.01 degree.
        finger_cdeg: i16 = 0x2001:5,
    }
}

pdo_codec! {
    /// TPDO3 by default: the thumb and the motor's temperatures (0x2001), and the error
    /// register (0x1001).
    HandThermal, map TPDO3_MAP {
        /// 0x2001:6, 0.01 degree.
        thumb_cdeg: i16 = 0x2001:6,
        /// 0x2001:10, 0.1 degree Celsius.
        rotor_ddeg_c: i16 = 0x2001:10,
        /// 0x2001:11, 0.1 degree Celsius.
        stator_ddeg_c: i16 = 0x2001:11,
        /// 0x1001.
        error_register: u8 = 0x1001:0,
    }
}

pdo_codec! {
    /// TPDO4, off by default and switched on by the fitting tools: the EMG levels (0x2002).
    HandEmg, map TPDO4_MAP {
        /// 0x2002:1, ADC counts.
        close_level: u16 = 0x2002:1,
        /// 0x2002:2, ADC counts.
        open_level: u16 = 0x2002:2,
        /// 0x2002:3, per mille, + closes.
        command_permille: i16 = 0x2002:3,
        /// 0x2002:4: bit 0 close above its dead zone, bit 1 open, bit 2 both.
        flags: u8 = 0x2002:4,
    }
}

/// Physical values, in the units and scales the dictionary declares for each field.
impl HandStatus {
    pub fn aperture_mm(&self) -> f64 {
        const S: &crate::Sub = crate::declared(0x2001, 3);
        S.to_physical(self.aperture_dmm as i64)
    }
    pub fn force_n(&self) -> f64 {
        const S: &crate::Sub = crate::declared(0x2001, 4);
        S.to_physical(self.force_dn as i64)
    }
    pub fn current_ma(&self) -> f64 {
        const S: &crate::Sub = crate::declared(0x2001, 7);
        S.to_physical(self.current_ma as i64)
    }
}

impl HandHealth {
    pub fn battery_mv(&self) -> f64 {
        const S: &crate::Sub = crate::declared(0x2001, 8);
        S.to_physical(self.battery_mv as i64)
    }
    pub fn finger_deg(&self) -> f64 {
        const S: &crate::Sub = crate::declared(0x2001, 5);
        S.to_physical(self.finger_cdeg as i64)
    }
}

/// A codec and the mapping record it claims to follow.
#[cfg(test)]
pub(crate) trait Mapped {
    const MAP: [u32; 8];
    /// The fields as (index, sub, raw bits), in order: what the mapping test reads.
    fn fields(&self) -> std::vec::Vec<(u16, u8, u64)>;
    fn bytes(&self) -> std::vec::Vec<u8>;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The codec agrees with its mapping record in the table: each field at the bit offset
    /// and width the record's entries give, for the entry they name.
    fn follows_its_mapping<C: Mapped>(c: C) {
        let fields = c.fields();
        let bytes = c.bytes();
        let mut b = [0u8; 8];
        b[..bytes.len()].copy_from_slice(&bytes);
        let bits = u64::from_le_bytes(b);
        let map: Vec<u32> = C::MAP.iter().copied().take_while(|&m| m != 0).collect();
        assert_eq!(map.len(), fields.len(), "one field per mapped entry");
        let mut offset = 0;
        for (m, (index, sub, value)) in map.iter().zip(fields) {
            let (mi, ms, width) = ((m >> 16) as u16, (m >> 8) as u8, m & 0xFF);
            assert_eq!((mi, ms), (index, sub), "the field at bit {offset}");
            assert_eq!(crate::entry(index, sub).unwrap().sub.data_type.size_bits() as u32, width);
            let mask = if width == 64 { u64::MAX } else { (1 << width) - 1 };
            assert_eq!((bits >> offset) & mask, value, "{index:#06x}:{sub} at bit {offset}");
            offset += width;
        }
        assert_eq!(offset as usize, 8 * bytes.len());
    }

    #[test]
    fn each_codec_is_its_pdos_default_mapping() {
        follows_its_mapping(GripCommand { code: 0x11, speed_permille: 0x2233, aperture_dmm: 0x4455, force_dn: 0x6677 });
        follows_its_mapping(HandStatus {
            state: 1,
            grip_mode: 2,
            aperture_dmm: 0x0304,
            force_dn: 0x0506,
            current_ma: -0x0708,
        });
        follows_its_mapping(HandHealth { faults: 0x0102_0304, battery_mv: 0x0506, finger_cdeg: -0x0708 });
        follows_its_mapping(HandThermal {
            thumb_cdeg: -1,
            rotor_ddeg_c: 0x0304,
            stator_ddeg_c: 0x0506,
            error_register: 7,
        });
        follows_its_mapping(HandEmg { close_level: 0x0102, open_level: 0x0304, command_permille: -0x0506, flags: 5 });
    }

    #[test]
    fn identifiers_are_the_predefined_connection_sets() {
        assert_eq!(rpdo1_cob_id(5), 0x205);
        assert_eq!([1, 2, 3, 4].map(|n| tpdo_cob_id(n, 5)), [0x185, 0x285, 0x385, 0x485]);
        for n in 1..=4u8 {
            let e = crate::entry(0x1800 + n as u16 - 1, 1).unwrap();
            assert_eq!(
                e.sub.default.resolve(5) as u16,
                tpdo_cob_id(n, 5),
                "0x{:04X}:1's default",
                0x1800 + n as u16 - 1
            );
        }
        assert_eq!(crate::entry(0x1400, 1).unwrap().sub.default.resolve(5) as u16, rpdo1_cob_id(5));
    }

    #[test]
    fn physical_values_use_the_declared_scales() {
        let s = HandStatus { aperture_dmm: 455, force_dn: 123, current_ma: -250, ..HandStatus::default() };
        assert_eq!((s.aperture_mm(), s.force_n(), s.current_ma()), (45.5, 12.3, -250.0));
        let h = HandHealth { battery_mv: 7400, finger_cdeg: -150, ..HandHealth::default() };
        assert_eq!((h.battery_mv(), h.finger_deg()), (7400.0, -1.5));
    }

    proptest::proptest! {
        #[test]
        fn decode_inverts_encode_and_refuses_other_lengths(
            code: u8, speed_permille: u16, aperture_dmm: u16, force_dn: u16, current_ma: i16, faults: u32, len in 0usize..9,
        ) {
            let c = GripCommand { code, speed_permille, aperture_dmm, force_dn };
            proptest::prop_assert_eq!(GripCommand::decode(&c.encode()), Some(c));
            let s = HandStatus { state: code, grip_mode: code ^ 1, aperture_dmm, force_dn, current_ma };
            proptest::prop_assert_eq!(HandStatus::decode(&s.encode()), Some(s));
            let h = HandHealth { faults, battery_mv: speed_permille, finger_cdeg: current_ma };
            proptest::prop_assert_eq!(HandHealth::decode(&h.encode()), Some(h));
            let mut data = [0u8; 8];
            data[..GripCommand::LEN].copy_from_slice(&c.encode());
            proptest::prop_assert_eq!(GripCommand::decode(&data[..len]).is_some(), len == GripCommand::LEN);
            proptest::prop_assert_eq!(HandStatus::decode(&data[..len]).is_some(), len == HandStatus::LEN);
        }
    }
}
