//! Odometry drift as pyboreas' odometry evaluation computes it for a radar result (`eval_odom(pred, gt,
//! radar=True)`): KITTI-style relative errors over path segments of 100–800 m.
//!
//! Per sequence (a `<seq>.txt` in the prediction folder; a suffix after the first `_` is ignored to find the
//! ground truth, as pyboreas does):
//! - ground truth from `<gt>/<seq>/applanix/radar_poses.csv` made planar: x, y kept, z 0, roll and pitch rounded
//!   to multiples of π, yaw kept; `T_gt = inv(T_enu_radar)`;
//! - predictions `T_rk_r0` (3×4 rows), with pyboreas' `enforce_orthog`, matched to the ground truth by row
//!   index (extra prediction rows dropped);
//! - segments start every 4th frame; for each length L the segment ends at the first frame more than L metres of
//!   ground-truth path further; `E = ΔT_gt · ΔT_pred⁻¹` with `ΔT = T_last · T_first⁻¹`; translation error `‖E_t‖/L`,
//!   rotation error `acos((tr C_E − 1)/2)/L`;
//! - the sequence's drift is the mean over its segments (% and °/m); the overall drift the mean over sequences.
//!
//! pyboreas also averages per segment length and divides by zero for a sequence shorter than 800 m; here a
//! length with no segment is simply absent, which leaves the means above unchanged.

use super::EvalError;
use crate::dataset::{DatasetError, FormatError, PoseTable, read_text};
use crate::se3;
use glam::{DMat4, DVec3, DVec4};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// pyboreas' segment lengths, m.
pub const SEGMENT_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
/// Segments start every this many frames (pyboreas' step for radar, "every 4 frames should be 1 second").
pub const STEP: usize = 4;

#[derive(Clone, Debug, Serialize)]
pub struct SequenceDrift {
    pub sequence: String,
    pub frames: usize,
    pub segments: usize,
    /// Mean translation error, % of the segment length.
    pub translation_pct: f64,
    /// Mean rotation error, degrees per 100 m.
    pub rotation_deg_per_100m: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct DriftReport {
    pub sequences: Vec<SequenceDrift>,
    pub translation_pct: f64,
    pub rotation_deg_per_100m: f64,
}

/// pyboreas `enforce_orthog` (3-D): rebuild the rotation from its last two columns when its determinant is off.
fn enforce_orthog(mut t: DMat4) -> DMat4 {
    if (se3::rotation(&t).determinant() - 1.0).abs() < 1e-10 {
        return t;
    }
    let c1 = t.y_axis.truncate().normalize();
    let c2 = t.z_axis.truncate().normalize();
    let c0 = c1.cross(c2);
    let c1 = c2.cross(c0);
    t.x_axis = c0.extend(0.0);
    t.y_axis = c1.extend(0.0);
    t.z_axis = c2.extend(0.0);
    t
}

/// Reads a pyboreas odometry file: per row a µs stamp and the 3×4 top of `T_rk_r0`.
pub fn read_prediction(path: &Path) -> Result<Vec<(i64, DMat4)>, DatasetError> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let err = |p: String| FormatError::Line { line: i + 1, problem: p }.at(path);
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 13 {
            return Err(err(format!("{} fields, expected a stamp and 12 numbers", f.len())));
        }
        let t: i64 = f[0].parse().map_err(|_| err(format!("stamp {:?} is not an integer", f[0])))?;
        let mut v = [0.0f64; 12];
        for k in 0..12 {
            v[k] = f[k + 1].parse().map_err(|_| err(format!("{:?} is not a number", f[k + 1])))?;
            if !v[k].is_finite() {
                return Err(err(format!("value {} is {}", k + 1, f[k + 1])));
            }
        }
        let m = se3::rows4([
            [v[0], v[1], v[2], v[3]],
            [v[4], v[5], v[6], v[7]],
            [v[8], v[9], v[10], v[11]],
            [0.0, 0.0, 0.0, 1.0],
        ]);
        rows.push((t, enforce_orthog(m)));
    }
    Ok(rows)
}

/// The planar ground truth `T_radar_enu` per radar frame, as pyboreas reads it with `dim = 2`.
fn ground_truth(path: &Path) -> Result<Vec<DMat4>, DatasetError> {
    let table = PoseTable::read(path)?;
    let round = |a: f64| (a / std::f64::consts::PI).round() * std::f64::consts::PI;
    Ok(table
        .rows
        .iter()
        .map(|r| {
            let c = se3::yaw_pitch_roll_to_rot(r.heading, round(r.pitch), round(r.roll));
            enforce_orthog(se3::inverse(&se3::from_rt(c, DVec3::new(r.easting, r.northing, 0.0))))
        })
        .collect())
}

