//! Radar PNG decoding must reject anything malformed with an error, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(scan) = drlisa::dataset::RadarPng::decode(data) {
        // Whatever decodes must encode and decode back to itself.
        let again = drlisa::dataset::RadarPng::decode(&scan.encode().expect("valid scan encodes")).expect("round trip");
        assert_eq!(again, scan);
    }
});
