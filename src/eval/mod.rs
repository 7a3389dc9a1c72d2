//! Localization errors and RMSE exactly as pyboreas `eval.localization.eval_local` computes them (with
//! `ref_sensor = lidar`, `test_sensor = radar`, `dim = 3`), so `drlisa eval` prints the same table as the devkit.
//!
//! For repeat frame j with prediction `T̂_s1s2` (s1: the reference vertex's lidar frame, s2: the radar frame):
//! `T = T̂_s1s2 · T_s1s2⁻¹`, `Tₑ = T_as · T · T_as⁻¹` with `T_as = T_applanix_lidar` of the repeat sequence, and the
//! errors are Tₑ's translation (x lateral, y longitudinal, z vertical in the applanix frame) and its
//! `rotToRollPitchYaw` angles in degrees. Per sequence the RMSE of each; overall the mean of the sequences'.
//!
//! Beyond pyboreas: result files of any sequence name are read (pyboreas wants `boreas-20*`), a file may cover a
//! subset of the frames (pyboreas wants all of them; the table says how many), and frames whose error leaves the
//! localizer's search box (any translation beyond [`FAILURE_M`] or rotation beyond [`FAILURE_DEG`]) are counted as
//! failures: from there a bounded search around the prior cannot come back by itself.

pub mod odometry;

use crate::dataset::{DatasetError, FormatError, LocalizationResults, PoseTable, calib};
use crate::se3;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A frame whose translation error exceeds this on any axis is a failure, m.
pub const FAILURE_M: f64 = 1.0;
/// … or whose rotation error exceeds this on any axis, degrees.
pub const FAILURE_DEG: f64 = 3.0;

/// RMSE per degree of freedom, in the order pyboreas prints them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Rmse {
    pub longitudinal_m: f64,
    pub lateral_m: f64,
    pub vertical_m: f64,
    /// pyboreas labels the applanix-frame angle about y "roll" and about x "pitch" (y is forward there).
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
}

impl Rmse {
    fn from_errors(errs: &[[f64; 6]]) -> Rmse {
        let n = errs.len().max(1) as f64;
        let r: [f64; 6] = std::array::from_fn(|k| (errs.iter().map(|e| e[k] * e[k]).sum::<f64>() / n).sqrt());
        Rmse { longitudinal_m: r[1], lateral_m: r[0], vertical_m: r[2], roll_deg: r[4], pitch_deg: r[3], yaw_deg: r[5] }
    }

