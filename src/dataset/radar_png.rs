//! Boreas radar scans as PNG: one 8-bit grayscale row per azimuth.
//!
//! Row layout (pyboreas `load_radar`): bytes 0–7 little-endian int64 µs timestamp, 8–9 little-endian uint16
//! encoder count (azimuth = count·2π/5600), 10 the chirp byte of Boreas-RT (255 = up-chirp, 0 = down-chirp; the
//! "valid" flag in older Boreas), then one byte of power per range bin (power = byte/255).

use super::{DatasetError, FormatError, read_bytes, write_bytes};
use image::{ColorType, ImageDecoder};
use std::io::Cursor;
use std::path::Path;

/// Azimuths per Boreas scan.
pub const AZIMUTHS_PER_SCAN: usize = 400;
/// Encoder counts per revolution.
pub const ENCODER_SIZE: u16 = 5600;
/// Bytes of metadata before the power bins of a row.
pub const META_BYTES: usize = 11;
/// Range resolution of Boreas radar scans before the sensor upgrade (m/bin).
pub const RESOLUTION_OLD: f64 = 0.0596;
/// Range resolution after the upgrade, and of Boreas-RT (m/bin).
pub const RESOLUTION: f64 = 0.04381;
/// Widest row accepted (bins). Boreas rows have at most 6848 bins; the bound keeps a corrupt header from
/// asking for gigabytes.
pub const MAX_BINS: usize = 1 << 16;
/// Unix time (s) of the resolution upgrade, as pyboreas `radar_resolution_upgrade_time`.
pub const RESOLUTION_UPGRADE_S: i64 = 1_632_182_400;

/// The range resolution pyboreas assumes for a scan stamped `stamp_us`.
pub fn resolution_for_stamp(stamp_us: i64) -> f64 {
    // pyboreas compares seconds as a float: t > upgrade_time.
    if stamp_us as f64 * 1e-6 > RESOLUTION_UPGRADE_S as f64 { RESOLUTION } else { RESOLUTION_OLD }
}

/// One radar scan exactly as stored: metadata per azimuth and raw power bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct RadarPng {
    /// Per-azimuth timestamps, µs.
    pub timestamps_us: Vec<i64>,
    /// Per-azimuth encoder counts, `0..5600`.
    pub encoders: Vec<u16>,
    /// Per-azimuth chirp/valid byte (255 = up-chirp in Boreas-RT).
    pub chirp: Vec<u8>,
    /// Power bytes, row-major `[azimuth][bin]`.
    pub power: Vec<u8>,
    /// Range bins per azimuth.
    pub bins: usize,
}

impl RadarPng {
    /// Number of azimuth rows.
    pub fn azimuths(&self) -> usize {
        self.timestamps_us.len()
    }

    /// Azimuth angle of row `i` in radians.
    pub fn azimuth_rad(&self, i: usize) -> f64 {
        self.encoders[i] as f64 / ENCODER_SIZE as f64 * std::f64::consts::TAU
    }

    /// Whether row `i` was an up-chirp (Boreas-RT).
    pub fn is_up_chirp(&self, i: usize) -> bool {
        self.chirp[i] == 255
    }

    /// The raw power bytes of row `i`.
    pub fn power_row(&self, i: usize) -> &[u8] {
        &self.power[i * self.bins..(i + 1) * self.bins]
    }

    /// Power of row `i` in `[0, 1]`, as pyboreas returns it (without its zeroing of the first 2.5 m).
    pub fn power_row_f32(&self, i: usize) -> Vec<f32> {
        self.power_row(i).iter().map(|&b| b as f32 / 255.0).collect()
    }

    /// The scan's reference time: the stamp of azimuth ⌊M/2⌋−1, which Boreas uses as the file name.
    pub fn reference_time_us(&self) -> i64 {
        self.timestamps_us[(self.azimuths() / 2).saturating_sub(1)]
    }

    /// Checks the invariants every reader relies on.
    pub fn validate(&self) -> Result<(), FormatError> {
        let rows = self.azimuths();
        if rows != AZIMUTHS_PER_SCAN {
            return Err(FormatError::invalid(format!("{rows} azimuth rows, expected {AZIMUTHS_PER_SCAN}")));
        }
        if self.encoders.len() != rows || self.chirp.len() != rows {
            return Err(FormatError::invalid("metadata columns of unequal length"));
        }
        if self.bins > MAX_BINS {
            return Err(FormatError::invalid(format!("{} range bins per row, more than {MAX_BINS}", self.bins)));
        }
        if self.bins == 0 || self.power.len() != rows * self.bins {
            return Err(FormatError::invalid(format!(
                "{} power bytes for {rows} rows of {} bins",
                self.power.len(),
                self.bins
            )));
        }
        if let Some(i) = self.timestamps_us.iter().position(|&t| t <= 0) {
            return Err(FormatError::invalid(format!("row {i}: timestamp {} is not positive", self.timestamps_us[i])));
        }
        if let Some(i) = self.timestamps_us.windows(2).position(|w| w[1] < w[0]) {
            return Err(FormatError::invalid(format!(
                "non-monotonic timestamps: row {} at {} µs is before row {i} at {} µs",
                i + 1,
                self.timestamps_us[i + 1],
                self.timestamps_us[i]
            )));
        }
        if let Some(i) = self.encoders.iter().position(|&e| e >= ENCODER_SIZE) {
            return Err(FormatError::invalid(format!(
                "row {i}: encoder count {} is not below {ENCODER_SIZE}",
                self.encoders[i]
            )));
        }
        Ok(())
    }

