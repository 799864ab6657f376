use super::*;
use crate::types::ObjectKind;
use proptest::prelude::*;

#[test]
fn objects_and_subs_are_sorted_and_unique() {
    for w in OBJECTS.windows(2) {
        assert!(w[0].index < w[1].index, "0x{:04X} before 0x{:04X}", w[0].index, w[1].index);
    }
    for o in OBJECTS {
        for w in o.subs.windows(2) {
            assert!(w[0].sub < w[1].sub, "0x{:04X}: subs out of order", o.index);
        }
    }
}

#[test]
fn records_and_arrays_declare_their_highest_sub() {
    for o in OBJECTS {
        match o.kind {
            ObjectKind::Var => assert_eq!(o.subs.len(), 1, "0x{:04X}", o.index),
            _ => {
                let s0 = o.sub(0).expect("sub0");
                let highest = o.subs.last().unwrap().sub as i64;
                if !matches!(o.index, 0x1003 | 0x1600..=0x1603 | 0x1A00..=0x1A03) {
                    assert_eq!(s0.default, DefaultValue::Int(highest), "0x{:04X}", o.index);
                }
            }
        }
    }
}

#[test]
fn cli_names_are_unique() {
    let mut seen = std::collections::HashSet::new();
    for e in entries() {
        let mut buf = [0u8; 64];
        assert!(seen.insert(e.cli_name(&mut buf).to_string()), "duplicate {}", e.cli_name(&mut buf));
    }
}

#[test]
fn defaults_lie_within_limits() {
    // A write-only entry's default is never read back (keys, the statistics reset trigger).
    for e in entries().filter(|e| e.sub.access.readable()) {
        if let DefaultValue::Int(v) = e.sub.default {
            assert!(e.check_raw(v).is_ok(), "0x{:04X}:{} default {v}", e.index(), e.subindex());
        }
    }
}

#[test]
fn default_pdo_mappings_point_to_mappable_entries_and_fit_in_8_bytes() {
    for o in OBJECTS.iter().filter(|o| (0x1600..=0x1603).contains(&o.index) || (0x1A00..=0x1A03).contains(&o.index)) {
        let DefaultValue::Int(count) = o.subs[0].default else { panic!() };
        let mut bits = 0;
        for s in &o.subs[1..=count as usize] {
            let DefaultValue::Int(word) = s.default else { panic!() };
            let e = entry((word >> 16) as u16, (word >> 8) as u8).expect("mapped entry exists");
            assert!(e.sub.pdo_mappable);
            assert_eq!(e.sub.data_type.size_bits() as i64, word & 0xFF);
            bits += word & 0xFF;
        }
        assert!(bits <= 64, "0x{:04X} maps {bits} bits", o.index);
    }
}

#[test]
fn lookup_by_address() {
    let e = entry(0x2100, 1).unwrap();
    assert_eq!(e.sub.name, "Max grip force opposed");
    assert_eq!(entry(0x2100, 99), Err(LookupError::NoSub(0x2100, 99)));
    assert_eq!(entry(0x2100, 99).unwrap_err().abort_code(), 0x0609_0011);
    assert_eq!(entry(0x5555, 0).unwrap_err().abort_code(), 0x0602_0000);
}

#[test]
fn lookup_by_cli_name() {
    let e = by_name("grip.max-force.opposed").unwrap();
    assert_eq!((e.index(), e.subindex()), (0x2100, 1));
    let e = by_name("comm.heartbeat.producer").unwrap();
    assert_eq!((e.index(), e.subindex()), (0x1017, 0));
    assert!(by_name("grip.max-force").is_none());
    assert!(by_name("").is_none());
}

#[test]
fn a_misspelt_name_suggests_the_nearest() {
    let s = suggest("grip.max-forse.opposed").unwrap();
    assert_eq!((s.index(), s.subindex()), (0x2100, 1));
    assert!(suggest("completely-unrelated-words-here").is_none());
}

#[test]
fn ordinals_round_trip() {
    for (i, e) in entries().enumerate() {
        assert_eq!(e.ordinal, i);
        assert_eq!(entry(e.index(), e.subindex()).unwrap().ordinal, i);
    }
    assert_eq!(entries().count(), ENTRY_COUNT);
    assert!(entry_at(ENTRY_COUNT).is_none());
}

fn opposed() -> EntryRef {
    by_name("grip.max-force.opposed").unwrap()
}

#[test]
fn force_with_unit_converts_to_tenths_of_newton() {
    assert_eq!(opposed().parse_value("45N"), Ok(450));
    assert_eq!(opposed().parse_value("45.5 N"), Ok(455));
    assert_eq!(opposed().parse_value("0.045kN"), Ok(450));
}

#[test]
fn time_accepts_ms_and_s() {
    let t = by_name("grip.timeout").unwrap();
    assert_eq!(t.parse_value("300ms"), Ok(300));
    assert_eq!(t.parse_value("0.3s"), Ok(300));
}

#[test]
fn percent_converts_to_per_mille() {
    let s = by_name("grip.max-speed.close").unwrap();
    assert_eq!(s.parse_value("60%"), Ok(600));
    assert_eq!(s.parse_value("600permille"), Ok(600));
}

#[test]
fn a_missing_unit_is_refused() {
    assert_eq!(opposed().parse_value("45"), Err(ValueError::MissingUnit { expected: Unit::Newton }));
}

#[test]
fn a_wrong_unit_is_refused() {
    assert_eq!(opposed().parse_value("45mm"), Err(ValueError::WrongUnit { expected: Unit::Newton }));
    let msg = opposed().parse_value("45mm").unwrap_err().to_string();
    assert!(msg.contains("N"), "{msg}");
}

