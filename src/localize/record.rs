//! What the tracker makes of each frame and of a sequence: the per-frame record, the pyboreas result rows, the
//! per-frame CSV and the summary.

use super::config::LocalizeConfig;
use super::cost::{EvalTimes, Prior};
use super::tracker::prior_information;
use crate::dataset::{LocalizationResults, ResultRow};
use crate::se3::{self, Mat6, Vec6};
use glam::DMat4;
use serde::{Deserialize, Serialize};

/// Tracking or recovering from rejections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackState {
    Tracking,
    Recovery,
}

/// What became of a frame.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameStatus {
    /// The first frame, placed at its initial pose without alignment.
    Initialized,
    Accepted,
    /// Gated: the prior was kept. The reasons are in the record.
    Rejected,
    /// No submap vertex near the prior; dead-reckoned.
    NoSubmap,
    /// The scan has no evidence after filtering; dead-reckoned.
    EmptyScan,
    /// The cost was not finite at the prior; dead-reckoned.
    NanCost,
}

impl FrameStatus {
    pub fn name(&self) -> &'static str {
        match self {
            FrameStatus::Initialized => "initialized",
            FrameStatus::Accepted => "accepted",
            FrameStatus::Rejected => "rejected",
            FrameStatus::NoSubmap => "no_submap",
            FrameStatus::EmptyScan => "empty_scan",
            FrameStatus::NanCost => "nan_cost",
        }
    }

    /// Whether the estimate came from an alignment of this frame.
    pub fn aligned(&self) -> bool {
        matches!(self, FrameStatus::Accepted)
    }
}

/// Wall-clock split of a frame, s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameTimes {
    pub preprocess_s: f64,
    /// Summed over the evaluations.
    pub eval: EvalTimes,
    /// Optimizer and bookkeeping: the frame's time minus everything above.
    pub optimizer_s: f64,
    /// The frame's wall-clock time, not counting `paused_s`.
    pub frame_s: f64,
    /// Time the optimizer waited for the viewer's jobs (see `Tracker::set_pause`).
    pub paused_s: f64,
}

/// Prediction coverage of one evaluation, for gating.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Share of used azimuths whose prediction is active.
    #[serde(with = "nan_as_null")]
    pub active_fraction: f64,
    /// Share of the measured evidence that lies on inactive azimuths.
    #[serde(with = "nan_as_null")]
    pub mismatch: f64,
}

/// One frame of the per-frame record. Its JSON form restores it exactly (`<sequence>.records.jsonl`, [`super::run`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrameRecord {
    pub frame: usize,
    pub radar_us: i64,
    pub vertex: usize,
    pub ref_lidar_us: i64,
    pub state: TrackState,
    pub status: FrameStatus,
    pub reasons: Vec<String>,
    /// `Ť_rv` and `T̂_rv` (T_radar←vertex), rows.
    pub prior: [[f64; 4]; 4],
    pub estimate: [[f64; 4]; 4],
    /// The correction found, ε = [ρ (m); φ (rad)] (before gating).
    pub eps: Vec6,
    /// J at the prior and at the estimate, on the last stage's azimuths (with the planar warp: the z, roll,
    /// pitch solve's, weighted as it weighs them). NaN where the frame was not aligned.
    #[serde(with = "nan_as_null")]
    pub cost_prior: f64,
    #[serde(with = "nan_as_null")]
    pub cost_final: f64,
    /// Model evaluations (render + inference).
    pub evaluations: usize,
    pub cache_hits: usize,
    /// Evaluations on a warped prediction (planar warp only; milliseconds each).
    pub warped_evaluations: usize,
    pub times: FrameTimes,
    pub coverage_prior: Coverage,
    pub coverage_final: Coverage,
    /// Inverse covariance of `T̂` in left-perturbation coordinates, when estimated.
    pub inv_cov: Option<Mat6>,
    /// Errors of the prior and of the estimate against ground truth when the sequence has it:
    /// `[x, y, z (m), roll, pitch, yaw (°)]` of `log(T̂ · T_gt⁻¹)` in the radar frame.
    pub prior_error: Option<[f64; 6]>,
    /// σ of the prior the frame was aligned with, per axis of ε (m, rad): the configuration's, or grown
    /// (`propagate_prior`), or shrunk by the terrain on z, roll, pitch.
    pub prior_sigma: Vec6,
    pub error: Option<[f64; 6]>,
    /// The body velocity `[v; ω]` the scan was corrected with where it is not the odometry's: the motion check
    /// kept the localizer's constant-velocity step (`Tracker::measured_scan_moving` prepares the scan the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Vec6>,
}

/// JSON has no NaN: a NaN is written as `null` and read back as NaN.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() { s.serialize_none() } else { s.serialize_f64(*v) }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

