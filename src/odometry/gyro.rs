//! The yaw-rate gyro: `imu/dmu_imu.csv` as Boreas-RT ships its DMU41 (header `time,wx,wy,wz,ax,ay,az`, one row
//! per sample, the stamp in ns, angular rates in rad/s and specific force in m/s² in the DMU's frame), rotated into
//! the radar frame with `calib/T_applanix_dmu.txt` and the radar/applanix calibration. Only the rate about the
//! radar's z axis is used.
//!
//! Rows with a non-finite value are skipped and leave a gap; a sweep whose span the samples do not cover without
//! a gap longer than the configured limit is registered without the gyro and flagged.

use crate::dataset::{DatasetError, FormatError, Sequence, calib, stamp_to_micros};
use crate::se3;
use glam::DVec3;
use std::path::{Path, PathBuf};

pub const RELATIVE_PATH: &str = "imu/dmu_imu.csv";
pub const CALIB_PATH: &str = "calib/T_applanix_dmu.txt";
pub const HEADER: &str = "time,wx,wy,wz,ax,ay,az";

/// Yaw rates about the radar's z axis.
#[derive(Clone, Debug, Default)]
pub struct Gyro {
    pub path: PathBuf,
    pub times_us: Vec<i64>,
    pub yaw_rate: Vec<f64>,
    /// Rows skipped for a non-finite value.
    pub skipped_rows: usize,
}

impl Gyro {
    /// The sequence's gyro, if it has one; an error names the file when it is there but unreadable.
    pub fn for_sequence(seq: &Sequence) -> Result<Option<Gyro>, DatasetError> {
        let path = seq.root.join(RELATIVE_PATH);
        if !path.exists() {
            return Ok(None);
        }
        let calib_path = seq.root.join(CALIB_PATH);
        if !calib_path.exists() {
            return Err(DatasetError::Missing {
                path: calib_path,
                what: "the DMU's calibration, needed to use its gyro",
            });
        }
        let t_applanix_dmu = calib::read_matrix4(&calib_path)?;
        let t_radar_applanix = seq.calib.t_radar_lidar * se3::inverse(&seq.calib.t_applanix_lidar);
        let c_radar_dmu = se3::rotation(&(t_radar_applanix * t_applanix_dmu));
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
        let mut g = Gyro::parse(&text, &|w| (c_radar_dmu * w).z).map_err(|e| e.at(&path))?;
        g.path = path;
        Ok(Some(g))
    }

    /// Parses the CSV; `yaw_of` maps a DMU-frame rate vector to the radar's yaw rate.
    pub fn parse(text: &str, yaw_of: &dyn Fn(DVec3) -> f64) -> Result<Gyro, FormatError> {
        let mut lines = text.lines().enumerate();
        match lines.next() {
            Some((_, h)) if h.trim() == HEADER => {}
            Some((_, h)) => {
                return Err(FormatError::Line { line: 1, problem: format!("header is {h:?}, expected {HEADER:?}") });
            }
            None => return Err(FormatError::invalid("empty file, expected a header row")),
        }
        let mut g = Gyro::default();
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let err = |problem: String| FormatError::Line { line: i + 1, problem };
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != 7 {
                return Err(err(format!("{} columns, expected 7", f.len())));
            }
            let t = stamp_to_micros(f[0]).ok_or_else(|| err(format!("time {:?} is not a timestamp", f[0])))?;
            let mut w = [0.0f64; 3];
            for k in 0..3 {
                w[k] = f[k + 1].parse().map_err(|_| err(format!("{:?} is not a number", f[k + 1])))?;
            }
            if !w.iter().all(|v| v.is_finite()) {
                g.skipped_rows += 1;
                continue;
            }
            if let Some(&prev) = g.times_us.last()
                && t <= prev
            {
                return Err(err(format!("time {t} µs is not after the previous row's {prev} µs")));
            }
            g.times_us.push(t);
            g.yaw_rate.push(yaw_of(DVec3::from_array(w)));
        }
        if g.times_us.len() < 2 {
            return Err(FormatError::invalid(format!("{} usable samples; a gyro needs at least 2", g.times_us.len())));
        }
        Ok(g)
    }

    /// Whether samples cover `[a, b]` (µs) with no gap over `max_gap_us`.
    pub fn covers(&self, a: i64, b: i64, max_gap_us: i64) -> bool {
        let t = &self.times_us;
        let (Some(&first), Some(&last)) = (t.first(), t.last()) else { return false };
        if first > a || last < b {
            return false;
        }
        let i = t.partition_point(|&x| x <= a).saturating_sub(1);
        let j = t.partition_point(|&x| x < b).min(t.len() - 1);
        t[i..=j].windows(2).all(|w| w[1] - w[0] <= max_gap_us)
    }

    /// The yaw rate at `t` (µs), linear between samples, held beyond the ends.
    pub fn rate_at(&self, t: i64) -> f64 {
        let ts = &self.times_us;
        let j = ts.partition_point(|&x| x < t);
        if j == 0 {
            return self.yaw_rate[0];
        }
        if j >= ts.len() {
            return self.yaw_rate[ts.len() - 1];
        }
        let (t0, t1) = (ts[j - 1], ts[j]);
        let u = (t - t0) as f64 / (t1 - t0) as f64;
        self.yaw_rate[j - 1] * (1.0 - u) + self.yaw_rate[j] * u
    }

    /// The mean rate of the samples in `[a, b]`, if any.
    pub fn mean(&self, a: i64, b: i64) -> Option<f64> {
        let i = self.times_us.partition_point(|&x| x < a);
        let j = self.times_us.partition_point(|&x| x <= b);
        (j > i).then(|| self.yaw_rate[i..j].iter().sum::<f64>() / (j - i) as f64)
    }
}

/// Writes a gyro file in the layout [`Gyro::for_sequence`] reads: `rows` of `(t_us, ω, specific force)`.
pub fn write(path: &Path, rows: &[(i64, DVec3, DVec3)]) -> Result<(), DatasetError> {
    use std::fmt::Write as _;
    let mut s = String::from(HEADER);
    s.push('\n');
    for (t, w, a) in rows {
        let _ = writeln!(s, "{}000,{:?},{:?},{:?},{:?},{:?},{:?}", t, w.x, w.y, w.z, a.x, a.y, a.z);
    }
    crate::dataset::write_bytes(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_gaps_and_errors() {
        let text = format!(
            "{HEADER}\n1733300000000000000,0,0,0.1,0,0,9.8\n1733300000005000000,NaN,0,0.1,0,0,9.8\n\
             1733300000010000000,0,0,0.3,0,0,9.8\n"
        );
        let g = Gyro::parse(&text, &|w| -w.z).unwrap();
        assert_eq!(g.times_us, vec![1733300000000000, 1733300000010000]);
        assert_eq!(g.skipped_rows, 1);
        assert!((g.rate_at(1733300000005000) + 0.2).abs() < 1e-12);
        assert!(g.covers(1733300000000000, 1733300000010000, 10_000));
        assert!(!g.covers(1733300000000000, 1733300000010000, 5_000));
        let bad = text.replace("0.3", "x");
        assert!(Gyro::parse(&bad, &|w| w.z).unwrap_err().to_string().contains("line 4"));
        let back = text.replace("1733300000010000000", "1733300000000000000");
        assert!(Gyro::parse(&back, &|w| w.z).unwrap_err().to_string().contains("not after"));
    }
}
