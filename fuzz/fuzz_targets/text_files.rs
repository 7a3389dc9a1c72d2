//! The other text formats: result files, calibration matrices, misc_calibrations.yaml, lidar .bin.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = drlisa::dataset::LidarScan::decode(0, data);
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(res) = drlisa::dataset::LocalizationResults::parse(text) {
        drlisa::dataset::LocalizationResults::parse(&res.to_text()).expect("written results parse");
    }
    let _ = drlisa::dataset::calib::parse_matrix4(text);
    let _ = drlisa::dataset::MiscCalibration::parse(text);
});
