//! Localization result files, as pyboreas `read_traj_file2` and `eval_local` read them: one space-separated row
//! per radar frame, `radar_µs lidar_ref_µs T_s1_s2[3×4 row-major] [6×6 inverse covariance, row-major]`, where
//! s1 is the lidar frame of the reference (teach) vertex and s2 the radar frame of the repeat scan.

use super::{DatasetError, FormatError, read_text, write_bytes};
use crate::se3::{self, Mat6};
use glam::DMat4;
use std::fmt::Write as _;
use std::path::Path;

/// One localized frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultRow {
    /// Stamp of the repeat radar frame, µs.
    pub radar_us: i64,
    /// Stamp of the reference lidar frame (the submap vertex), µs.
    pub ref_lidar_us: i64,
    /// Pose of the radar frame in the reference lidar frame.
    pub t_s1_s2: DMat4,
    /// Inverse covariance of the estimate, in the same left-perturbation coordinates `[ρ; φ]`.
    pub inv_cov: Option<Mat6>,
}

/// The rows of one result file, in file order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LocalizationResults {
    pub rows: Vec<ResultRow>,
}

impl LocalizationResults {
    /// Parses the text. Either every row carries a covariance or none does.
    pub fn parse(text: &str) -> Result<LocalizationResults, FormatError> {
        let mut rows = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.is_empty() {
                continue;
            }
            let err = |problem: String| FormatError::Line { line: i + 1, problem };
            if fields.len() != 14 && fields.len() != 50 {
                return Err(err(format!(
                    "{} fields, expected 14 (pose) or 50 (pose + 6×6 inverse covariance)",
                    fields.len()
                )));
            }
            let radar_us: i64 =
                fields[0].parse().map_err(|_| err(format!("radar time {:?} is not an integer", fields[0])))?;
            let ref_lidar_us: i64 =
                fields[1].parse().map_err(|_| err(format!("reference time {:?} is not an integer", fields[1])))?;
            let values: Result<Vec<f64>, _> = fields[2..].iter().map(|f| f.parse::<f64>()).collect();
            let values = values.map_err(|_| err("a pose or covariance value is not a number".into()))?;
            if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                return Err(err(format!("value {} is {}", k + 2, values[k])));
            }
            let t = se3::rows4([
                [values[0], values[1], values[2], values[3]],
                [values[4], values[5], values[6], values[7]],
                [values[8], values[9], values[10], values[11]],
                [0.0, 0.0, 0.0, 1.0],
            ]);
            if !se3::is_rigid(&t, 1e-6) {
                return Err(err("T_s1_s2 is not a rigid transform".into()));
            }
            let inv_cov = (values.len() == 48)
                .then(|| Mat6(std::array::from_fn(|r| std::array::from_fn(|c| values[12 + 6 * r + c]))));
            if let Some(prev) = rows.last() {
                let prev: &ResultRow = prev;
                if prev.inv_cov.is_some() != inv_cov.is_some() {
                    return Err(err("some rows have a covariance and some do not".into()));
                }
            }
            rows.push(ResultRow { radar_us, ref_lidar_us, t_s1_s2: t, inv_cov });
        }
        Ok(LocalizationResults { rows })
    }

    /// The file text (shortest round-trip floats).
    pub fn to_text(&self) -> String {
        let mut s = String::with_capacity(self.rows.len() * 400);
        for r in &self.rows {
            let _ = write!(s, "{} {}", r.radar_us, r.ref_lidar_us);
            for row in se3::to_rows4(&r.t_s1_s2).iter().take(3) {
                for v in row {
                    let _ = write!(s, " {v:?}");
                }
            }
            if let Some(c) = &r.inv_cov {
                for v in c.0.iter().flatten() {
                    let _ = write!(s, " {v:?}");
                }
            }
            s.push('\n');
        }
        s
    }

    pub fn read(path: &Path) -> Result<LocalizationResults, DatasetError> {
        LocalizationResults::parse(&read_text(path)?).map_err(|e| e.at(path))
    }

    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        if self.rows.windows(2).any(|w| w[0].inv_cov.is_some() != w[1].inv_cov.is_some()) {
            return Err(FormatError::invalid("some rows have a covariance and some do not").at(path));
        }
        write_bytes(path, self.to_text().as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_and_without_covariance() {
        let mut res = LocalizationResults { rows: vec![] };
        for k in 0..3 {
            res.rows.push(ResultRow {
                radar_us: 1_733_300_000_000_000 + k * 250_000,
                ref_lidar_us: 1_733_200_000_000_000 + k,
                t_s1_s2: se3::se3_exp(&[0.1 * k as f64, 1.0, -0.3, 0.01, 0.02, 3.0]),
                inv_cov: None,
            });
        }
        assert_eq!(LocalizationResults::parse(&res.to_text()).unwrap(), res);
        for r in &mut res.rows {
            r.inv_cov = Some(Mat6::identity() * 4.0);
        }
        assert_eq!(LocalizationResults::parse(&res.to_text()).unwrap(), res);
        let mixed = res.to_text() + "5 6 1 0 0 0 0 1 0 0 0 0 1 0\n";
        assert!(LocalizationResults::parse(&mixed).unwrap_err().to_string().contains("some rows"));
        assert!(LocalizationResults::parse("1 2 3").unwrap_err().to_string().contains("3 fields"));
    }
}
