//! Calibration files: `SEQ/calib/T_radar_lidar.txt`, `T_applanix_lidar.txt` (4×4 text matrices, as
//! `np.loadtxt` reads them) and the optional `misc_calibrations.yaml` of Boreas-RT.

use super::{DatasetError, FormatError, read_text, write_bytes};
use crate::se3;
use glam::DMat4;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Tolerance on `CᵀC = I` for calibration matrices (real Boreas files are orthonormal to about 1e-3).
const RIGID_TOL: f64 = 1e-2;

/// Parses a 4×4 rigid transform written as four rows of whitespace-separated numbers (`#` starts a comment).
pub fn parse_matrix4(text: &str) -> Result<DMat4, FormatError> {
    let mut values = Vec::with_capacity(16);
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        let row: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let row = row.map_err(|e| FormatError::Line { line: i + 1, problem: format!("not a number ({e})") })?;
        if !row.is_empty() && row.len() != 4 {
            return Err(FormatError::Line { line: i + 1, problem: format!("{} values, expected 4", row.len()) });
        }
        values.extend(row);
    }
    if values.len() != 16 {
        return Err(FormatError::invalid(format!("{} values, expected a 4×4 matrix (16)", values.len())));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(FormatError::invalid("matrix has a non-finite entry"));
    }
    let m = se3::rows4(std::array::from_fn(|r| std::array::from_fn(|c| values[4 * r + c])));
    if !se3::is_rigid(&m, RIGID_TOL) {
        return Err(FormatError::invalid("not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)"));
    }
    Ok(m)
}

/// Text for a 4×4 matrix, as `np.savetxt` writes it.
pub fn format_matrix4(m: &DMat4) -> String {
    se3::to_rows4(m)
        .iter()
        .map(|row| row.iter().map(|v| format!("{v:.18e}")).collect::<Vec<_>>().join(" ") + "\n")
        .collect()
}

pub fn read_matrix4(path: &Path) -> Result<DMat4, DatasetError> {
    if !path.exists() {
        return Err(DatasetError::Missing { path: path.to_path_buf(), what: "calibration matrix" });
    }
    parse_matrix4(&read_text(path)?).map_err(|e| e.at(path))
}

pub fn write_matrix4(path: &Path, m: &DMat4) -> Result<(), DatasetError> {
    write_bytes(path, format_matrix4(m).as_bytes())
}

/// The scalar calibrations of Boreas-RT. Defaults apply to keys the file does not have.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MiscCalibration {
    /// Range offset added to every bin's range, m (pyboreas default −0.31).
    pub radar_offset: f64,
    /// Doppler range-shift factor β: a chirp shifts ranges by ±β·(v·û) (SPEC default 0.05024; pyboreas' own
    /// fallback is 0.049).
    pub radar_doppler_beta: f64,
    /// Wheel radius for the wheel encoder, m (pyboreas default 0.34).
    pub wheel_radius: f64,
}

impl Default for MiscCalibration {
    fn default() -> Self {
        MiscCalibration { radar_offset: -0.31, radar_doppler_beta: 0.05024, wheel_radius: 0.34 }
    }
}

