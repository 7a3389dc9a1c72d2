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
