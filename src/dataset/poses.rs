//! Applanix ground-truth pose tables: `SEQ/applanix/<sensor>_poses.csv`.
//!
//! One row per sensor frame: `GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,roll,pitch,heading,
//! angvel_z,angvel_y,angvel_x`. The pose is `T_enu_sensor = [[C, (e, n, a)], [0, 1]]` with
//! `C = yawPitchRollToRot(heading, pitch, roll)`, exactly as pyboreas `get_transform` builds it.

use super::{DatasetError, FormatError, read_text, stamp_to_micros, write_bytes};
use crate::se3;
use glam::{DMat4, DVec3};
use std::fmt::Write as _;
use std::path::Path;

pub const HEADER: &str =
    "GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,roll,pitch,heading,angvel_z,angvel_y,angvel_x";
const COLUMNS: usize = 13;

/// One row of a pose table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRecord {
    /// Frame time in µs (rows stamped in ns are converted by digit count, as pyboreas does).
    pub time_us: i64,
    pub easting: f64,
    pub northing: f64,
    pub altitude: f64,
    /// Velocity in ENU, m/s.
    pub vel_enu: DVec3,
    pub roll: f64,
    pub pitch: f64,
    pub heading: f64,
    /// Angular velocity in the sensor frame, (x, y, z), rad/s (stored z, y, x in the file).
    pub angvel: DVec3,
}

impl PoseRecord {
    /// `T_enu_sensor`, as pyboreas `get_transform`.
    pub fn pose(&self) -> DMat4 {
        se3::from_rt(
            se3::yaw_pitch_roll_to_rot(self.heading, self.pitch, self.roll),
            DVec3::new(self.easting, self.northing, self.altitude),
        )
    }

    /// The record whose pose is `t_enu_sensor` (angles from pyboreas `rotToRollPitchYaw`).
    pub fn from_pose(time_us: i64, t_enu_sensor: &DMat4, vel_enu: DVec3, angvel: DVec3) -> PoseRecord {
        let (roll, pitch, heading) = se3::rot_to_roll_pitch_yaw(&se3::rotation(t_enu_sensor));
        let r = se3::translation(t_enu_sensor);
        PoseRecord { time_us, easting: r.x, northing: r.y, altitude: r.z, vel_enu, roll, pitch, heading, angvel }
    }

    /// Body velocity `[v; ω]` in the sensor frame, as pyboreas `Sensor.body_rate` (`v = Cᵀ v_enu`).
    pub fn body_velocity(&self) -> se3::Vec6 {
        let v = se3::rotation(&self.pose()).transpose() * self.vel_enu;
        se3::join(v, self.angvel)
    }

    fn parse(line: &str) -> Result<PoseRecord, String> {
        let fields: Vec<&str> = line.trim_end_matches('\r').split(',').map(str::trim).collect();
        if fields.len() != COLUMNS {
            return Err(format!("{} columns, expected {COLUMNS}", fields.len()));
        }
        let time_us = stamp_to_micros(fields[0]).ok_or_else(|| {
            format!("GPSTime {:?} is not a timestamp (integer µs or ns since 1970, years 2001–2286)", fields[0])
        })?;
        let mut v = [0.0; COLUMNS];
        for (i, f) in fields.iter().enumerate().skip(1) {
            let name = HEADER.split(',').nth(i).unwrap_or("?");
            v[i] = f.parse::<f64>().map_err(|_| format!("{name} {f:?} is not a number"))?;
            if !v[i].is_finite() {
                return Err(format!("{name} is {f}"));
            }
        }
        Ok(PoseRecord {
            time_us,
            easting: v[1],
            northing: v[2],
            altitude: v[3],
            vel_enu: DVec3::new(v[4], v[5], v[6]),
            roll: v[7],
            pitch: v[8],
            heading: v[9],
            angvel: DVec3::new(v[12], v[11], v[10]),
        })
    }
}

/// A sensor's pose table, sorted by time.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PoseTable {
    pub rows: Vec<PoseRecord>,
}