    fn mean(all: &[Rmse]) -> Rmse {
        let n = all.len().max(1) as f64;
        let m = |f: fn(&Rmse) -> f64| all.iter().map(f).sum::<f64>() / n;
        Rmse {
            longitudinal_m: m(|r| r.longitudinal_m),
            lateral_m: m(|r| r.lateral_m),
            vertical_m: m(|r| r.vertical_m),
            roll_deg: m(|r| r.roll_deg),
            pitch_deg: m(|r| r.pitch_deg),
            yaw_deg: m(|r| r.yaw_deg),
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct SequenceEval {
    pub sequence: String,
    pub frames: usize,
    /// Radar frames of the sequence (more than `frames` when the result file covers a subset).
    pub sequence_frames: usize,
    /// Frames beyond [`FAILURE_M`] / [`FAILURE_DEG`].
    pub failures: usize,
    pub rmse: Rmse,
    /// Per-frame errors `[x, y, z, roll°, pitch°, yaw°]` (applanix frame, pyboreas `compute_errors`).
    pub errors: Vec<[f64; 6]>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub reference: String,
    pub sequences: Vec<SequenceEval>,
    pub overall: Rmse,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{}: {problem}", path.display())]
    Mismatch { path: PathBuf, problem: String },
}

/// Evaluates every `<sequence>.txt` result file in `pred` whose sequence exists under `gt`, against the reference
/// (teach) sequence `reference`.
pub fn evaluate(pred: &Path, gt: &Path, reference: &str) -> Result<EvalReport, EvalError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(pred)
        .map_err(|e| DatasetError::io(pred, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let stem = name.strip_suffix(".txt").unwrap_or("");
            !stem.is_empty() && !stem.contains('.') && gt.join(stem).is_dir()
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(EvalError::Mismatch {
            path: pred.into(),
            problem: format!("no result files named <sequence>.txt for a sequence under {}", gt.display()),
        });
    }
    let ref_path = gt.join(reference).join("applanix/lidar_poses.csv");
    let ref_poses = PoseTable::read(&ref_path)?;
    let mut sequences = Vec::new();
    for file in files {
        let seq = file.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        let seq_dir = gt.join(&seq);
        let t_as = calib::read_matrix4(&seq_dir.join("calib/T_applanix_lidar.txt"))?;
        let t_sa = se3::inverse(&t_as);
        let results = LocalizationResults::read(&file)?;
        let gt_table = PoseTable::read(&seq_dir.join("applanix/radar_poses.csv"))?;
        if results.rows.is_empty() {
            return Err(EvalError::Mismatch { path: file, problem: "no result rows".into() });
        }
        let mut errors = Vec::with_capacity(results.rows.len());
        for row in &results.rows {
            let g = gt_table.find(row.radar_us).ok_or_else(|| {
                FormatError::invalid(format!("result row at {} µs has no ground-truth radar pose", row.radar_us))
                    .at(&file)
            })?;
            let s1 = ref_poses.find(row.ref_lidar_us).ok_or_else(|| EvalError::Mismatch {
                path: file.clone(),
                problem: format!("reference time {} µs is not a lidar frame of {reference}", row.ref_lidar_us),
            })?;
            let gt_s1_s2 = se3::inverse(&s1.pose()) * g.pose();
            let t = row.t_s1_s2 * se3::inverse(&gt_s1_s2);
            let te = t_as * t * t_sa;
            let (r, p, y) = se3::rot_to_roll_pitch_yaw(&se3::rotation(&te));
            let tr = se3::translation(&te);
            errors.push([tr.x, tr.y, tr.z, r.to_degrees(), p.to_degrees(), y.to_degrees()]);
        }
        let failures = errors
            .iter()
            .filter(|e| e[..3].iter().any(|v| v.abs() > FAILURE_M) || e[3..].iter().any(|v| v.abs() > FAILURE_DEG))
            .count();
        sequences.push(SequenceEval {
            sequence: seq,
            frames: errors.len(),
            sequence_frames: gt_table.rows.len(),
            failures,
            rmse: Rmse::from_errors(&errors),
            errors,
        });
    }
    let overall = Rmse::mean(&sequences.iter().map(|s| s.rmse).collect::<Vec<_>>());
    Ok(EvalReport { reference: reference.into(), sequences, overall })
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "reference {}", self.reference)?;
        writeln!(
            f,
            "{:<32} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
            "sequence", "frames", "long. m", "lat. m", "vert. m", "roll °", "pitch °", "yaw °", "failures"
        )?;
        let row = |f: &mut std::fmt::Formatter<'_>, name: &str, n: String, r: &Rmse, fails: usize| {
            writeln!(
                f,
                "{name:<32} {n:>7} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {fails:>8}",
                r.longitudinal_m, r.lateral_m, r.vertical_m, r.roll_deg, r.pitch_deg, r.yaw_deg
            )
        };
        for s in &self.sequences {
            let n = if s.frames == s.sequence_frames {
                s.frames.to_string()
            } else {
                format!("{}/{}", s.frames, s.sequence_frames)
            };
            row(f, &s.sequence, n, &s.rmse, s.failures)?;
        }
        let fails = self.sequences.iter().map(|s| s.failures).sum();
        row(f, "overall (mean of sequences)", String::new(), &self.overall, fails)?;
        writeln!(f, "failures: frames with an error beyond ±{FAILURE_M} m or ±{FAILURE_DEG}° on any axis")
    }
}
