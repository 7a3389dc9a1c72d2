//! Radar PNG decoding must reject anything malformed with an error, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../../tests/common/parser_checks.rs"]
#[allow(dead_code)] // each target calls one of the checks
mod parser_checks;

fuzz_target!(|data: &[u8]| {
    parser_checks::radar_png(data);
});
