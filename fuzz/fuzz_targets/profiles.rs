//! The profile readers fed any text: the EDS (`--eds`), the DCF and the TOML profile. A
//! clear error or a profile, never a panic; a profile read from either format writes out and
//! reads back as the same values.
#![no_main]
use libfuzzer_sys::fuzz_target;
use myohand_master::{eds::Eds, profile};

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    match which % 3 {
        0 => {
            if let Ok(eds) = Eds::parse(text) {
                for node in [1u8, 16, 127] {
                    let _ = eds.default_of(0x1017, 0, node);
                }
            }
        }
        1 => round_trip(profile::from_dcf(text).ok()),
        _ => round_trip(toml::from_str::<profile::Profile>(text).ok()),
    }
});

fn round_trip(p: Option<profile::Profile>) {
    let Some(p) = p else { return };
    let Ok(dcf) = profile::to_dcf(&p, 16, "fuzz.dcf") else { return };
    let back = profile::from_dcf(&dcf).expect("a DCF the gateway wrote reads back");
    // The same settings: the raw values the two DCFs carry (a value's text may read back in
    // its canonical form, "05.0 N" as "5.0 N", and a header's text trimmed: the fuzzer found
    // that comparing texts is too strict), and stable from then on.
    let again = profile::to_dcf(&back, 16, "fuzz.dcf").expect("a profile read back writes out");
    let raw = |d: &str| d.lines().filter_map(|l| l.strip_prefix("ParameterValue=")).map(|v| v.trim().to_owned()).collect::<Vec<_>>();
    assert_eq!(raw(&again), raw(&dcf), "the same values");
    assert_eq!(profile::from_dcf(&again).expect("reads back").values, back.values, "stable");
}
