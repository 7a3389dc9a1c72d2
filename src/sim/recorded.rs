//! Following a recorded trajectory (`drlisa simulate --trajectory POSES.csv`): the road is laid along the
//! recorded path and the vehicle drives it with the recorded speed profile — stops, accelerations and turns of a
//! real drive — while the world around the road is generated for the chosen route as usual.
//!
//! The path is the file's easting/northing over the simulated span (plus a lead-in and a run-out so the world
//! extends beyond what the sensors see), moved back from the sensor to the vehicle's origin and then left by the
//! lane offset, so that a vehicle driving the lane retraces the recording. Altitude, roll and pitch come from the
//! generated terrain, not from the file; headings follow the path.

use super::world::Road;
use crate::dataset::PoseTable;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where the simulated drive comes from. Serialized into `sim.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectorySource {
    /// A Boreas applanix pose CSV (`applanix/radar_poses.csv`, `lidar_poses.csv`; µs or ns stamps).
    pub path: PathBuf,
    /// Seconds into the recording where the simulated drive starts.
    pub start_s: f64,
}

/// Road before the drive's start and after its end, m (the sensors look ≈ 120 m ahead; objects are placed
/// along the whole road).
const LEAD_M: f64 = 60.0;
/// Spacing of the road's centreline samples, m. Finer than a generated road's metre: [`Road::at`]'s tangent
/// leads the position by half a sample, a heading error of step/(2R) that a generated road's radii (≥ 20 m) keep
/// below 1.5° but a recording's intersection turns (R ≈ 4 m) made 7°.
const STEP_M: f64 = 0.1;
/// Spacing in time of the densified recording, µs.
const DENSE_US: i64 = 20_000;
/// Shortest road worth generating a world along, m.
const MIN_ROAD_M: f64 = 10.0;

/// The recorded path as a road and the arc length along it over time.
#[derive(Clone, Debug)]
pub struct RecordedPath {
    /// Centreline: the vehicle's recorded path moved left by the lane offset; its arc length is the path's.
    pub road: Road,
    /// `(t s from the drive's start, arc length m)` every 20 ms of the recording, from just before the start
    /// to just after the end.
    profile: Vec<(f64, f64)>,
    /// ENU position (easting, northing, altitude) of the recording where the road starts: the simulated
    /// world's local origin, so that simulated poses lie where the recording's did.
    pub enu_origin: [f64; 3],
    /// Recorded distance driven over the simulated span, m.
    pub distance_m: f64,
}