impl MiscCalibration {
    /// Parses the flat `key: value` YAML of `misc_calibrations.yaml`. Unknown keys are ignored, as pyboreas
    /// does; a known key with a non-numeric value is an error.
    pub fn parse(text: &str) -> Result<MiscCalibration, FormatError> {
        let mut misc = MiscCalibration::default();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim_end();
            if line.trim().is_empty() || line.trim() == "---" {
                continue;
            }
            let Some((key, value)) = line.split_once(':') else {
                return Err(FormatError::Line {
                    line: i + 1,
                    problem: format!("expected `key: value`, found {raw:?}"),
                });
            };
            let slot = match key.trim() {
                "radar_offset" => &mut misc.radar_offset,
                "radar_doppler_beta" => &mut misc.radar_doppler_beta,
                "wheel_radius" => &mut misc.wheel_radius,
                _ => continue,
            };
            let v: f64 = value.trim().parse().map_err(|_| FormatError::Line {
                line: i + 1,
                problem: format!("{} = {:?} is not a number", key.trim(), value.trim()),
            })?;
            if !v.is_finite() {
                return Err(FormatError::Line { line: i + 1, problem: format!("{} is not finite", key.trim()) });
            }
            *slot = v;
        }
        Ok(misc)
    }

    pub fn to_yaml(&self) -> String {
        format!(
            "radar_offset: {:?}\nradar_doppler_beta: {:?}\nwheel_radius: {:?}\n",
            self.radar_offset, self.radar_doppler_beta, self.wheel_radius
        )
    }
}

/// The calibration of one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub t_radar_lidar: DMat4,
    pub t_applanix_lidar: DMat4,
    pub misc: MiscCalibration,
    /// Whether `misc_calibrations.yaml` was present (otherwise `misc` holds defaults).
    pub has_misc: bool,
}

impl Calibration {
    /// Reads `calib/` of a sequence: both matrices are required, the YAML is optional.
    pub fn read(calib_dir: &Path) -> Result<Calibration, DatasetError> {
        let misc_path: PathBuf = calib_dir.join("misc_calibrations.yaml");
        let has_misc = misc_path.exists();
        let misc = if has_misc {
            MiscCalibration::parse(&read_text(&misc_path)?).map_err(|e| e.at(&misc_path))?
        } else {
            MiscCalibration::default()
        };
        Ok(Calibration {
            t_radar_lidar: read_matrix4(&calib_dir.join("T_radar_lidar.txt"))?,
            t_applanix_lidar: read_matrix4(&calib_dir.join("T_applanix_lidar.txt"))?,
            misc,
            has_misc,
        })
    }

    pub fn write(&self, calib_dir: &Path) -> Result<(), DatasetError> {
        write_matrix4(&calib_dir.join("T_radar_lidar.txt"), &self.t_radar_lidar)?;
        write_matrix4(&calib_dir.join("T_applanix_lidar.txt"), &self.t_applanix_lidar)?;
        write_bytes(&calib_dir.join("misc_calibrations.yaml"), self.misc.to_yaml().as_bytes())
    }

    /// `T_applanix_radar = T_applanix_lidar · T_radar_lidar⁻¹`, as pyboreas `get_Tas(.., "radar")`.
    pub fn t_applanix_radar(&self) -> DMat4 {
        self.t_applanix_lidar * se3::inverse(&self.t_radar_lidar)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_round_trip_and_errors() {
        let m = se3::se3_exp(&[0.1, -0.2, 0.21, 3.1, 0.01, 0.04]);
        let back = parse_matrix4(&format_matrix4(&m)).unwrap();
        assert!(se3::max_abs_diff4(&m, &back) < 1e-15);
        assert!(parse_matrix4("1 0 0 0\n0 1 0 0\n0 0 1 0\n").unwrap_err().to_string().contains("12 values"));
        assert!(parse_matrix4("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1").unwrap_err().to_string().contains("line 3"));
        assert!(parse_matrix4("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1").unwrap_err().to_string().contains("rigid"));
    }

    #[test]
    fn misc_yaml() {
        let m = MiscCalibration::parse("# Boreas-RT\nradar_offset: -0.25\nradar_doppler_beta: 0.0502\nother: [1, 2]\n")
            .unwrap();
        assert_eq!(m.radar_offset, -0.25);
        assert_eq!(m.radar_doppler_beta, 0.0502);
        assert_eq!(m.wheel_radius, 0.34);
        assert_eq!(MiscCalibration::parse(&m.to_yaml()).unwrap(), m);
        assert!(MiscCalibration::parse("radar_offset: abc").unwrap_err().to_string().contains("line 1"));
    }
}