impl FrameRecord {
    pub fn estimate_pose(&self) -> DMat4 {
        se3::rows4(self.estimate)
    }
    pub fn prior_pose(&self) -> DMat4 {
        se3::rows4(self.prior)
    }
}

/// The pyboreas result rows: `T_s1_s2 = T̂_rv⁻¹` with s1 the vertex's lidar frame.
pub fn result_rows(records: &[FrameRecord], with_covariance: bool) -> LocalizationResults {
    // A file carries covariances on every row or none: rows without an estimate get the prior's.
    LocalizationResults {
        rows: records
            .iter()
            .map(|r| ResultRow {
                radar_us: r.radar_us,
                ref_lidar_us: r.ref_lidar_us,
                t_s1_s2: se3::inverse(&r.estimate_pose()),
                inv_cov: with_covariance.then(|| r.inv_cov.unwrap_or_else(|| prior_information(&Prior::default()))),
            })
            .collect(),
    }
}

/// The per-frame CSV header.
pub const FRAMES_CSV_HEADER: &str = "frame,radar_us,ref_lidar_us,vertex,state,status,eps_x_m,eps_y_m,eps_z_m,\
eps_roll_deg,eps_pitch_deg,eps_yaw_deg,cost_prior,cost_final,evaluations,cache_hits,warped_evaluations,preprocess_s,render_s,\
inference_s,residual_s,optimizer_s,frame_s,active_prior,active_final,mismatch_prior,mismatch_final,\
err_x_m,err_y_m,err_z_m,err_roll_deg,err_pitch_deg,err_yaw_deg,\
prior_err_x_m,prior_err_y_m,prior_err_z_m,prior_err_roll_deg,prior_err_pitch_deg,prior_err_yaw_deg,reasons";

/// The per-frame CSV (one row per processed frame; errors empty without ground truth).
pub fn frames_csv(records: &[FrameRecord]) -> String {
    let mut s = String::from(FRAMES_CSV_HEADER);
    s.push('\n');
    for r in records {
        s.push_str(&frames_csv_row(r));
    }
    s
}

/// One row of the per-frame CSV, with its newline.
pub fn frames_csv_row(r: &FrameRecord) -> String {
    use std::fmt::Write as _;
    let six = |e: &Option<[f64; 6]>| match e {
        Some(e) => e.iter().map(|v| format!("{v:.6}")).collect::<Vec<_>>().join(","),
        None => ",,,,,".to_string(),
    };
    let mut s = String::new();
    {
        let e = &r.eps;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},\
             {:.4},{:.4},{:.4},{:.4},{},{},\"{}\"",
            r.frame,
            r.radar_us,
            r.ref_lidar_us,
            r.vertex,
            match r.state {
                TrackState::Tracking => "tracking",
                TrackState::Recovery => "recovery",
            },
            r.status.name(),
            e[0],
            e[1],
            e[2],
            e[3].to_degrees(),
            e[4].to_degrees(),
            e[5].to_degrees(),
            r.cost_prior,
            r.cost_final,
            r.evaluations,
            r.cache_hits,
            r.warped_evaluations,
            r.times.preprocess_s,
            r.times.eval.render_s,
            r.times.eval.inference_s,
            r.times.eval.residual_s,
            r.times.optimizer_s,
            r.times.frame_s,
            r.coverage_prior.active_fraction,
            r.coverage_final.active_fraction,
            r.coverage_prior.mismatch,
            r.coverage_final.mismatch,
            six(&r.error),
            six(&r.prior_error),
            r.reasons.join("; ").replace('"', "'"),
        );
    }
    s
}

/// How a frame's reasons start when the terrain prior moved its prior.
pub const TERRAIN_REASON: &str = "terrain: z";

/// How a frame's reasons start when the motion check aligned it from two priors.
pub const MOTION_CHECK_REASON: &str = "motion check:";

/// Totals of a localized sequence, for the terminal and `<sequence>.summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub sequence: String,
    pub config: LocalizeConfig,
    pub frames: usize,
    pub accepted: usize,
    pub rejected: usize,
    /// Frames flagged no_submap, empty_scan or nan_cost.
    pub flagged: usize,
    pub recovery_frames: usize,
    pub frame_median_s: f64,
    pub frame_p90_s: f64,
    pub evaluations_mean: f64,
    pub render_s_mean: f64,
    pub inference_s_mean: f64,
    pub wall_s: f64,
    /// RMS of the radar-frame errors `log(T̂·T_gt⁻¹)` (x, y, z m; roll, pitch, yaw °) over frames with ground truth;
    /// `drlisa eval` gives the pyboreas table.
    pub rms_error: Option<[f64; 6]>,
    pub rms_prior_error: Option<[f64; 6]>,
    /// With the terrain prior: frames whose prior it moved (ground found under them), of those not initialized.
    pub terrain_frames: Option<usize>,
    /// With the motion check: frames whose prior took the constant-velocity step instead of the odometry's.
    pub motion_check_frames: Option<usize>,
    /// The forward-model files, where the caller names them (`drlisa localize` does).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out_of_plane_model: Option<String>,
}

