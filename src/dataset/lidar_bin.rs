//! Boreas lidar point clouds: `SEQ/lidar/<µs>.bin`, little-endian float32 × 6 per point
//! (x, y, z, intensity, laser id, time offset in seconds from the file's stamp), in the lidar frame.

use super::{DatasetError, FormatError, file_stamp_micros, read_bytes, write_bytes};
use std::path::Path;

/// Floats per point.
pub const FIELDS: usize = 6;
const POINT_BYTES: usize = FIELDS * 4;

/// One lidar return.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct LidarPoint {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub intensity: f32,
    pub laser_id: f32,
    /// Seconds relative to the scan's stamp (pyboreas adds the file time to it).
    pub time_offset_s: f32,
}

/// One lidar sweep.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LidarScan {
    /// The stamp of the file name, µs.
    pub timestamp_us: i64,
    pub points: Vec<LidarPoint>,
}

impl LidarScan {
    /// Parses the point records of a `.bin` file.
    pub fn decode(timestamp_us: i64, bytes: &[u8]) -> Result<LidarScan, FormatError> {
        if !bytes.len().is_multiple_of(POINT_BYTES) {
            return Err(FormatError::invalid(format!(
                "truncated: {} bytes is not a whole number of {POINT_BYTES}-byte points ({} left over)",
                bytes.len(),
                bytes.len() % POINT_BYTES
            )));
        }
        let mut points = Vec::with_capacity(bytes.len() / POINT_BYTES);
        for (k, rec) in bytes.chunks_exact(POINT_BYTES).enumerate() {
            let f: [f32; FIELDS] =
                std::array::from_fn(|i| f32::from_le_bytes(rec[4 * i..4 * i + 4].try_into().expect("4 bytes")));
            if let Some(i) = f.iter().position(|v| !v.is_finite()) {
                let name = ["x", "y", "z", "intensity", "laser id", "time"][i];
                return Err(FormatError::invalid(format!("point {k}: {name} is {}", f[i])));
            }
            points.push(LidarPoint { x: f[0], y: f[1], z: f[2], intensity: f[3], laser_id: f[4], time_offset_s: f[5] });
        }
        Ok(LidarScan { timestamp_us, points })
    }

    /// The bytes of the `.bin` file.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.points.len() * POINT_BYTES);
        for p in &self.points {
            for v in [p.x, p.y, p.z, p.intensity, p.laser_id, p.time_offset_s] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// Reads `SEQ/lidar/<µs>.bin`; the stamp comes from the file name.
    pub fn read(path: &Path) -> Result<LidarScan, DatasetError> {
        let stamp = file_stamp_micros(path)
            .ok_or_else(|| FormatError::invalid("file name is not a timestamp (<µs>.bin)").at(path))?;
        LidarScan::decode(stamp, &read_bytes(path)?).map_err(|e| e.at(path))
    }

    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_bytes(path, &self.encode())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let scan = LidarScan {
            timestamp_us: 1,
            points: (0..5)
                .map(|i| LidarPoint {
                    x: i as f32,
                    y: -1.5,
                    z: 0.25,
                    intensity: 12.0,
                    laser_id: 3.0,
                    time_offset_s: -0.05 + i as f32 * 0.01,
                })
                .collect(),
        };
        let bytes = scan.encode();
        assert_eq!(LidarScan::decode(1, &bytes).unwrap(), scan);
        let err = LidarScan::decode(1, &bytes[..bytes.len() - 3]).unwrap_err();
        assert!(err.to_string().contains("truncated"), "{err}");
        let mut nan = bytes.clone();
        nan[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(LidarScan::decode(1, &nan).unwrap_err().to_string().contains("point 0: y is NaN"));
    }
}