impl RecordedPath {
    /// The part of `table` from `start_s` seconds into it lasting `duration_s`, for a vehicle driving
    /// `lane_offset_m` off the centreline (positive left) on a road of `half_width` m, whose sensor sits
    /// `sensor_forward_m` ahead of the vehicle's origin. Errors say what the recording lacks.
    pub fn from_table(
        table: &PoseTable,
        start_s: f64,
        duration_s: f64,
        lane_offset_m: f64,
        half_width: f64,
        sensor_forward_m: f64,
    ) -> Result<RecordedPath, String> {
        let rows = &table.rows;
        if rows.len() < 2 {
            return Err(format!("{} pose rows; following a trajectory needs at least 2", rows.len()));
        }
        if let Some((i, _)) = rows
            .iter()
            .enumerate()
            .find(|(_, r)| ![r.easting, r.northing, r.altitude, r.heading].iter().all(|v| v.is_finite()))
        {
            return Err(format!("row {} (time {} µs): position or heading is not finite", i + 2, rows[i].time_us));
        }
        if !(start_s.is_finite() && start_s >= 0.0) {
            return Err(format!("start {start_s} s: expected a time ≥ 0 s into the recording"));
        }
        let t_first = rows[0].time_us;
        let span_s = (rows[rows.len() - 1].time_us - t_first) as f64 * 1e-6;
        if start_s + duration_s > span_s {
            return Err(format!(
                "the recording spans {span_s:.1} s; {duration_s:.1} s of drive from {start_s:.1} s into it would end \
                 {:.1} s after its last row",
                start_s + duration_s - span_s
            ));
        }
        // Between rows the path is a cubic Hermite curve whose tangents are the central differences of the rows'
        // positions (Catmull–Rom): straight lines between 4 Hz rows turn the heading in steps at every row, and
        // the rows' own velocities do not fit their positions closely enough (Boreas' are not the sensor's: a
        // Hermite curve on them swings the yaw rate by ±0.2 rad/s at the row rate in a turn).
        let t_last = rows[rows.len() - 1].time_us;
        let mut times: Vec<i64> = (0..).map(|k| t_first + k * DENSE_US).take_while(|&t| t < t_last).collect();
        times.push(t_last);
        let t_of = |i: usize| (times[i] - t_first) as f64 * 1e-6 - start_s;
        let at_row = |i: usize| DVec3::new(rows[i].easting, rows[i].northing, rows[i].altitude);
        let secs = |i: usize| (rows[i].time_us - t_first) as f64 * 1e-6;
        let slope = |i: usize| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(rows.len() - 1));
            (at_row(b) - at_row(a)) / (secs(b) - secs(a))
        };
        let positions: Vec<DVec3> = times
            .iter()
            .map(|&t| {
                let ts = (t - t_first) as f64 * 1e-6;
                let i = rows.partition_point(|r| r.time_us <= t).clamp(1, rows.len() - 1);
                let h = secs(i) - secs(i - 1);
                let u = ((ts - secs(i - 1)) / h).clamp(0.0, 1.0);
                let [h00, h10, h01, h11] = crate::dataset::poses::hermite_basis(u);
                at_row(i - 1) * h00 + slope(i - 1) * (h10 * h) + at_row(i) * h01 + slope(i) * (h11 * h)
            })
            .collect();
        let sensor: Vec<DVec2> = positions.iter().map(|p| p.truncate()).collect();
        let count = times.len();
        let mut arc = vec![0.0; count];
        for i in 1..count {
            arc[i] = arc[i - 1] + sensor[i].distance(sensor[i - 1]);
        }
        // Index of the first sample at or after t s from the drive's start.
        let index_at = |t: f64| times.partition_point(|&u| ((u - t_first) as f64 * 1e-6 - start_s) < t);
        let arc_at = |t: f64| -> f64 {
            let i = index_at(t).clamp(1, count - 1);
            let (t0, t1) = (t_of(i - 1), t_of(i));
            let u = if t1 > t0 { ((t - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 1.0 };
            arc[i - 1] + (arc[i] - arc[i - 1]) * u
        };
        let (s_start, s_end) = (arc_at(0.0), arc_at(duration_s));
        let distance_m = s_end - s_start;
        let (s_lo, s_hi) = ((s_start - LEAD_M).max(0.0), (s_end + LEAD_M).min(arc[count - 1]));
        if s_hi - s_lo < MIN_ROAD_M {
            return Err(format!(
                "the recording moves {:.1} m around the simulated span; a road needs at least {MIN_ROAD_M} m",
                s_hi - s_lo
            ));
        }
        // Position at arc length s (linear between rows; rows where the vehicle stood share one arc length).
        let at_arc = |s: f64| -> DVec2 {
            let i = arc.partition_point(|&a| a < s).clamp(1, count - 1);
            let (a0, a1) = (arc[i - 1], arc[i]);
            let u = if a1 > a0 { ((s - a0) / (a1 - a0)).clamp(0.0, 1.0) } else { 1.0 };
            sensor[i - 1] + (sensor[i] - sensor[i - 1]) * u
        };
        // The vehicle's origin (the rear axle) trails the sensor like a trailer its hitch: it moves along its
        // heading, which points at the sensor `sensor_forward_m` ahead. Taking the sensor path's tangent as the
        // heading instead turned the body by the side-slip of a point ahead of the axle, atan(L·ω/v): 8° in a
        // tight turn of the Boreas recording.
        let fine = 0.1;
        let m = ((s_hi - s_lo) / fine).floor() as usize + 1;
        let ahead = |k: usize| at_arc(s_lo + k as f64 * fine);
        let start_dir = (ahead(10.min(m - 1)) - ahead(0)).try_normalize().unwrap_or(DVec2::X);
        let mut axle = ahead(0) - start_dir * sensor_forward_m;
        let mut vehicle = Vec::with_capacity(m);
        for k in 0..m {
            let p = ahead(k);
            let dir = (p - axle).try_normalize().unwrap_or(start_dir);
            axle = p - dir * sensor_forward_m;
            vehicle.push(axle);
        }
        // Resampled at STEP_M of the vehicle path's own arc length, then moved left by the lane offset.
        let mut v_arc = vec![0.0; m];
        for k in 1..m {
            v_arc[k] = v_arc[k - 1] + vehicle[k].distance(vehicle[k - 1]);
        }
        let n = (v_arc[m - 1] / STEP_M).floor() as usize + 1;
        let samples: Vec<DVec2> = (0..n)
            .map(|j| {
                let s = j as f64 * STEP_M;
                let k = v_arc.partition_point(|&a| a < s).clamp(1, m - 1);
                let (a0, a1) = (v_arc[k - 1], v_arc[k]);
                let u = if a1 > a0 { ((s - a0) / (a1 - a0)).clamp(0.0, 1.0) } else { 1.0 };
                vehicle[k - 1] + (vehicle[k] - vehicle[k - 1]) * u
            })
            .collect();
        // Direction of travel over ±0.5 m: the path is smooth already, and a wide chord would tilt the lane
        // offset's normal where the curvature changes (±3 m swung the yaw rate by 0.15 rad/s in 50 ms in the
        // fixture's intersection turn).
        let w = (0.5 / STEP_M) as usize;
        let tangent = |k: usize| -> DVec2 {
            let (a, b) = (k.saturating_sub(w), (k + w).min(n - 1));
            (samples[b] - samples[a]).try_normalize().unwrap_or(DVec2::X)
        };
        let points: Vec<[f64; 2]> = (0..n)
            .map(|k| {
                let t = tangent(k);
                (samples[k] - DVec2::new(-t.y, t.x) * lane_offset_m).to_array()
            })
            .collect();
        let origin = DVec2::from(points[0]);
        let points = points.iter().map(|p| (DVec2::from(*p) - origin).to_array()).collect();
        let first = index_at(0.0).min(count - 1);
        let altitude = positions[first].z;
        // Samples from one before the start to one after the end, so that interpolation covers the whole span.
        let from = first.saturating_sub(1);
        let to = index_at(duration_s).min(count - 1);
        // The recording's arc length is the sensor's; the road's is the vehicle's (they differ in turns).
        let vehicle_arc = |sensor_arc: f64| {
            let f = ((sensor_arc - s_lo) / fine).clamp(0.0, (m - 1) as f64);
            let k = (f.floor() as usize).min(m.saturating_sub(2));
            let u = f - k as f64;
            if m < 2 { v_arc[0] } else { v_arc[k] + (v_arc[k + 1] - v_arc[k]) * u }
        };
        let profile = (from..=to).map(|i| (t_of(i), vehicle_arc(arc[i]))).collect();
        Ok(RecordedPath {
            road: Road { points, step: STEP_M, half_width },
            profile,
            enu_origin: [origin.x, origin.y, altitude],
            distance_m,
        })
    }

    /// Arc length along the road at `t_s` seconds after the drive's start (linear between recorded rows).
    pub fn arc_length(&self, t_s: f64) -> f64 {
        let p = &self.profile;
        let i = p.partition_point(|&(t, _)| t < t_s).clamp(1, p.len() - 1);
        let ((t0, s0), (t1, s1)) = (p[i - 1], p[i]);
        let u = if t1 > t0 { ((t_s - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 1.0 };
        s0 + (s1 - s0) * u
    }
}
