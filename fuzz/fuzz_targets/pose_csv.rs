//! Applanix pose CSV parsing must reject anything malformed with an error, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    // Most inputs fail the header check; also try them as rows under a valid header.
    for candidate in [text.to_string(), format!("{}\n{text}", drlisa::dataset::poses::HEADER)] {
        if let Ok(table) = drlisa::dataset::PoseTable::parse(&candidate) {
            let back = drlisa::dataset::PoseTable::parse(&table.to_csv()).expect("written table parses");
            assert_eq!(back.rows.len(), table.rows.len());
            for r in &table.rows {
                let _ = r.pose();
                let _ = r.body_velocity();
            }
            if let Some((a, b)) = table.span_us() {
                let _ = table.pose_at(a + (b - a) / 2);
            }
        }
    }
});
