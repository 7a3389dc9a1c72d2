//! Lidar .bin, result files, calibration matrices and misc_calibrations.yaml (`parser_checks::text_files`).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../../tests/common/parser_checks.rs"]
#[allow(dead_code)] // each target calls one of the checks
mod parser_checks;

fuzz_target!(|data: &[u8]| {
    parser_checks::text_files(data);
});