#[test]
fn out_of_range_is_refused_with_the_limits_in_the_unit() {
    let err = opposed().parse_value("150N").unwrap_err();
    assert_eq!(err, ValueError::OutOfRange { min: 5.0, max: 100.0, unit: Unit::Newton });
    assert_eq!(err.to_string(), "out of range: allowed 5 to 100 N");
    assert!(matches!(opposed().parse_value("4.9N"), Err(ValueError::OutOfRange { .. })));
}

#[test]
fn a_value_finer_than_the_resolution_is_refused() {
    assert!(matches!(opposed().parse_value("45.55N"), Err(ValueError::TooFine { .. })));
}

#[test]
fn garbage_is_not_a_number() {
    for bad in ["N", "abc", "4..5N", "--4N", "nanN", "infN", "1e999N"] {
        assert!(opposed().parse_value(bad).is_err(), "{bad}");
    }
    assert_eq!(opposed().parse_value("   "), Err(ValueError::Empty));
}

#[test]
fn plain_numbers_take_no_unit() {
    let c = by_name("command.code").unwrap();
    assert_eq!(c.parse_value("2"), Ok(2));
    assert_eq!(c.parse_value("2N"), Err(ValueError::UnexpectedUnit));
    assert!(matches!(c.parse_value("6"), Err(ValueError::OutOfRange { .. })));
    let cob = by_name("rpdo1.cob-id").unwrap();
    assert_eq!(cob.parse_value("0x210"), Ok(0x210));
}

#[test]
fn text_entries_are_not_numbers() {
    assert_eq!(by_name("device-name").unwrap().parse_value("1"), Err(ValueError::NotNumeric));
}

#[test]
fn display_uses_the_resolution_and_unit() {
    assert_eq!(opposed().display(450).to_string(), "45.0 N");
    assert_eq!(by_name("status.finger-angle").unwrap().display(-150).to_string(), "-1.50 deg");
    assert_eq!(by_name("command.code").unwrap().display(2).to_string(), "2");
}

#[test]
fn raw_range_checks_split_too_high_and_too_low() {
    let e = opposed();
    assert_eq!(e.check_raw(1001).unwrap_err().abort_code(), 0x0609_0031);
    assert_eq!(by_name("grip.max-speed.close").unwrap().check_raw(0).unwrap_err().abort_code(), 0x0609_0032);
}

#[test]
fn every_object_with_semantics_of_its_own_declares_the_service_that_owns_its_writes() {
    // CiA 301 7.5.2 (and the hand's 0x2700, 0x2F00): the objects whose writes mean more than
    // a value, by index; every other object is kept as written.
    let expected = |index: u16| match index {
        0x1003 => WriteHook::ErrorHistory,
        0x1005 | 0x1014 => WriteHook::CobId,
        0x1010 => WriteHook::StoreParameters,
        0x1011 => WriteHook::RestoreDefaults,
        0x1016 => WriteHook::HeartbeatConsumer,
        0x1017 => WriteHook::HeartbeatProducer,
        0x1029 => WriteHook::ErrorBehaviour,
        0x1400..=0x15FF | 0x1800..=0x19FF => WriteHook::PdoCommunication,
        0x1600..=0x17FF | 0x1A00..=0x1BFF => WriteHook::PdoMapping,
        0x2700 => WriteHook::UsageStatistics,
        0x2F00 => WriteHook::AccessKey,
        _ => WriteHook::None,
    };
    for o in OBJECTS {
        assert_eq!(o.hook, expected(o.index), "{:#06x} {}", o.index, o.name);
    }
    let owned = OBJECTS.iter().filter(|o| o.hook != WriteHook::None).count();
    assert_eq!(owned, 26, "16 PDO records and 10 others");
}

#[test]
fn integers_read_as_decimal_or_0x_hex_and_nothing_else() {
    for (text, v) in
        [("0", Some(0)), ("42", Some(42)), ("-7", Some(-7)), ("+7", Some(7)), ("0x1F", Some(31)), ("0XfF", Some(255))]
    {
        assert_eq!(parse_integer(text), v, "{text}");
    }
    for text in ["", "0x", "0x-1", "0x+1", "1.5", "12a", " 1", "0b10", "0x1g", "9223372036854775808"] {
        assert_eq!(parse_integer(text), None, "{text:?}");
    }
}

#[test]
fn physical_and_si_values_follow_the_declared_unit() {
    let force = declared(0x2100, 1); // 0.1 N
    assert_eq!(force.to_physical(450), 45.0);
    assert_eq!((force.from_physical(45.04), force.from_physical(45.06), force.from_physical(-0.06)), (450, 451, -1));
    let current = declared(0x2300, 2); // mA
    assert_eq!(current.si_scale(), 1e-3);
    assert_eq!(current.to_si(1500), 1.5);
    let filter = declared(0x2500, 2); // 0.1 s
    assert_eq!(filter.to_si(300), 30.0);
    let resistance = declared(0x2300, 8); // mOhm as 0.001 Ohm
    assert_eq!(resistance.to_si(650), 0.65);
}

proptest! {
    #[test]
    fn from_physical_inverts_to_physical(raw in -100_000i64..100_000) {
        for e in entries().filter(|e| e.sub.scale != 1.0) {
            prop_assert_eq!(e.sub.from_physical(e.sub.to_physical(raw)), raw, "{}", e.sub.name);
        }
    }

    #[test]
    fn parse_never_panics(s in "\\PC{0,24}") {
        for e in entries() {
            let _ = e.parse_value(&s);
        }
    }

    #[test]
    fn every_in_range_value_round_trips_through_its_display(raw in 50i64..=1000) {
        let e = opposed();
        let shown = e.display(raw).to_string().replace(' ', "");
        prop_assert_eq!(e.parse_value(&shown), Ok(raw));
    }
}