/// Cubic Hermite basis at `s` ∈ [0, 1]: weights of the start value, start slope·h, end value, end slope·h.
pub fn hermite_basis(s: f64) -> [f64; 4] {
    // Written as the callers always had it, so that results stay bit-identical.
    [
        2.0 * s.powi(3) - 3.0 * s * s + 1.0,
        s.powi(3) - 2.0 * s * s + s,
        -2.0 * s.powi(3) + 3.0 * s * s,
        s.powi(3) - s * s,
    ]
}

impl PoseTable {
    /// Parses the CSV text; rows must be strictly increasing in time.
    pub fn parse(text: &str) -> Result<PoseTable, FormatError> {
        let mut lines = text.lines().enumerate();
        match lines.next() {
            Some((_, h)) if h.trim_end_matches('\r').trim() == HEADER => {}
            Some((_, h)) => {
                return Err(FormatError::Line { line: 1, problem: format!("header is {h:?}, expected {HEADER:?}") });
            }
            None => return Err(FormatError::invalid("empty file, expected a header row")),
        }
        let mut rows: Vec<PoseRecord> = Vec::new();
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let rec = PoseRecord::parse(line).map_err(|problem| FormatError::Line { line: i + 1, problem })?;
            if let Some(prev) = rows.last()
                && rec.time_us <= prev.time_us
            {
                return Err(FormatError::Line {
                    line: i + 1,
                    problem: format!("non-monotonic time {} µs after {} µs", rec.time_us, prev.time_us),
                });
            }
            rows.push(rec);
        }
        Ok(PoseTable { rows })
    }

    /// The CSV text (µs stamps, shortest round-trip floats).
    pub fn to_csv(&self) -> String {
        let mut s = String::with_capacity(64 + self.rows.len() * 220);
        s.push_str(HEADER);
        s.push('\n');
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?}",
                r.time_us,
                r.easting,
                r.northing,
                r.altitude,
                r.vel_enu.x,
                r.vel_enu.y,
                r.vel_enu.z,
                r.roll,
                r.pitch,
                r.heading,
                r.angvel.z,
                r.angvel.y,
                r.angvel.x
            );
        }
        s
    }

    pub fn read(path: &Path) -> Result<PoseTable, DatasetError> {
        PoseTable::parse(&read_text(path)?).map_err(|e| e.at(path))
    }

    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_bytes(path, self.to_csv().as_bytes())
    }

    /// The row stamped exactly `time_us`.
    pub fn find(&self, time_us: i64) -> Option<&PoseRecord> {
        self.rows.binary_search_by_key(&time_us, |r| r.time_us).ok().map(|i| &self.rows[i])
    }

    /// `T_enu_sensor` at any time inside the table's span, interpolated on SE(3) between the bracketing rows.
    pub fn pose_at(&self, time_us: i64) -> Option<DMat4> {
        let first = self.rows.first()?;
        let last = self.rows.last()?;
        if time_us < first.time_us || time_us > last.time_us {
            return None;
        }
        let i = self.rows.partition_point(|r| r.time_us <= time_us);
        if i == 0 || self.rows[i - 1].time_us == time_us {
            return Some(self.rows[i.saturating_sub(1)].pose());
        }
        let (a, b) = (&self.rows[i - 1], &self.rows[i]);
        Some(se3::pose_at_time(a.time_us, &a.pose(), b.time_us, &b.pose(), time_us))
    }

    /// `T_enu_sensor` at `time_us` following the rows' velocities as well as their poses: cubic Hermite between
    /// the bracketing rows (positions in ENU with `vel_enu`, rotations on the earlier row's tangent space with the
    /// body rates `angvel`), constant body velocity from the end row outside the span. Motion that changes within
    /// a lidar sweep — suspension pitching at ~1 Hz — bends between rows, and the straight SE(3) interpolation of
    /// [`PoseTable::pose_at`] misses it by up to tenths of a degree. Rows without velocities (all zero) are
    /// interpolated linearly.
    pub fn pose_at_cubic(&self, time_us: i64) -> Option<DMat4> {
        let (first, last) = (self.rows.first()?, self.rows.last()?);
        let moving = |r: &PoseRecord| r.vel_enu != DVec3::ZERO || r.angvel != DVec3::ZERO;
        if time_us <= first.time_us || time_us >= last.time_us {
            let r = if time_us <= first.time_us { first } else { last };
            let dt = (time_us - r.time_us) as f64 * 1e-6;
            if !moving(r) {
                return self.pose_at_or_extrapolate(time_us);
            }
            return Some(r.pose() * se3::se3_exp(&r.body_velocity().map(|v| v * dt)));
        }
        let i = self.rows.partition_point(|r| r.time_us <= time_us);
        let (a, b) = (&self.rows[i - 1], &self.rows[i]);
        if !moving(a) || !moving(b) {
            return self.pose_at(time_us);
        }
        let h = (b.time_us - a.time_us) as f64 * 1e-6;
        let s = (time_us - a.time_us) as f64 * 1e-6 / h;
        let [h00, h10, h01, h11] = hermite_basis(s);
        let (pa, pb) = (a.pose(), b.pose());
        let position =
            se3::translation(&pa) * h00 + a.vel_enu * (h10 * h) + se3::translation(&pb) * h01 + b.vel_enu * (h11 * h);
        // C(t) = C_a·exp(φ(t)): φ(0) = 0, φ̇(0) = ω_a, φ(h) = φ_b, φ̇(h) = J_r(φ_b)⁻¹·ω_b.
        let c_a = se3::rotation(&pa);
        let phi_b = se3::so3_log(c_a.transpose() * se3::rotation(&pb));
        let rate_b = se3::so3_left_jacobian_inv(-phi_b) * b.angvel;
        let phi = a.angvel * (h10 * h) + phi_b * h01 + rate_b * (h11 * h);
        Some(se3::from_rt(c_a * se3::so3_exp(phi), position))
    }

    /// Like [`PoseTable::pose_at`], but extrapolates along the first or last two rows outside the span (the
    /// first azimuths of a scan precede the scan's stamp).
    pub fn pose_at_or_extrapolate(&self, time_us: i64) -> Option<DMat4> {
        if let Some(p) = self.pose_at(time_us) {
            return Some(p);
        }
        let n = self.rows.len();
        if n < 2 {
            return self.rows.first().map(|r| r.pose());
        }
        let (a, b) = if time_us < self.rows[0].time_us {
            (&self.rows[0], &self.rows[1])
        } else {
            (&self.rows[n - 2], &self.rows[n - 1])
        };
        Some(se3::pose_at_time(a.time_us, &a.pose(), b.time_us, &b.pose(), time_us))
    }

    /// Path length of the positions, m.
    pub fn distance_m(&self) -> f64 {
        self.rows
            .windows(2)
            .map(|w| {
                DVec3::new(w[1].easting - w[0].easting, w[1].northing - w[0].northing, w[1].altitude - w[0].altitude)
                    .length()
            })
            .sum()
    }

    /// First and last time, µs.
    pub fn span_us(&self) -> Option<(i64, i64)> {
        Some((self.rows.first()?.time_us, self.rows.last()?.time_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROWS: &str = "GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,roll,pitch,heading,angvel_z,angvel_y,angvel_x
1628184886518266,623425.5423358922,4848821.001065103,153.8522774607978,-0.0007490547842665253,0.0006796076110307553,-0.00045132016231723356,-0.010260319255352897,-0.019729407017131072,0.5777889820736111,0.00019610946384519714,-0.003005192489897175,-0.003739252572014723
1628184886621965,623425.542356438,4848821.001067123,153.85227901781514,7.91151664154597e-05,0.00014684325632755677,1.400261357870802e-05,-0.01025332496520659,-0.01979039040654735,0.5777628439202026,-0.001172443777352661,-0.007096065528455139,0.005173419712921752
";

    /// A sensor bobbing at 1.1 Hz (roll ±0.25°, heave ±2 cm) while driving and turning, sampled at 5 Hz with
    /// exact velocities: between rows the cubic interpolation follows it ~50× closer than the linear one.
    #[test]
    fn cubic_interpolation_follows_motion_between_rows() {
        let w = std::f64::consts::TAU * 1.1;
        let a = 0.25f64.to_radians();
        let truth = |t: f64| {
            let c = glam::DMat3::from_rotation_z(0.3 * t) * glam::DMat3::from_rotation_x(a * (w * t).sin());
            let p = DVec3::new(8.0 * t, 0.5 * t * t, 0.02 * (w * t).sin());
            se3::from_rt(c, p)
        };
        let row = |t: f64| {
            let e = 1e-6;
            let (m, p) = (truth(t - e), truth(t + e));
            let vel = (se3::translation(&p) - se3::translation(&m)) / (2.0 * e);
            let omega = se3::so3_log(se3::rotation(&m).transpose() * se3::rotation(&p)) / (2.0 * e);
            PoseRecord::from_pose((t * 1e6).round() as i64, &truth(t), vel, omega)
        };
        let table = PoseTable { rows: (0..6).map(|k| row(k as f64 * 0.2)).collect() };
        let err = |m: DMat4, t: f64| {
            let d = se3::inverse(&truth(t)) * m;
            (se3::so3_log(se3::rotation(&d)).length(), se3::translation(&d).length())
        };
        let (mut cubic, mut linear) = ((0f64, 0f64), (0f64, 0f64));
        for k in 0..100 {
            let t = 0.01 + k as f64 * 0.0099;
            let us = (t * 1e6).round() as i64;
            let t = us as f64 * 1e-6;
            let (c, l) = (err(table.pose_at_cubic(us).unwrap(), t), err(table.pose_at(us).unwrap(), t));
            cubic = (cubic.0.max(c.0), cubic.1.max(c.1));
            linear = (linear.0.max(l.0), linear.1.max(l.1));
        }
        assert!(linear.0 > 0.02f64.to_radians(), "linear rotation error {:.4}°", linear.0.to_degrees());
        assert!(
            cubic.0 < linear.0 / 20.0,
            "rotation: cubic {:.5}°, linear {:.5}°",
            cubic.0.to_degrees(),
            linear.0.to_degrees()
        );
        assert!(cubic.1 < linear.1 / 20.0, "position: cubic {:.5} m, linear {:.5} m", cubic.1, linear.1);
        // At the rows the cubic is the row; just past the end it follows the last row's velocity.
        assert!(err(table.pose_at_cubic(400_000).unwrap(), 0.4).0 < 1e-9);
        let past = err(table.pose_at_cubic(1_050_000).unwrap(), 1.05);
        assert!(past.0 < 0.02f64.to_radians() && past.1 < 5e-3, "{past:?}");
    }

    #[test]
    fn parses_round_trips_and_interpolates() {
        let t = PoseTable::parse(ROWS).unwrap();
        assert_eq!(t.rows.len(), 2);
        assert_eq!(t.rows[0].angvel.x, -0.003739252572014723);
        assert_eq!(PoseTable::parse(&t.to_csv()).unwrap(), t);
        let mid = t.pose_at((t.rows[0].time_us + t.rows[1].time_us) / 2).unwrap();
        assert!(se3::is_rigid(&mid, 1e-12));
        assert!(t.pose_at(t.rows[0].time_us - 1).is_none());
        assert_eq!(t.pose_at(t.rows[1].time_us).unwrap(), t.rows[1].pose());
        // from_pose inverts pose().
        let r = t.rows[0];
        let back = PoseRecord::from_pose(r.time_us, &r.pose(), r.vel_enu, r.angvel);
        assert!(se3::max_abs_diff4(&back.pose(), &r.pose()) < 1e-12);
    }

    #[test]
    fn rejects_bad_rows() {
        let bad_header = ROWS.replacen("GPSTime", "Time", 1);
        assert!(matches!(PoseTable::parse(&bad_header), Err(FormatError::Line { line: 1, .. })));
        let nan = ROWS.replacen("153.8522774607978", "nan", 1);
        let e = PoseTable::parse(&nan).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("altitude is nan"), "{e}");
        let short = ROWS.replacen(",-0.003739252572014723", "", 1);
        assert!(PoseTable::parse(&short).unwrap_err().to_string().contains("12 columns"));
        let mut lines: Vec<&str> = ROWS.lines().collect();
        lines.swap(1, 2);
        let e = PoseTable::parse(&lines.join("\n")).unwrap_err().to_string();
        assert!(e.contains("line 3: non-monotonic"), "{e}");
    }
}
