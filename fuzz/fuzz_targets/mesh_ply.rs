//! PLY meshes: a mesh or an error for any bytes, and a round trip for what validates (`parser_checks::mesh_ply`).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../../tests/common/parser_checks.rs"]
#[allow(dead_code)] // each target calls one of the checks
mod parser_checks;

fuzz_target!(|data: &[u8]| {
    parser_checks::mesh_ply(data);
});
