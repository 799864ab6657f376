//! The candump log reader (`myohand log`, the sim's replays) fed any text: an error naming
//! the line or the frames, never a panic; what it reads writes back as the same frames.
#![no_main]
use libfuzzer_sys::fuzz_target;
use myohand_bus::candump::{format_line, parse, parse_line};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    match parse(text) {
        Ok(entries) => {
            assert!(entries.len() <= text.lines().count(), "at most one frame a line");
            for e in &entries {
                let line = format_line(e, "vcan0");
                assert_eq!(parse_line(&line, 1).unwrap(), Some(*e), "written back: {line}");
            }
        }
        Err(e) => assert!(e.line >= 1 && e.line <= text.lines().count(), "the error names a line of the text"),
    }
});
