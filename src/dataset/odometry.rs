//! Radar odometry per radar frame, as `drlisa odometry` writes it (`<sequence>.csv`) and the simulator writes its
//! synthetic odometry ([`crate::sim::SYNTHETIC_ODOMETRY`]).
//!
//! ```text
//! time_us,x,y,yaw,vx,vy,omega
//! ```
//! One row per radar frame, stamped like the frame's PNG. `(x, y, yaw)` is the SE(2) pose of the radar frame at
//! that scan in the odometry frame (the radar frame of the first row; m, m, rad); `(vx, vy, omega)` is the radar's
//! body velocity in its own frame (m/s, m/s, rad/s), used for motion within a scan. z, roll and pitch are not
//! observed by a planar radar odometry and are not in the file. Any odometry source can write this format.

use super::{DatasetError, FormatError, read_text, write_bytes};
use crate::se3::{self, Vec6};
use glam::{DMat3, DMat4, DVec3};
use std::fmt::Write as _;
use std::path::Path;

pub const HEADER: &str = "time_us,x,y,yaw,vx,vy,omega";

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryRecord {
    pub time_us: i64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
}

impl OdometryRecord {
    /// The planar pose as an SE(3) transform `T_odom_radar`.
    pub fn pose(&self) -> DMat4 {
        se3::from_rt(DMat3::from_rotation_z(self.yaw), DVec3::new(self.x, self.y, 0.0))
    }

    /// Body velocity `[v; ω]` in the radar frame (z, roll and pitch rates zero).
    pub fn body_velocity(&self) -> Vec6 {
        [self.vx, self.vy, 0.0, 0.0, 0.0, self.omega]
    }
}

#[derive(Clone, Debug, PartialEq, Default)]
pub struct Odometry {
    pub rows: Vec<OdometryRecord>,
}

impl Odometry {
    pub fn parse(text: &str) -> Result<Odometry, FormatError> {
        let mut lines = text.lines().enumerate();
        match lines.next() {
            Some((_, h)) if h.trim() == HEADER => {}
            Some((_, h)) => {
                return Err(FormatError::Line { line: 1, problem: format!("header is {h:?}, expected {HEADER:?}") });
            }
            None => return Err(FormatError::invalid("empty file, expected a header row")),
        }
        let mut rows: Vec<OdometryRecord> = Vec::new();
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let err = |problem: String| FormatError::Line { line: i + 1, problem };
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != 7 {
                return Err(err(format!("{} columns, expected 7", f.len())));
            }
            let time_us: i64 = f[0].parse().map_err(|_| err(format!("time_us {:?} is not an integer", f[0])))?;
            let mut v = [0.0f64; 6];
            for k in 0..6 {
                let name = HEADER.split(',').nth(k + 1).unwrap_or("?");
                v[k] = f[k + 1].parse().map_err(|_| err(format!("{name} {:?} is not a number", f[k + 1])))?;
                if !v[k].is_finite() {
                    return Err(err(format!("{name} is {}", f[k + 1])));
                }
            }
            if let Some(prev) = rows.last()
                && time_us <= prev.time_us
            {
                return Err(err(format!("non-monotonic time {time_us} µs after {} µs", prev.time_us)));
            }
            rows.push(OdometryRecord { time_us, x: v[0], y: v[1], yaw: v[2], vx: v[3], vy: v[4], omega: v[5] });
        }
        Ok(Odometry { rows })
    }

    pub fn to_csv(&self) -> String {
        let mut s = String::from(HEADER);
        s.push('\n');
        for r in &self.rows {
            let _ = writeln!(s, "{},{:?},{:?},{:?},{:?},{:?},{:?}", r.time_us, r.x, r.y, r.yaw, r.vx, r.vy, r.omega);
        }
        s
    }

    pub fn read(path: &Path) -> Result<Odometry, DatasetError> {
        Odometry::parse(&read_text(path)?).map_err(|e| e.at(path))
    }

    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_bytes(path, self.to_csv().as_bytes())
    }

    /// The row stamped exactly `time_us`.
    pub fn find(&self, time_us: i64) -> Option<&OdometryRecord> {
        self.rows.binary_search_by_key(&time_us, |r| r.time_us).ok().map(|i| &self.rows[i])
    }

    /// Motion from row `a` to row `b`: `T_radar(a)_radar(b)`.
    pub fn delta(&self, a: usize, b: usize) -> DMat4 {
        se3::inverse(&self.rows[a].pose()) * self.rows[b].pose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let o = Odometry {
            rows: (0..4)
                .map(|k| OdometryRecord {
                    time_us: 1000 + k * 250_000,
                    x: k as f64 * 2.5,
                    y: 0.1 * k as f64,
                    yaw: 0.01 * k as f64,
                    vx: 10.0,
                    vy: 0.2,
                    omega: 0.04,
                })
                .collect(),
        };
        assert_eq!(Odometry::parse(&o.to_csv()).unwrap(), o);
        let d = o.delta(1, 2);
        assert!((se3::translation(&d).length() - (2.5f64.powi(2) + 0.01).sqrt()).abs() < 1e-12);
        let bad = o.to_csv().replacen("10.0", "inf", 1);
        assert!(Odometry::parse(&bad).unwrap_err().to_string().contains("vx is inf"));
        assert!(Odometry::parse("time,x\n").unwrap_err().to_string().contains("header"));
    }
}