/// The `q` quantile of sorted values (nearest rank); NaN for none.
pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Per-axis RMS of 6-DoF errors; None for none.
pub(crate) fn rms(errors: &[[f64; 6]]) -> Option<[f64; 6]> {
    (!errors.is_empty()).then(|| {
        std::array::from_fn(|j| (errors.iter().map(|e| e[j] * e[j]).sum::<f64>() / errors.len() as f64).sqrt())
    })
}

impl Summary {
    pub fn new(sequence: &str, config: &LocalizeConfig, records: &[FrameRecord], wall_s: f64) -> Summary {
        let aligned: Vec<&FrameRecord> = records.iter().filter(|r| r.status != FrameStatus::Initialized).collect();
        let mut times: Vec<f64> = aligned.iter().map(|r| r.times.frame_s).collect();
        times.sort_by(f64::total_cmp);
        let n = aligned.len().max(1) as f64;
        let count = |s: FrameStatus| records.iter().filter(|r| r.status == s).count();
        Summary {
            sequence: sequence.into(),
            config: *config,
            frames: records.len(),
            accepted: count(FrameStatus::Accepted),
            rejected: count(FrameStatus::Rejected),
            flagged: count(FrameStatus::NoSubmap) + count(FrameStatus::EmptyScan) + count(FrameStatus::NanCost),
            recovery_frames: records.iter().filter(|r| r.state == TrackState::Recovery).count(),
            frame_median_s: percentile(&times, 0.5),
            frame_p90_s: percentile(&times, 0.9),
            evaluations_mean: aligned.iter().map(|r| r.evaluations as f64).sum::<f64>() / n,
            render_s_mean: aligned.iter().map(|r| r.times.eval.render_s).sum::<f64>() / n,
            inference_s_mean: aligned.iter().map(|r| r.times.eval.inference_s).sum::<f64>() / n,
            wall_s,
            rms_error: rms(&aligned.iter().filter_map(|r| r.error).collect::<Vec<_>>()),
            rms_prior_error: rms(&aligned.iter().filter_map(|r| r.prior_error).collect::<Vec<_>>()),
            terrain_frames: config
                .terrain
                .map(|_| aligned.iter().filter(|r| r.reasons.iter().any(|s| s.starts_with(TERRAIN_REASON))).count()),
            motion_check_frames: config
                .motion_check
                .filter(|_| config.method == super::config::Method::Drlisa)
                .map(|_| records.iter().filter(|r| r.velocity.is_some()).count()),
            model: None,
            out_of_plane_model: None,
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {} frames ({}): {} accepted, {} rejected, {} flagged, {} in recovery",
            self.sequence,
            self.frames,
            self.config.method.name(),
            self.accepted,
            self.rejected,
            self.flagged,
            self.recovery_frames
        )?;
        writeln!(
            f,
            "per frame: median {:.2} s, p90 {:.2} s, {:.1} evaluations (render {:.2} s, inference {:.2} s); total {:.1} s",
            self.frame_median_s,
            self.frame_p90_s,
            self.evaluations_mean,
            self.render_s_mean,
            self.inference_s_mean,
            self.wall_s
        )?;
        let line = |f: &mut std::fmt::Formatter<'_>, name: &str, e: &Option<[f64; 6]>| match e {
            Some(e) => writeln!(
                f,
                "{name} RMS (radar frame): x {:.3} m, y {:.3} m, z {:.3} m, roll {:.3}°, pitch {:.3}°, yaw {:.3}°",
                e[0], e[1], e[2], e[3], e[4], e[5]
            ),
            None => Ok(()),
        };
        if let Some(m) = &self.out_of_plane_model {
            writeln!(f, "z, roll, pitch solved with {m}")?;
        }
        if let Some(n) = self.terrain_frames {
            let priors = self.accepted + self.rejected + self.flagged;
            writeln!(f, "terrain prior: ground found under {n} of {priors} priors (the first frame is placed)")?;
        }
        if let Some(n) = self.motion_check_frames {
            let priors = self.accepted + self.rejected + self.flagged;
            writeln!(f, "motion check: the constant-velocity step replaced the odometry's in {n} of {priors} priors")?;
        }
        line(f, "estimate", &self.rms_error)?;
        line(f, "prior   ", &self.rms_prior_error)
    }
}