    /// Decodes PNG bytes and validates the scan.
    pub fn decode(bytes: &[u8]) -> Result<RadarPng, FormatError> {
        let decoder = image::codecs::png::PngDecoder::new(Cursor::new(bytes))
            .map_err(|e| FormatError::invalid(format!("not a readable PNG: {e}")))?;
        if decoder.color_type() != ColorType::L8 {
            return Err(FormatError::invalid(format!(
                "expected an 8-bit grayscale PNG, found {:?}",
                decoder.color_type()
            )));
        }
        let (width, height) = decoder.dimensions();
        let (width, height) = (width as usize, height as usize);
        if width <= META_BYTES {
            return Err(FormatError::invalid(format!(
                "{width} columns: no power bins after {META_BYTES} metadata bytes"
            )));
        }
        if height != AZIMUTHS_PER_SCAN {
            return Err(FormatError::invalid(format!("{height} azimuth rows, expected {AZIMUTHS_PER_SCAN}")));
        }
        if width - META_BYTES > MAX_BINS {
            return Err(FormatError::invalid(format!(
                "{} range bins per row, more than the {MAX_BINS} any radar scan has",
                width - META_BYTES
            )));
        }
        let mut pixels = vec![0u8; width * height];
        decoder.read_image(&mut pixels).map_err(|e| FormatError::invalid(format!("corrupt PNG data: {e}")))?;
        let bins = width - META_BYTES;
        let mut scan = RadarPng {
            timestamps_us: Vec::with_capacity(height),
            encoders: Vec::with_capacity(height),
            chirp: Vec::with_capacity(height),
            power: Vec::with_capacity(height * bins),
            bins,
        };
        for row in pixels.chunks_exact(width) {
            scan.timestamps_us.push(i64::from_le_bytes(row[0..8].try_into().expect("8 bytes")));
            scan.encoders.push(u16::from_le_bytes([row[8], row[9]]));
            scan.chirp.push(row[10]);
            scan.power.extend_from_slice(&row[META_BYTES..]);
        }
        scan.validate()?;
        Ok(scan)
    }

    /// Encodes the scan as an 8-bit grayscale PNG.
    pub fn encode(&self) -> Result<Vec<u8>, FormatError> {
        self.validate()?;
        let width = self.bins + META_BYTES;
        let mut pixels = Vec::with_capacity(width * self.azimuths());
        for i in 0..self.azimuths() {
            pixels.extend_from_slice(&self.timestamps_us[i].to_le_bytes());
            pixels.extend_from_slice(&self.encoders[i].to_le_bytes());
            pixels.push(self.chirp[i]);
            pixels.extend_from_slice(self.power_row(i));
        }
        let mut out = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut out),
            &pixels,
            width as u32,
            self.azimuths() as u32,
            image::ExtendedColorType::L8,
        )
        .map_err(|e| FormatError::invalid(format!("PNG encoding failed: {e}")))?;
        Ok(out)
    }

    /// Reads and validates `SEQ/radar/<µs>.png`.
    pub fn read(path: &Path) -> Result<RadarPng, DatasetError> {
        RadarPng::decode(&read_bytes(path)?).map_err(|e| e.at(path))
    }

    /// Writes the scan as a PNG at `path`.
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_bytes(path, &self.encode().map_err(|e| e.at(path))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(bins: usize) -> RadarPng {
        let n = AZIMUTHS_PER_SCAN;
        RadarPng {
            timestamps_us: (0..n as i64).map(|i| 1_733_300_000_000_000 + i * 625).collect(),
            encoders: (0..n as u16).map(|i| i * 14).collect(),
            chirp: (0..n).map(|i| if i % 2 == 0 { 255 } else { 0 }).collect(),
            power: (0..n * bins).map(|k| (k * 7 % 256) as u8).collect(),
            bins,
        }
    }

    #[test]
    fn round_trip_any_width() {
        for bins in [1, 17, 3360, 6848] {
            let s = scan(bins);
            let back = RadarPng::decode(&s.encode().unwrap()).unwrap();
            assert_eq!(back, s);
        }
    }

    #[test]
    fn metadata_accessors() {
        let s = scan(8);
        assert!(s.is_up_chirp(0) && !s.is_up_chirp(1));
        assert!((s.azimuth_rad(100) - 1400.0 / 5600.0 * std::f64::consts::TAU).abs() < 1e-15);
        assert_eq!(s.reference_time_us(), s.timestamps_us[199]);
        assert_eq!(resolution_for_stamp(1_632_182_400_000_000), RESOLUTION_OLD);
        assert_eq!(resolution_for_stamp(1_632_182_400_000_001), RESOLUTION);
    }

    #[test]
    fn rejects_bad_scans() {
        let mut s = scan(4);
        s.timestamps_us[10] = s.timestamps_us[9] - 1;
        assert!(s.encode().unwrap_err().to_string().contains("non-monotonic"));
        let mut s = scan(4);
        s.encoders[3] = 5600;
        assert!(s.encode().unwrap_err().to_string().contains("encoder"));
        let mut s = scan(4);
        s.timestamps_us.pop();
        assert!(s.validate().unwrap_err().to_string().contains("399 azimuth rows"));
        assert!(RadarPng::decode(b"\x89PNG\r\n\x1a\nshort").is_err());
    }
}