fn translation_of_inverse(t: &DMat4) -> DVec3 {
    se3::translation(&se3::inverse(t))
}

/// Mean translation (fraction) and rotation (rad/m) errors over the segments, and their count.
pub fn drift(gt: &[DMat4], pred: &[DMat4]) -> Option<(f64, f64, usize)> {
    let mut dist = vec![0.0];
    for i in 1..gt.len() {
        let d = translation_of_inverse(&gt[i - 1]) - translation_of_inverse(&gt[i]);
        dist.push(dist[i - 1] + d.length());
    }
    let (mut t_sum, mut r_sum, mut n) = (0.0, 0.0, 0usize);
    for first in (0..gt.len()).step_by(STEP) {
        for len in SEGMENT_LENGTHS {
            let Some(last) = (first..gt.len()).find(|&i| dist[i] > dist[first] + len) else { continue };
            let d_gt = gt[last] * se3::inverse(&gt[first]);
            let d_pred = pred[last] * se3::inverse(&pred[first]);
            let e = d_gt * se3::inverse(&d_pred);
            let c = se3::rotation(&e);
            let d = 0.5 * (c.x_axis.x + c.y_axis.y + c.z_axis.z - 1.0);
            r_sum += d.clamp(-1.0, 1.0).acos() / len;
            let tr: DVec4 = e.w_axis;
            t_sum += tr.truncate().length() / len;
            n += 1;
        }
    }
    (n > 0).then(|| (t_sum / n as f64, r_sum / n as f64, n))
}

/// Evaluates every `<seq>.txt` of `pred` against `<gt>/<seq>/applanix/radar_poses.csv`.
pub fn evaluate(pred: &Path, gt: &Path) -> Result<DriftReport, EvalError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(pred)
        .map_err(|e| DatasetError::io(pred, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(EvalError::Mismatch { path: pred.into(), problem: "no odometry files (<sequence>.txt)".into() });
    }
    let mut sequences = Vec::new();
    for file in files {
        let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        let seq = stem.split('_').next().unwrap_or("").to_string();
        let gt_path = gt.join(&seq).join("applanix/radar_poses.csv");
        let truth = ground_truth(&gt_path)?;
        let pred_rows = read_prediction(&file)?;
        if pred_rows.len() < truth.len() {
            return Err(EvalError::Mismatch {
                path: file,
                problem: format!("{} rows for {} ground-truth radar frames", pred_rows.len(), truth.len()),
            });
        }
        let poses: Vec<DMat4> = pred_rows.iter().take(truth.len()).map(|r| r.1).collect();
        let (t, r, segments) = drift(&truth, &poses).ok_or_else(|| EvalError::Mismatch {
            path: gt_path.clone(),
            problem: "the drive is shorter than the shortest segment (100 m)".into(),
        })?;
        sequences.push(SequenceDrift {
            sequence: stem,
            frames: truth.len(),
            segments,
            translation_pct: 100.0 * t,
            rotation_deg_per_100m: 100.0 * r.to_degrees(),
        });
    }
    let n = sequences.len() as f64;
    Ok(DriftReport {
        translation_pct: sequences.iter().map(|s| s.translation_pct).sum::<f64>() / n,
        rotation_deg_per_100m: sequences.iter().map(|s| s.rotation_deg_per_100m).sum::<f64>() / n,
        sequences,
    })
}

impl std::fmt::Display for DriftReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "odometry drift (pyboreas eval_odom, radar): segments of 100–800 m every {STEP} frames")?;
        writeln!(f, "{:<36} {:>7} {:>9} {:>12} {:>14}", "sequence", "frames", "segments", "transl. %", "rot. °/100 m")?;
        for s in &self.sequences {
            writeln!(
                f,
                "{:<36} {:>7} {:>9} {:>12.4} {:>14.4}",
                s.sequence, s.frames, s.segments, s.translation_pct, s.rotation_deg_per_100m
            )?;
        }
        write!(
            f,
            "{:<36} {:>7} {:>9} {:>12.4} {:>14.4}",
            "overall", "", "", self.translation_pct, self.rotation_deg_per_100m
        )
    }
}
