//! The Boreas dataset layout, read and written exactly as pyboreas reads it.
//!
//! ```text
//! SEQ/radar/<µs>.png            polar scans (radar_png)
//! SEQ/lidar/<µs>.bin            point clouds (lidar_bin)
//! SEQ/applanix/<sensor>_poses.csv   ground-truth poses (poses)
//! SEQ/calib/...                 extrinsics and misc calibrations (calib)
//! DIR/<seq>.txt                 localization results (results)
//! ```
//! Every reader checks what it reads and fails with a [`DatasetError`] that names the file and the problem.

pub mod calib;
pub mod lidar_bin;
pub mod odometry;
pub mod poses;
pub mod radar_png;
pub mod results;
pub mod sequence;

pub use calib::{Calibration, MiscCalibration};
pub use lidar_bin::{LidarPoint, LidarScan};
pub use odometry::{Odometry, OdometryRecord};
pub use poses::{PoseRecord, PoseTable};
pub use radar_png::RadarPng;
pub use results::{LocalizationResults, ResultRow};
pub use sequence::{Frame, Sensor, Sequence, is_sequence_folder, sequence_folders};

use std::path::{Path, PathBuf};

/// A problem with a file of the dataset. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {problem}", path.display())]
    Format { path: PathBuf, problem: FormatError },
    #[error("{}: missing ({what})", path.display())]
    Missing { path: PathBuf, what: &'static str },
}

/// What is wrong with the bytes of a file, independent of where they came from (so parsers can be fuzzed and
/// tested on memory).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FormatError {
    #[error("{0}")]
    Invalid(String),
    #[error("line {line}: {problem}")]
    Line { line: usize, problem: String },
}

impl FormatError {
    pub fn invalid(msg: impl Into<String>) -> FormatError {
        FormatError::Invalid(msg.into())
    }

    /// Attaches the file this came from.
    pub fn at(self, path: &Path) -> DatasetError {
        DatasetError::Format { path: path.to_path_buf(), problem: self }
    }
}

impl DatasetError {
    pub fn io(path: &Path, source: std::io::Error) -> DatasetError {
        DatasetError::Io { path: path.to_path_buf(), source }
    }
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, DatasetError> {
    std::fs::read(path).map_err(|e| DatasetError::io(path, e))
}

/// Reads a whole text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| FormatError::invalid(format!("not UTF-8 text ({e})")).at(path))
}

/// Writes a whole file, creating its parent folder.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| DatasetError::io(path, e))
}

/// Writes `bytes` to `path` through a `.partial` file renamed into place: `path` is either its old self or
/// complete, never half-written.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = path.with_extension(format!("{}.partial", path.extension().and_then(|e| e.to_str()).unwrap_or("tmp")));
    write_bytes(&tmp, bytes)?;
    std::fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))
}

/// The timestamp a Boreas file name (or pose row) encodes, converted to integer microseconds. Like pyboreas
/// `get_time_from_filename`, a 16-digit stamp is µs and a longer one (e.g. 19 digits, ns) is scaled by its digit
/// count; shorter ones (≤ 10 digits) are seconds. Stamps with leading zeros, or that convert to a time outside
/// 2001–2286 (where µs stamps have exactly 16 digits, so that writing and reading them round-trips), are refused.
pub fn stamp_to_micros(stem: &str) -> Option<i64> {
    if stem.is_empty() || stem.len() > 19 || stem.starts_with('0') || !stem.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let value: i64 = stem.parse().ok()?;
    let digits = stem.len();
    let micros = match digits {
        16 => value,
        17.. => value / 10i64.pow(digits as u32 - 16),
        11..=15 => value.checked_mul(10i64.pow(16 - digits as u32))?,
        _ => value.checked_mul(1_000_000)?,
    };
    (1_000_000_000_000_000..10_000_000_000_000_000).contains(&micros).then_some(micros)
}

/// The µs timestamp of a file named `<stamp>.<ext>`.
pub fn file_stamp_micros(path: &Path) -> Option<i64> {
    path.file_stem().and_then(|s| s.to_str()).and_then(stamp_to_micros)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_follow_pyboreas_digit_rule() {
        assert_eq!(stamp_to_micros("1628184886518266"), Some(1628184886518266));
        assert_eq!(stamp_to_micros("1628184886551599081"), Some(1628184886551599));
        assert_eq!(stamp_to_micros("1628184886"), Some(1628184886000000));
        assert_eq!(stamp_to_micros("16281848865"), Some(1628184886500000));
        assert_eq!(stamp_to_micros("12a4"), None);
        assert_eq!(stamp_to_micros(""), None);
        assert_eq!(stamp_to_micros("-1"), None);
        // Found by the fuzzer: leading zeros and pre-2001 times would not survive a write and re-read.
        assert_eq!(stamp_to_micros("0001628184886801550"), None);
        assert_eq!(stamp_to_micros("999999999999999"), Some(9_999_999_999_999_990));
        assert_eq!(stamp_to_micros("99"), None);
    }
}
