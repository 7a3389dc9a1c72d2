//! The sequence tracker: per radar frame, the odometry prior, the active submap, the alignment (Dr-LiSA or the
//! RLT&R-style baseline), pose gating with failure recovery, and a per-frame record.
//!
//! State: `T̂_rv`, the radar pose in the active submap vertex's lidar frame v, and the vertex index.
//! 1. Prior `Ť_rv,k = T_{r_k←r_{k−1}} · T̂_rv,k−1` from the odometry; the first frame from ground truth or a pose.
//! 2. Submap: the vertex nearest the prior (‖ρ‖ + 7‖φ‖, forward search); on a switch `Ť ← Ť · T_{v←v′}`.
//! 3. Align (bounded ε around the prior), then gate: an implausible jump or a collapsed prediction is rejected
//!    and the prior kept; three rejections in a row switch to recovery (λ lowered, jumps allowed), two clean
//!    accepts switch back.

use super::cost::{EvalTimes, MeasuredScan, Prior, ScanCost};
use super::covariance::{axis_curvature, from_curvature};
use super::imfil::{ImfilOptions, minimize};
use super::rltr::{RltrConfig, RltrMap, align_se2};
use super::terrain::{MountCalibration, TerrainFusion, TerrainPrior, fuse, vertex_mount};
use super::warp::{with_out_of_plane, with_planar};
use crate::dataset::radar_png::resolution_for_stamp;
use crate::dataset::{DatasetError, LocalizationResults, Odometry, ResultRow, Sequence};
use crate::map::{MapError, SubmapMap};
use crate::mesh::Tracer;
use crate::model::LoadedModel;
use crate::progress::{Cancelled, Progress};
use crate::radar::{CfarConfig, PolarScan, correct_ranges, extract_points};
use crate::se3::{self, Mat6, Vec6};
use glam::DMat4;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which alignment runs per frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Direct radar–lidar alignment with the forward model (the paper).
    #[default]
    Drlisa,
    /// RLT&R-style baseline: CFAR points, SE(2) ICP against the submap geometry near the radar plane.
    Rltr,
}

/// Pose gating (the reference's `--pose-gating`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GatingConfig {
    /// Gate at all. Default true.
    pub enabled: bool,
    /// In tracking, a correction larger than this on any translation axis is a jump, m. Default 0.2.
    pub max_jump_m: f64,
    /// … or on any rotation axis, degrees. Default 0.5.
    pub max_jump_deg: f64,
    /// A predicted azimuth is active with at least 3 bins above this. Default 0.05.
    pub active_level: f32,
    /// Coverage collapse: the estimate's active fraction below this share of the prior's … Default 0.75.
    pub coverage_ratio: f64,
    /// … and lower by more than this. Default 0.2.
    pub coverage_drop: f64,
    /// Observed mismatch: more than this share of the measured evidence on inactive azimuths … Default 0.6.
    pub max_mismatch: f64,
    /// … and more than this above the prior's share. Default 0.1. The reference tests the estimate alone (any
    /// negative value here does the same); that rejects every frame of a model that rightly predicts no return
    /// where the filtered radar has only unpredictable speckle (open terrain), however well the estimate aligns
    /// what it does predict. A mismatch that the estimate did not make worse says nothing against the estimate.
    pub max_mismatch_rise: f64,
    /// Consecutive rejections that switch tracking → recovery. Default 3.
    pub rejections_to_recover: usize,
    /// Consecutive jump-free accepts that switch recovery → tracking. Default 2.
    pub accepts_to_track: usize,
    /// λ of the prior in recovery. Default 1.
    pub recovery_lambda: f64,
}

impl GatingConfig {
    /// Why the prediction at the estimate (coverage `c1`) is implausible against the one at the prior (`c0`):
    /// coverage collapse and observed mismatch. Empty when it is plausible.
    pub fn prediction_reasons(&self, c0: &Coverage, c1: &Coverage) -> Vec<String> {
        let mut reasons = Vec::new();
        if c1.active_fraction < self.coverage_ratio * c0.active_fraction
            && c0.active_fraction - c1.active_fraction > self.coverage_drop
        {
            reasons.push(format!(
                "coverage collapse: {:.2} of azimuths active, {:.2} at the prior",
                c1.active_fraction, c0.active_fraction
            ));
        }
        if c1.mismatch > self.max_mismatch && c1.mismatch - c0.mismatch > self.max_mismatch_rise {
            reasons.push(format!(
                "observed mismatch: {:.2} of the evidence unpredicted, {:.2} at the prior",
                c1.mismatch, c0.mismatch
            ));
        }
        reasons
    }
}

impl Default for GatingConfig {
    fn default() -> Self {
        GatingConfig {
            enabled: true,
            max_jump_m: 0.2,
            max_jump_deg: 0.5,
            active_level: 0.05,
            coverage_ratio: 0.75,
            coverage_drop: 0.2,
            max_mismatch: 0.6,
            max_mismatch_rise: 0.1,
            rejections_to_recover: 3,
            accepts_to_track: 2,
            recovery_lambda: 1.0,
        }
    }
}

/// A coarse first stage of the optimization: IMFIL's coarsest scales on a sparser set of azimuths, then the
/// remaining scales on the full stride's, starting where the coarse stage ended. A large stencil only needs the
/// cost's broad shape, which a few dozen azimuths give; the fine scales resolve centimetres and want them all.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CoarseStage {
    /// Every n-th azimuth at the coarse scales. Default 16.
    pub azimuth_stride: usize,
    /// The coarse stage runs IMFIL's scales `scale_start..=last_scale`, the fine stage the rest. Default 3
    /// (stencils down to ⅛ of the box: ±25 cm, ±0.75°).
    pub last_scale: i32,
    /// Most evaluations of the coarse stage; the fine stage gets what is left of the budget (at least one
    /// stencil). Default 40.
    pub budget: usize,
}

impl Default for CoarseStage {
    fn default() -> Self {
        CoarseStage { azimuth_stride: 16, last_scale: 3, budget: 40 }
    }
}

impl std::str::FromStr for CoarseStage {
    type Err = String;

    /// `STRIDE[:LAST_SCALE[:BUDGET]]`, e.g. `16:3:40`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected STRIDE[:LAST_SCALE[:BUDGET]], e.g. 16:3:40");
        let d = CoarseStage::default();
        let [stride, last, budget] =
            colon_fields(s, [None, Some(d.last_scale as i64), Some(d.budget as i64)]).ok_or_else(bad)?;
        let (Ok(azimuth_stride), Ok(last_scale), Ok(budget)) = (stride.try_into(), last.try_into(), budget.try_into())
        else {
            return Err(bad());
        };
        Ok(CoarseStage { azimuth_stride, last_scale, budget })
    }
}

/// Up to N `:`-separated integers, `defaults` where left out (None: required); None when malformed.
fn colon_fields<const N: usize>(s: &str, defaults: [Option<i64>; N]) -> Option<[i64; N]> {
    let parts: Vec<&str> = s.split(':').collect();
    if parts.len() > N {
        return None;
    }
    let mut out = [0; N];
    for (k, d) in defaults.iter().enumerate() {
        out[k] = match parts.get(k) {
            Some(p) => p.trim().parse().ok()?,
            None => (*d)?,
        };
    }
    Some(out)
}

/// Predict once, warp for the planar components (see [`super::warp`]): each round predicts every used azimuth
/// at the current estimate (one model evaluation), solves x, y and yaw on the warped prediction (milliseconds an
/// evaluation), then z, roll and pitch on the model at a sparser set of azimuths, where a 2-D radar says least.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanarWarpStage {
    /// Every n-th azimuth for the model evaluations of z, roll and pitch. Default 8.
    pub out_of_plane_stride: usize,
    /// Most model evaluations of each round's z, roll, pitch solve. Default 12 (two 3-D stencils). 0: no solve,
    /// z, roll and pitch stay the prior's (with the terrain prior: the map's ground); one evaluation at the
    /// estimate then gives the final cost and the gating's coverage.
    pub out_of_plane_budget: usize,
    /// The first IMFIL scale of the z, roll, pitch solve: the prior already has them within a few σ, so it starts
    /// at stencils of 1/16 of the box (±12.5 cm, ±0.375°). Default 4 (scale 3's one-stencil moves, 0.25 m and
    /// 0.75°, are beyond the gating's jump limits).
    pub out_of_plane_scale_start: i32,
    /// Weigh the z, roll, pitch solve's residual as if all azimuths had been evaluated (the residual over every
    /// `out_of_plane_stride`-th one scaled up to the scan, as `--azimuth-stride` and `--coarse` do). Default
    /// false: the plain sum over the azimuths it evaluated, so the prior meets the evidence actually looked at
    /// and the solve moves z, roll and pitch only as far as that evidence carries it (scaled up, 1/8 of the scan
    /// pulled the fast configuration's z to 2.1× the faithful solve's error on the bench's worlds; see the
    /// README's Benchmarks).
    pub out_of_plane_scaled_to_scan: bool,
    /// Most warped evaluations of each round's x, y, yaw solve. Default 200.
    pub planar_budget: usize,
    /// Rounds; each after the first re-predicts at the estimate. Default 1.
    pub rounds: usize,
}

impl Default for PlanarWarpStage {
    fn default() -> Self {
        PlanarWarpStage {
            out_of_plane_stride: 8,
            out_of_plane_budget: 12,
            out_of_plane_scale_start: 4,
            out_of_plane_scaled_to_scan: false,
            planar_budget: 200,
            rounds: 1,
        }
    }
}

impl std::str::FromStr for PlanarWarpStage {
    type Err = String;

    /// `STRIDE[:BUDGET[:ROUNDS]]` of the out-of-plane solve, e.g. `8:12:1`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected STRIDE[:BUDGET[:ROUNDS]], e.g. 8:12:1");
        let d = PlanarWarpStage::default();
        let [stride, budget, rounds] =
            colon_fields(s, [None, Some(d.out_of_plane_budget as i64), Some(d.rounds as i64)]).ok_or_else(bad)?;
        let (Ok(out_of_plane_stride), Ok(out_of_plane_budget), Ok(rounds)) =
            (stride.try_into(), budget.try_into(), rounds.try_into())
        else {
            return Err(bad());
        };
        Ok(PlanarWarpStage { out_of_plane_stride, out_of_plane_budget, rounds, ..d })
    }
}

/// Everything `drlisa localize` can tune; defaults are the paper's / the reference's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LocalizeConfig {
    pub method: Method,
    pub prior: Prior,
    /// Box of ε around the prior: ±this on x, y, z, m. Default 1.
    pub bound_m: f64,
    /// … and on roll, pitch, yaw, degrees. Default 3.
    pub bound_deg: f64,
    /// IMFIL options; the default budget is the reference's 60 evaluations.
    pub imfil: ImfilOptions,
    /// Use every n-th azimuth in the cost (1: all 400, the paper). Default 1.
    pub azimuth_stride: usize,
    /// Patches per inference batch. Default 100.
    pub batch: usize,
    pub gating: GatingConfig,
    /// No submap vertex within this score (‖ρ‖ + 7‖φ‖, m) of the prior: the frame is flagged and dead-reckoned.
    /// Default 30 (the submaps' accumulation radius).
    pub max_submap_distance_m: f64,
    pub rltr: RltrConfig,
    /// Estimate a diagonal inverse covariance from the cost's sampled curvature. Default true.
    pub covariance: bool,
    /// Filter settings for the measured scans instead of the model file's (its normalization and range grid are
    /// always kept). Default None.
    pub filter: Option<crate::radar::FilterConfig>,
    /// Near and far range limits of the range patches instead of the model file's (7 m, 120 m), m. A debugging
    /// knob: the model saw its own limits in training. Default None.
    pub patch_range_m: Option<[f32; 2]>,
    /// How patches are computed: rasterized per patch (default) or traced ray by ray (the paper-faithful
    /// reference; same ranges, slower).
    pub patch_method: crate::patch::PatchMethod,
    /// A coarse first optimization stage on fewer azimuths. Default None (one stage, as the paper).
    pub coarse: Option<CoarseStage>,
    /// Solve x, y, yaw on a warped prediction and z, roll, pitch on the model instead of all six on the model.
    /// Default None (the paper's 6-D solve).
    pub planar_warp: Option<PlanarWarpStage>,
    /// Fuse the map's ground under the odometry prior into its z, roll and pitch (see [`super::terrain`]; an
    /// extension). Default None (the paper's SE(2)-odometry prior).
    pub terrain: Option<TerrainPrior>,
    /// Grow each frame's prior σ from the last estimate's: `σₖ² = σ̂ₖ₋₁² + σ²` per axis, σ̂ from the estimate's
    /// inverse covariance (the prior's own where the radar gave no curvature), capped at half the box; an
    /// extension (the paper's σ describes the odometry alone, as if each estimate were exact). Default false.
    pub propagate_prior: bool,
}

impl Default for LocalizeConfig {
    fn default() -> Self {
        LocalizeConfig {
            method: Method::Drlisa,
            prior: Prior::default(),
            bound_m: 1.0,
            bound_deg: 3.0,
            imfil: ImfilOptions { budget: 60, ..ImfilOptions::default() },
            azimuth_stride: 1,
            batch: 100,
            gating: GatingConfig::default(),
            max_submap_distance_m: 30.0,
            rltr: RltrConfig::default(),
            covariance: true,
            filter: None,
            patch_range_m: None,
            patch_method: crate::patch::PatchMethod::default(),
            coarse: None,
            planar_warp: None,
            terrain: None,
            propagate_prior: false,
        }
    }
}

impl LocalizeConfig {
    /// The best configuration measured (README, "Where it stands"; `drlisa localize --planar-warp 8:0
    /// --terrain-prior --propagate-prior --sigma-deg 1,1,0.2`): x, y, yaw on one warped prediction of all 400
    /// azimuths, z, roll, pitch from the teach map's ground, each prior's σ grown from the last estimate's with
    /// σ_yaw 0.2° instead of the paper's 0.05°. Three departures from the paper; [`Default`] is the paper's.
    pub fn best_measured() -> Self {
        let mut cfg = LocalizeConfig {
            planar_warp: Some(PlanarWarpStage { out_of_plane_budget: 0, ..PlanarWarpStage::default() }),
            terrain: Some(TerrainPrior::default()),
            propagate_prior: true,
            ..LocalizeConfig::default()
        };
        cfg.prior.sigma_deg[2] = 0.2;
        cfg
    }

    pub fn validate(&self) -> Result<(), String> {
        self.prior.validate()?;
        if !(self.bound_m > 0.0 && self.bound_deg > 0.0) {
            return Err(format!("bounds must be positive, got ±{} m and ±{}°", self.bound_m, self.bound_deg));
        }
        if self.azimuth_stride == 0 || self.batch == 0 {
            return Err("azimuth stride and batch must be at least 1".into());
        }
        if self.imfil.budget == 0 {
            return Err("the IMFIL budget must be at least 1 evaluation".into());
        }
        if let Some(c) = self.coarse {
            if c.azimuth_stride == 0 || c.budget == 0 {
                return Err("the coarse stage's azimuth stride and budget must be at least 1".into());
            }
            if !(self.imfil.scale_start..self.imfil.scale_depth).contains(&c.last_scale) {
                return Err(format!(
                    "the coarse stage's last scale {} must lie in IMFIL's scales {}..{} and leave the fine stage one",
                    c.last_scale, self.imfil.scale_start, self.imfil.scale_depth
                ));
            }
        }
        if let Some(w) = self.planar_warp {
            if self.coarse.is_some() {
                return Err("the coarse stage and the planar warp are alternatives: choose one".into());
            }
            if w.out_of_plane_stride == 0 || w.planar_budget == 0 || w.rounds == 0 {
                return Err("the planar warp's stride, planar budget and rounds must be at least 1".into());
            }
            if !(self.imfil.scale_start..=self.imfil.scale_depth).contains(&w.out_of_plane_scale_start) {
                return Err(format!(
                    "the planar warp's first out-of-plane scale {} must lie in IMFIL's scales {}..={}",
                    w.out_of_plane_scale_start, self.imfil.scale_start, self.imfil.scale_depth
                ));
            }
        }
        if let Some(t) = self.terrain {
            t.validate()?;
        }
        if let Some([near, far]) = self.patch_range_m
            && !(near >= 0.0 && far > near)
        {
            return Err(format!("patch range limits must satisfy 0 ≤ near < far, got {near} m and {far} m"));
        }
        Ok(())
    }

    /// The box of ε: `(lo, hi)`.
    pub fn bounds(&self) -> (Vec6, Vec6) {
        let r = self.bound_deg.to_radians();
        let hi = [self.bound_m, self.bound_m, self.bound_m, r, r, r];
        (hi.map(|v| -v), hi)
    }
}

/// Tracking or recovering from rejections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackState {
    Tracking,
    Recovery,
}

/// What became of a frame.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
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

/// The same ε up to rounding: IMFIL hands its points back through the unit box.
fn same_point(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12)
}

/// J(ε) = J_radar + prior on one optimization stage's azimuths, timing every evaluation, waiting while the
/// tracker is paused and giving up (∞) once it is cancelled; the full stride's evaluations also record the
/// prediction's coverage for the gating.
struct Objective<'c, 'a> {
    cost: &'c ScanCost<'a>,
    record_coverage: bool,
    active_level: f32,
    times: &'c RefCell<EvalTimes>,
    coverage: &'c RefCell<Vec<(Vec6, Coverage)>>,
    paused: &'c std::cell::Cell<f64>,
    cancel: Option<std::sync::Arc<crate::progress::CancelFlag>>,
    pause: Option<std::sync::Arc<crate::progress::CancelFlag>>,
}

impl Objective<'_, '_> {
    fn eval(&self, x: &[f64]) -> f64 {
        let eps: Vec6 = std::array::from_fn(|j| x[j]);
        self.predict(&eps).1
    }

    /// Waits while the tracker is paused (the time goes to `paused`); false once it is cancelled.
    fn proceed(&self) -> bool {
        let is_set = |f: &Option<std::sync::Arc<crate::progress::CancelFlag>>| f.as_ref().is_some_and(|c| c.is_set());
        let waited = Instant::now();
        while is_set(&self.pause) && !is_set(&self.cancel) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        self.paused.set(self.paused.get() + waited.elapsed().as_secs_f64());
        !is_set(&self.cancel)
    }

    /// The prediction at ε and J(ε), after waiting out a pause; no prediction and ∞ once cancelled.
    fn predict(&self, eps: &Vec6) -> (Vec<f32>, f64) {
        if !self.proceed() {
            return (Vec::new(), f64::INFINITY);
        }
        let (_, pred, mut t) = self.cost.predict(&self.cost.pose(eps));
        let tr = Instant::now();
        let radar = self.cost.residual(&pred);
        if self.record_coverage {
            self.coverage.borrow_mut().push((*eps, prediction_coverage(self.cost, &pred, self.active_level)));
        }
        t.residual_s = tr.elapsed().as_secs_f64();
        *self.times.borrow_mut() += t;
        (pred, radar + self.cost.prior.cost(eps))
    }
}

/// The planar-warp solve of one frame (see [`PlanarWarpStage`]).
struct PlanarWarpSolve<'c, 'a> {
    stage: PlanarWarpStage,
    /// The objective on the used azimuths: its predictions are warped.
    fine: &'c Objective<'c, 'a>,
    /// The objective of the z, roll, pitch solve.
    out_of_plane: &'c Objective<'c, 'a>,
    /// `out_of_plane` has its own model and scan: none of `fine`'s predictions is one of its evaluations, and
    /// `fine` is evaluated once more at the estimate for the gating's coverage there.
    separate_out_of_plane: bool,
    imfil: ImfilOptions,
    bounds: (Vec6, Vec6),
    times: &'c RefCell<EvalTimes>,
}

struct PlanarWarpOutcome {
    /// ε over all six axes; `f` and the counts are the model's (the warped evaluations are counted apart).
    result: super::imfil::ImfilResult,
    /// J at the prior on the out-of-plane solve's azimuths, the ones `result.f` is on.
    cost_prior: f64,
    warped_evaluations: usize,
    /// Per axis, from the last round's planar and out-of-plane solves.
    curvature: [Option<f64>; 6],
}

impl PlanarWarpSolve<'_, '_> {
    fn run(&self) -> Result<PlanarWarpOutcome, LocalizeError> {
        let (lo, hi) = self.bounds;
        let (plo, phi) = ([lo[0], lo[1], lo[5]], [hi[0], hi[1], hi[5]]);
        let (olo, ohi) = ([lo[2], lo[3], lo[4]], [hi[2], hi[3], hi[4]]);
        let planar_opt = ImfilOptions { budget: self.stage.planar_budget, ..self.imfil };
        let oop_opt = ImfilOptions {
            scale_start: self.stage.out_of_plane_scale_start,
            budget: self.stage.out_of_plane_budget,
            ..self.imfil
        };
        let cancelled = || self.fine.cancel.as_ref().is_some_and(|c| c.is_set());
        let fine = self.fine.cost;
        let zero = [0.0; 6];
        let (mut pred, _) = self.fine.predict(&zero);
        let mut evaluations = 1;
        // The prior's cost on the out-of-plane azimuths: from the prediction in hand when they are among its rows.
        let rows: Option<Vec<usize>> = match self.separate_out_of_plane {
            true => None,
            false => self.out_of_plane.cost.azimuths.iter().map(|i| fine.azimuths.binary_search(i).ok()).collect(),
        };
        let n_r = fine.scan.n_r;
        let cost_prior = match rows {
            Some(rows) if !pred.is_empty() => {
                let sub: Vec<f32> = rows.iter().flat_map(|&k| pred[k * n_r..(k + 1) * n_r].iter().copied()).collect();
                self.out_of_plane.cost.residual(&sub)
            }
            _ => {
                evaluations += 1;
                self.out_of_plane.eval(&zero)
            }
        };
        let (mut eps, mut warped, mut cache_hits, mut iterations) = (zero, 0, 0, 0);
        let mut curvature = [None; 6];
        let mut last = None;
        for round in 0..self.stage.rounds {
            if round > 0 {
                pred = self.fine.predict(&eps).0;
                evaluations += 1;
            }
            if cancelled() {
                break;
            }
            let warp =
                super::warp::PlanarWarp::new(fine, eps, std::mem::take(&mut pred)).map_err(LocalizeError::Config)?;
            let planar_f = |x: &[f64]| {
                if !self.fine.proceed() {
                    return f64::INFINITY;
                }
                let t = Instant::now();
                let e = with_planar(&eps, x);
                let v = warp.residual(&e) + fine.prior.cost(&e);
                self.times.borrow_mut().residual_s += t.elapsed().as_secs_f64();
                v
            };
            let planar = minimize(planar_f, &[eps[0], eps[1], eps[5]], &plo, &phi, &planar_opt)
                .map_err(LocalizeError::Config)?;
            warped += planar.evaluations;
            eps = with_planar(&eps, &planar.x);
            let base = eps;
            let oop_f = |x: &[f64]| self.out_of_plane.eval(&with_out_of_plane(&base, x));
            let start = [eps[2], eps[3], eps[4]];
            let oop = if self.stage.out_of_plane_budget == 0 {
                let f = oop_f(&start);
                super::imfil::ImfilResult {
                    x: start.to_vec(),
                    f,
                    evaluations: 1,
                    cache_hits: 0,
                    iterations: 0,
                    stop: super::imfil::StopReason::Budget,
                    history: vec![(start.to_vec(), f)],
                }
            } else {
                minimize(oop_f, &start, &olo, &ohi, &oop_opt).map_err(LocalizeError::Config)?
            };
            evaluations += oop.evaluations;
            cache_hits += oop.cache_hits;
            iterations += planar.iterations + oop.iterations;
            eps = with_out_of_plane(&eps, &oop.x);
            let (pc, oc) =
                (axis_curvature(&planar.history, &planar.x, planar.f), axis_curvature(&oop.history, &oop.x, oop.f));
            curvature = [pc[0], pc[1], oc[0], oc[1], oc[2], pc[2]];
            last = Some((oop.f, oop.stop));
        }
        let (f, stop) = last.unwrap_or((f64::INFINITY, super::imfil::StopReason::Budget));
        if self.separate_out_of_plane && !cancelled() && !same_point(&eps, &zero) {
            self.fine.predict(&eps);
            evaluations += 1;
        }
        let result = super::imfil::ImfilResult {
            x: eps.to_vec(),
            f,
            evaluations,
            cache_hits,
            iterations,
            stop,
            history: Vec::new(),
        };
        Ok(PlanarWarpOutcome { result, cost_prior, warped_evaluations: warped, curvature })
    }
}

/// Prediction coverage of one evaluation, for gating.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Coverage {
    /// Share of used azimuths whose prediction is active.
    pub active_fraction: f64,
    /// Share of the measured evidence that lies on inactive azimuths.
    pub mismatch: f64,
}

/// One frame of the per-frame record.
#[derive(Clone, Debug, Serialize)]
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
    /// pitch solve's, weighted as it weighs them).
    pub cost_prior: f64,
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
    #[serde(skip)]
    pub inv_cov: Option<Mat6>,
    /// Errors of the prior and of the estimate against ground truth when the sequence has it:
    /// `[x, y, z (m), roll, pitch, yaw (°)]` of `log(T̂ · T_gt⁻¹)` in the radar frame.
    pub prior_error: Option<[f64; 6]>,
    /// σ of the prior the frame was aligned with, per axis of ε (m, rad): the configuration's, or grown
    /// (`propagate_prior`), or shrunk by the terrain on z, roll, pitch.
    pub prior_sigma: Vec6,
    pub error: Option<[f64; 6]>,
}

impl FrameRecord {
    pub fn estimate_pose(&self) -> DMat4 {
        se3::rows4(self.estimate)
    }
    pub fn prior_pose(&self) -> DMat4 {
        se3::rows4(self.prior)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("{}: {problem}", path.display())]
    Input { path: PathBuf, problem: String },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("localization cancelled")]
    Cancelled(#[from] Cancelled),
}

/// How the first frame is placed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitialPose {
    /// The ground-truth radar pose of the first frame (the reference's choice).
    GroundTruth,
    /// A given `T_world_radar` (world: the map's frame).
    Given(DMat4),
}

/// A loaded map with its ray tracers built on demand.
pub struct MapContext {
    pub map: SubmapMap,
    pub dir: PathBuf,
    tracers: HashMap<usize, Tracer>,
    rltr: HashMap<usize, RltrMap>,
    /// Per vertex, the teach radar's pose on its submap's ground (`T_Gr`), for the terrain prior's footprint.
    mounts: HashMap<usize, Option<DMat4>>,
    /// What the mounts were calibrated with: the footprint and the radar–lidar calibration.
    mount_key: Option<([f64; 2], DMat4)>,
}

impl MapContext {
    pub fn open(dir: &Path) -> Result<MapContext, LocalizeError> {
        let map = SubmapMap::read(dir)?;
        if map.vertices.is_empty() {
            return Err(LocalizeError::Input { path: dir.join("map.json"), problem: "the map has no vertices".into() });
        }
        Ok(MapContext {
            map,
            dir: dir.to_path_buf(),
            tracers: HashMap::new(),
            rltr: HashMap::new(),
            mounts: HashMap::new(),
            mount_key: None,
        })
    }

    /// The BVH of vertex `k`'s mesh (built once).
    pub fn tracer(&mut self, k: usize) -> Result<&Tracer, LocalizeError> {
        if !self.tracers.contains_key(&k) {
            let mesh = self.map.load_mesh(&self.dir, k)?;
            self.tracers.insert(k, Tracer::new(&mesh));
        }
        Ok(&self.tracers[&k])
    }

    fn rltr_map(&mut self, k: usize) -> Result<&RltrMap, LocalizeError> {
        if !self.rltr.contains_key(&k) {
            let mesh = self.map.load_mesh(&self.dir, k)?;
            self.rltr.insert(k, RltrMap::new(&mesh));
        }
        Ok(&self.rltr[&k])
    }

    /// Keeps at most the `keep` most recent vertices' tracers around `k` (memory: ≈16 MB each).
    fn evict(&mut self, k: usize, keep: usize) {
        self.tracers.retain(|&v, _| v + keep > k && v <= k + keep);
        self.rltr.retain(|&v, _| v + keep > k && v <= k + keep);
    }

    /// The terrain pose under the prior `Ť_rv` of `vertex`, fused with it (None where the map has no ground
    /// there). The radar's mount on the ground is the mean over the teach vertices whose tracers the tracker keeps
    /// (two behind, three ahead): one vertex's would carry its moment's suspension pitch.
    pub fn terrain_fusion(
        &mut self,
        vertex: usize,
        prior_rv: &DMat4,
        t_radar_lidar: &DMat4,
        odometry_sigmas: &Vec6,
        cfg: &TerrainPrior,
    ) -> Result<Option<TerrainFusion>, LocalizeError> {
        let key = Some(([cfg.half_length_m, cfg.half_width_m], *t_radar_lidar));
        if self.mount_key != key {
            self.mounts.clear();
            self.mount_key = key;
        }
        let mut calibration = MountCalibration::default();
        let last = self.map.vertices.len() - 1;
        for v in vertex.saturating_sub(2)..=(vertex + 3).min(last) {
            if !self.mounts.contains_key(&v) {
                let mount = vertex_mount(self.tracer(v)?, t_radar_lidar, cfg);
                self.mounts.insert(v, mount);
            }
            if let Some(m) = self.mounts[&v] {
                calibration.add(m);
            }
        }
        let Some(mount) = calibration.mean() else { return Ok(None) };
        Ok(fuse(self.tracer(vertex)?, prior_rv, &mount, odometry_sigmas, cfg))
    }

    /// ‖ρ‖ + 7‖φ‖ between the lidar pose and vertex k.
    pub fn vertex_distance(&self, t_world_lidar: &DMat4, k: usize) -> f64 {
        let xi = se3::se3_log(&(se3::inverse(&self.map.vertices[k].pose()) * *t_world_lidar));
        let (rho, phi) = se3::split(&xi);
        rho.length() + 7.0 * phi.length()
    }
}

/// Aligns the frames of one repeat sequence.
pub struct Tracker<'a> {
    pub seq: &'a Sequence,
    pub odometry: Odometry,
    pub model: Option<&'a LoadedModel>,
    /// The planar warp's z, roll, pitch solve's own forward model and scan preparation (its sidecar's filter),
    /// where it is not `model` ([`Tracker::with_out_of_plane_model`]).
    pub out_of_plane_model: Option<&'a LoadedModel>,
    pub config: LocalizeConfig,
    pub cfar: CfarConfig,
    state: TrackState,
    rejections: usize,
    accepts: usize,
    /// Last frame's estimate and its vertex.
    last: Option<(usize, usize, DMat4)>,
    /// σ of the last estimate per axis (for `propagate_prior`).
    last_sigma: Option<Vec6>,
    /// Asked to stop: the optimizer's remaining evaluations return at once and the frame is flagged.
    cancel: Option<std::sync::Arc<crate::progress::CancelFlag>>,
    /// While set, the optimizer waits before each evaluation (the viewer gives its frame jobs both cores).
    pause: Option<std::sync::Arc<crate::progress::CancelFlag>>,
}

/// Reads the sequence's radar odometry, naming what it needs when absent.
pub fn read_odometry(seq: &Sequence) -> Result<Odometry, LocalizeError> {
    let path = seq.root.join(crate::dataset::odometry::RELATIVE_PATH);
    if !path.exists() {
        return Err(LocalizeError::Input {
            path,
            problem: "missing: localization needs the radar odometry of the repeat sequence (one row per radar frame: \
                      time_us,x,y,yaw,vx,vy,omega; `drlisa simulate` writes it)"
                .into(),
        });
    }
    Ok(Odometry::read(&path)?)
}

impl<'a> Tracker<'a> {
    pub fn new(
        seq: &'a Sequence,
        model: Option<&'a LoadedModel>,
        config: LocalizeConfig,
    ) -> Result<Tracker<'a>, LocalizeError> {
        config.validate().map_err(LocalizeError::Config)?;
        if config.method == Method::Drlisa && model.is_none() {
            return Err(LocalizeError::Config("the drlisa method needs a forward model (--model)".into()));
        }
        let odometry = read_odometry(seq)?;
        Ok(Tracker {
            seq,
            odometry,
            model,
            out_of_plane_model: None,
            config,
            cfar: CfarConfig::default(),
            state: TrackState::Tracking,
            rejections: 0,
            accepts: 0,
            last: None,
            last_sigma: None,
            cancel: None,
            pause: None,
        })
    }

    /// Solves z, roll and pitch with `model` instead of the main one: the planar warp's second stage then renders
    /// `model`'s patches and compares its predictions with the scan prepared as `model` was trained (its sidecar's
    /// filter settings, e.g. a model trained with `--no-filter` on the raw power, whose ground clutter carries
    /// what a 2-D radar says out of plane). The gating's coverage stays the main model's, from one more
    /// evaluation of it at the estimate. Needs the planar warp with an out-of-plane budget.
    pub fn with_out_of_plane_model(mut self, model: &'a LoadedModel) -> Result<Tracker<'a>, LocalizeError> {
        match self.config.planar_warp {
            Some(w) if self.config.method == Method::Drlisa && w.out_of_plane_budget > 0 => {}
            _ => {
                return Err(LocalizeError::Config(
                    "an out-of-plane model needs the drlisa method's planar warp with a z, roll, pitch budget \
                     above 0 (--planar-warp STRIDE:BUDGET)"
                        .into(),
                ));
            }
        }
        self.out_of_plane_model = Some(model);
        Ok(self)
    }

    /// Lets `flag` interrupt a frame's optimization (the viewer's cancel button, closing the window).
    pub fn set_cancel(&mut self, flag: std::sync::Arc<crate::progress::CancelFlag>) {
        self.cancel = Some(flag);
    }

    /// While `flag` is set the optimizer waits before each evaluation; the time waited is recorded as the
    /// frame's `paused_s` and left out of its `frame_s`.
    pub fn set_pause(&mut self, flag: std::sync::Arc<crate::progress::CancelFlag>) {
        self.pause = Some(flag);
    }

    fn cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(|c| c.is_set())
    }

    /// Continues as if frame `k_prev` had been localized at `t_rv` against `vertex` (to re-run one frame).
    pub fn resume_from(&mut self, k_prev: usize, vertex: usize, t_rv: DMat4) {
        self.last = Some((k_prev, vertex, t_rv));
    }

    fn odometry_index(&self, k: usize) -> Result<usize, LocalizeError> {
        let t = self.seq.radar[k].timestamp_us;
        self.odometry.rows.binary_search_by_key(&t, |r| r.time_us).map_err(|_| LocalizeError::Input {
            path: self.seq.root.join(crate::dataset::odometry::RELATIVE_PATH),
            problem: format!("no odometry row for radar frame {k} ({t} µs)"),
        })
    }

    /// Ground-truth `T_radar←vertex` of frame k, when the sequence has radar poses.
    pub fn ground_truth(&self, maps: &MapContext, k: usize, vertex: usize) -> Option<DMat4> {
        let t_wr = self.seq.gt_pose(crate::dataset::Sensor::Radar, self.seq.radar[k].timestamp_us)?;
        Some(se3::inverse(&t_wr) * maps.map.vertices[vertex].pose())
    }

    /// The prior of frame `k` and its vertex, before alignment.
    pub fn prior(&self, maps: &MapContext, k: usize, init: InitialPose) -> Result<(usize, DMat4), LocalizeError> {
        if k >= self.seq.radar.len() {
            return Err(LocalizeError::Input {
                path: self.seq.root.join("radar"),
                problem: format!("no radar frame {k}: the sequence has {}", self.seq.radar.len()),
            });
        }
        let t_rl = self.seq.calib.t_radar_lidar;
        match self.last {
            Some((k_prev, v, t_rv)) => {
                let (a, b) = (self.odometry_index(k)?, self.odometry_index(k_prev)?);
                let prior = self.odometry.delta(a, b) * t_rv;
                let t_wl = maps.map.vertices[v].pose() * se3::inverse(&prior) * t_rl;
                let v2 = maps.map.nearest_vertex(&t_wl, v);
                Ok((v2, prior * maps.map.relative(v, v2)))
            }
            None => {
                let t_wr = match init {
                    InitialPose::Given(t) => t,
                    InitialPose::GroundTruth => {
                        let t = self.seq.radar[k].timestamp_us;
                        self.seq.gt_pose(crate::dataset::Sensor::Radar, t).ok_or_else(|| LocalizeError::Input {
                            path: self.seq.root.join("applanix/radar_poses.csv"),
                            problem: format!("no ground-truth pose at the first frame ({t} µs) to initialize from"),
                        })?
                    }
                };
                // The forward search of later frames may stop early: the first frame scans the whole map.
                let t_wl = t_wr * t_rl;
                let v = (0..maps.map.vertices.len())
                    .min_by(|&a, &b| maps.vertex_distance(&t_wl, a).total_cmp(&maps.vertex_distance(&t_wl, b)))
                    .unwrap_or(0);
                Ok((v, se3::inverse(&t_wr) * maps.map.vertices[v].pose()))
            }
        }
    }

    /// Reads and prepares frame k's scan (range offset, Doppler from the odometry velocity, filter, ΔTᵢ).
    pub fn measured_scan(&self, k: usize) -> Result<(PolarScan, MeasuredScan), LocalizeError> {
        let png = self.seq.radar_scan(k)?;
        self.prepare_scan(k, &png)
    }

    /// Frame `k`'s scan from `png` instead of its file (an oracle's rendering), prepared as the file's would be.
    pub fn prepare_scan(
        &self,
        k: usize,
        png: &crate::dataset::RadarPng,
    ) -> Result<(PolarScan, MeasuredScan), LocalizeError> {
        let polar = PolarScan::from_png(png, resolution_for_stamp(self.seq.radar[k].timestamp_us));
        let base = match self.model {
            Some(m) => m.sidecar.filter,
            None => crate::radar::FilterConfig::default(),
        };
        let filter = match self.config.filter {
            Some(f) => {
                crate::radar::FilterConfig { normalization: base.normalization, output_bins: base.output_bins, ..f }
            }
            None => base,
        };
        let scan = self.prepare_polar(k, &polar, &filter)?;
        Ok((polar, scan))
    }

    /// Frame `k`'s polar scan corrected and filtered with `filter` (ΔTᵢ from the odometry's velocity).
    fn prepare_polar(
        &self,
        k: usize,
        polar: &PolarScan,
        filter: &crate::radar::FilterConfig,
    ) -> Result<MeasuredScan, LocalizeError> {
        let vel = self.odometry.rows[self.odometry_index(k)?].body_velocity();
        let misc = &self.seq.calib.misc;
        Ok(MeasuredScan::prepare(polar, misc.radar_offset, misc.radar_doppler_beta, &vel, filter))
    }

    /// The prior a frame is aligned with: the odometry's pose and the configured σ, the σ grown from the last
    /// estimate's (`propagate_prior`), the terrain fused into z, roll, pitch (`terrain`); with the terrain's reason.
    fn frame_prior(
        &self,
        maps: &mut MapContext,
        vertex: usize,
        odometry_prior: &DMat4,
        first: bool,
    ) -> Result<(DMat4, Prior, Option<String>), LocalizeError> {
        let mut frame_prior = self.config.prior;
        if self.config.propagate_prior
            && !first
            && let Some(last) = self.last_sigma
        {
            let odo = frame_prior.sigmas();
            let (_, hi) = self.config.bounds();
            let grown: Vec6 = std::array::from_fn(|j| (last[j].powi(2) + odo[j].powi(2)).sqrt().min(hi[j] / 2.0));
            frame_prior.sigma_m = [grown[0], grown[1], grown[2]];
            frame_prior.sigma_deg = [grown[3].to_degrees(), grown[4].to_degrees(), grown[5].to_degrees()];
        }
        let Some(t) = self.config.terrain.filter(|_| !first) else {
            return Ok((*odometry_prior, frame_prior, None));
        };
        let t_rl = self.seq.calib.t_radar_lidar;
        Ok(match maps.terrain_fusion(vertex, odometry_prior, &t_rl, &frame_prior.sigmas(), &t)? {
            Some(f) => {
                frame_prior.sigma_m[2] = f.sigmas[0];
                frame_prior.sigma_deg[0] = f.sigmas[1].to_degrees();
                frame_prior.sigma_deg[1] = f.sigmas[2].to_degrees();
                let o = f.terrain_offset;
                let reason = format!(
                    "{TERRAIN_REASON} {:+.3} m, roll {:+.3}°, pitch {:+.3}° from the odometry prior",
                    o[0],
                    o[1].to_degrees(),
                    o[2].to_degrees()
                );
                (f.prior, frame_prior, Some(reason))
            }
            None => {
                (*odometry_prior, frame_prior, Some("terrain: no ground under the prior, odometry prior kept".into()))
            }
        })
    }

    /// Localizes frame `k` (frames must come in increasing order; the first one is initialized).
    pub fn step(&mut self, maps: &mut MapContext, k: usize, init: InitialPose) -> Result<FrameRecord, LocalizeError> {
        let t0 = Instant::now();
        let first = self.last.is_none();
        let (vertex, odometry_prior) = self.prior(maps, k, init)?;
        maps.evict(vertex, 3);
        let radar_us = self.seq.radar[k].timestamp_us;
        let t_rl = self.seq.calib.t_radar_lidar;
        let (prior, frame_prior, terrain_reason) = self.frame_prior(maps, vertex, &odometry_prior, first)?;
        let mut rec = FrameRecord {
            frame: k,
            radar_us,
            vertex,
            ref_lidar_us: maps.map.vertices[vertex].lidar_us,
            state: self.state,
            status: FrameStatus::Initialized,
            reasons: Vec::new(),
            prior: se3::to_rows4(&prior),
            estimate: se3::to_rows4(&prior),
            eps: [0.0; 6],
            cost_prior: f64::NAN,
            cost_final: f64::NAN,
            evaluations: 0,
            cache_hits: 0,
            warped_evaluations: 0,
            times: FrameTimes::default(),
            coverage_prior: Coverage::default(),
            coverage_final: Coverage::default(),
            inv_cov: None,
            prior_error: None,
            prior_sigma: [0.0; 6],
            error: None,
        };
        let t_wl = maps.map.vertices[vertex].pose() * se3::inverse(&prior) * t_rl;
        let near = maps.vertex_distance(&t_wl, vertex);
        rec.prior_sigma = frame_prior.sigmas();
        rec.reasons.extend(terrain_reason);
        if first {
            rec.reasons.push("initial pose".into());
        } else if near > self.config.max_submap_distance_m {
            rec.status = FrameStatus::NoSubmap;
            rec.reasons.push(format!("nearest vertex {vertex} is {near:.1} m away"));
        } else {
            match self.config.method {
                Method::Drlisa => self.align_drlisa(maps, k, &prior, &frame_prior, &mut rec)?,
                Method::Rltr => self.align_rltr(maps, k, &prior, &mut rec)?,
            }
        }
        if let Some(gt) = self.ground_truth(maps, k, vertex) {
            rec.prior_error = Some(pose_error(&prior, &gt));
            rec.error = Some(pose_error(&rec.estimate_pose(), &gt));
        }
        rec.state = self.state;
        self.last = Some((k, vertex, rec.estimate_pose()));
        self.last_sigma = Some(match &rec.inv_cov {
            Some(m) => std::array::from_fn(|j| 1.0 / m.0[j][j].max(1e-300).sqrt()),
            None => rec.prior_sigma,
        });
        rec.times.frame_s = (t0.elapsed().as_secs_f64() - rec.times.paused_s).max(0.0);
        let e = &rec.times.eval;
        rec.times.optimizer_s =
            (rec.times.frame_s - rec.times.preprocess_s - e.render_s - e.inference_s - e.residual_s).max(0.0);
        Ok(rec)
    }

    fn lambda(&self) -> f64 {
        match self.state {
            TrackState::Tracking => self.config.prior.lambda,
            TrackState::Recovery => self.config.gating.recovery_lambda,
        }
    }

    fn align_drlisa(
        &mut self,
        maps: &mut MapContext,
        k: usize,
        prior: &DMat4,
        frame_prior: &Prior,
        rec: &mut FrameRecord,
    ) -> Result<(), LocalizeError> {
        let loaded = self.model.expect("checked in new");
        let tp = Instant::now();
        let (polar, scan) = self.measured_scan(k)?;
        // The out-of-plane model's own view of the same scan (prepared as it was trained).
        let oop_scan = match self.out_of_plane_model {
            Some(m) => Some((m, self.prepare_polar(k, &polar, &m.sidecar.filter)?)),
            None => None,
        };
        rec.times.preprocess_s = tp.elapsed().as_secs_f64();
        if scan.evidence_bins == 0 {
            rec.status = FrameStatus::EmptyScan;
            rec.reasons.push("no bin above the filter threshold".into());
            return Ok(());
        }
        let tracer = maps.tracer(rec.vertex)?;
        let lambda = self.lambda();
        let model_cost = |model, scan, config: &LocalizeConfig| {
            let mut cost = ScanCost::new(tracer, model, scan, *prior, config);
            cost.prior = Prior { lambda, ..*frame_prior };
            cost
        };
        let stage_cost = |config: &LocalizeConfig| model_cost(loaded, &scan, config);
        let cost = stage_cost(&self.config);
        let gating = self.config.gating;
        let times = RefCell::new(EvalTimes::default());
        let coverage: RefCell<Vec<(Vec6, Coverage)>> = RefCell::new(Vec::new());
        let (cancel, pause) = (self.cancel.clone(), self.pause.clone());
        let paused = std::cell::Cell::new(0.0);
        let objective = |cost, record_coverage| Objective {
            cost,
            record_coverage,
            active_level: gating.active_level,
            times: &times,
            coverage: &coverage,
            paused: &paused,
            cancel: cancel.clone(),
            pause: pause.clone(),
        };
        let (lo, hi) = self.config.bounds();
        let imfil = self.config.imfil;
        let mut curvature = None;
        let mut warped_evaluations = 0;
        let (result, cost_prior) = match (self.config.planar_warp, self.config.coarse) {
            (Some(w), _) => {
                let oop_config = LocalizeConfig { azimuth_stride: w.out_of_plane_stride, ..self.config };
                let mut oop_cost = match &oop_scan {
                    Some((m, s)) => model_cost(m, s, &oop_config),
                    None => stage_cost(&oop_config),
                };
                oop_cost.scale_to_scan = w.out_of_plane_scaled_to_scan;
                let separate = oop_scan.is_some();
                let solve = PlanarWarpSolve {
                    stage: w,
                    fine: &objective(&cost, true),
                    // The gating's coverage is the main model's: another model's activity means another thing.
                    out_of_plane: &objective(&oop_cost, !separate),
                    separate_out_of_plane: separate,
                    imfil,
                    bounds: (lo, hi),
                    times: &times,
                };
                let s = solve.run()?;
                curvature = Some(s.curvature);
                warped_evaluations = s.warped_evaluations;
                (s.result, s.cost_prior)
            }
            (None, None) => {
                let f = objective(&cost, true);
                let r = minimize(|x| f.eval(x), &[0.0; 6], &lo, &hi, &imfil).map_err(LocalizeError::Config)?;
                let prior_value = r.history.first().map_or(f64::NAN, |h| h.1);
                (r, prior_value)
            }
            (None, Some(c)) => {
                let coarse_cost = stage_cost(&LocalizeConfig { azimuth_stride: c.azimuth_stride, ..self.config });
                let coarse_opt = ImfilOptions { scale_depth: c.last_scale, budget: c.budget, ..imfil };
                let coarse_f = objective(&coarse_cost, false);
                let coarse =
                    minimize(|x| coarse_f.eval(x), &[0.0; 6], &lo, &hi, &coarse_opt).map_err(LocalizeError::Config)?;
                // On the full stride's azimuths the coarse estimate can be worse than the prior (the sparse cost
                // is noisier): the fine stage starts from whichever of the two is better there.
                let fine_f = objective(&cost, true);
                let zero = vec![0.0; 6];
                let at_prior = fine_f.eval(&zero);
                let at_coarse = if same_point(&coarse.x, &zero) { at_prior } else { fine_f.eval(&coarse.x) };
                let known = [(zero, at_prior), (coarse.x.clone(), at_coarse)];
                let start = if known[1].1 < known[0].1 { &known[1] } else { &known[0] };
                let repeats = std::cell::Cell::new(0);
                let fine_eval = |x: &[f64]| match known.iter().find(|(p, _)| same_point(p, x)) {
                    Some((_, v)) => {
                        repeats.set(repeats.get() + 1);
                        *v
                    }
                    None => fine_f.eval(x),
                };
                let left = imfil.budget.saturating_sub(coarse.evaluations + 2).max(13);
                let fine_opt = ImfilOptions { scale_start: c.last_scale + 1, budget: left, ..imfil };
                let mut fine = minimize(fine_eval, &start.0, &lo, &hi, &fine_opt).map_err(LocalizeError::Config)?;
                let extra = if same_point(&coarse.x, &known[0].0) { 1 } else { 2 };
                fine.evaluations += coarse.evaluations + extra - repeats.get();
                fine.cache_hits += coarse.cache_hits + repeats.get();
                fine.iterations += coarse.iterations;
                for (x, v) in &known {
                    if !fine.history.iter().any(|h| same_point(&h.0, x)) {
                        fine.history.push((x.clone(), *v));
                    }
                }
                (fine, known[0].1)
            }
        };
        if self.cancelled() {
            return Err(Cancelled.into());
        }
        rec.times.eval = *times.borrow();
        rec.times.paused_s = paused.get();
        rec.evaluations = result.evaluations;
        rec.cache_hits = result.cache_hits;
        rec.warped_evaluations = warped_evaluations;
        rec.cost_prior = cost_prior;
        rec.cost_final = result.f;
        let eps: Vec6 = std::array::from_fn(|j| result.x[j]);
        rec.eps = eps;
        let cov = coverage.borrow();
        let find = |e: &Vec6| cov.iter().find(|(x, _)| same_point(x, e)).map(|c| c.1).unwrap_or_default();
        rec.coverage_prior = find(&[0.0; 6]);
        rec.coverage_final = find(&eps);
        if !rec.cost_prior.is_finite() || rec.cost_prior >= f64::MAX / 8.0 {
            rec.status = FrameStatus::NanCost;
            rec.reasons.push("the cost at the prior is not finite".into());
            return Ok(());
        }
        let curvature = curvature.unwrap_or_else(|| {
            let c = axis_curvature(&result.history, &eps, result.f);
            std::array::from_fn(|i| c[i])
        });
        if self.config.covariance
            && let Some((m, fallback)) = from_curvature(&curvature, &cost.prior)
        {
            rec.inv_cov = Some(m);
            if fallback.iter().any(|f| *f) {
                rec.reasons.push(format!("covariance: prior curvature on axes {:?}", axes(&fallback)));
            }
        }
        let prediction_reasons = gating.prediction_reasons(&rec.coverage_prior, &rec.coverage_final);
        self.gate(prior, &eps, prediction_reasons, rec);
        Ok(())
    }

    fn align_rltr(
        &mut self,
        maps: &mut MapContext,
        k: usize,
        prior: &DMat4,
        rec: &mut FrameRecord,
    ) -> Result<(), LocalizeError> {
        let tp = Instant::now();
        let png = self.seq.radar_scan(k)?;
        let polar = PolarScan::from_png(&png, resolution_for_stamp(self.seq.radar[k].timestamp_us));
        let odo = self.odometry.rows[self.odometry_index(k)?];
        let vel = odo.body_velocity();
        let v = glam::DVec3::new(vel[0], vel[1], vel[2]);
        let misc = &self.seq.calib.misc;
        let velocity = move |_: usize| v;
        let corrected = correct_ranges(&polar, misc.radar_offset, misc.radar_doppler_beta, Some(&velocity));
        let points = extract_points(&corrected, &self.cfar);
        let points = crate::radar::cfar::motion_compensate(&points, &vel, polar.reference_time_us());
        rec.times.preprocess_s = tp.elapsed().as_secs_f64();
        if points.len() < self.config.rltr.min_points {
            rec.status = FrameStatus::EmptyScan;
            rec.reasons.push(format!("{} CFAR points", points.len()));
            return Ok(());
        }
        let cfg = self.config.rltr;
        let map = maps.rltr_map(rec.vertex)?;
        let te = Instant::now();
        let fit = align_se2(&points, map, prior, &cfg);
        rec.times.eval.residual_s = te.elapsed().as_secs_f64();
        rec.evaluations = fit.iterations;
        rec.cost_prior = fit.cost_initial;
        rec.cost_final = fit.cost_final;
        if fit.matched < cfg.min_points {
            rec.status = FrameStatus::Rejected;
            rec.reasons.push(format!("ICP matched {} of {} points", fit.matched, points.len()));
            self.reject(rec);
            return Ok(());
        }
        rec.eps = fit.eps;
        rec.inv_cov = fit.inv_cov;
        self.gate(prior, &fit.eps, Vec::new(), rec);
        Ok(())
    }

    /// Applies the jump gate and the state machine; `prediction_reasons` reject in both states.
    fn gate(&mut self, prior: &DMat4, eps: &Vec6, prediction_reasons: Vec<String>, rec: &mut FrameRecord) {
        let g = self.config.gating;
        let mut jump = Vec::new();
        for (j, name) in ["x", "y", "z", "roll", "pitch", "yaw"].iter().enumerate() {
            let (v, limit) = if j < 3 { (eps[j], g.max_jump_m) } else { (eps[j].to_degrees(), g.max_jump_deg) };
            if v.abs() > limit {
                jump.push(format!("jump: {name} {v:+.3} beyond ±{limit}"));
            }
        }
        let reject =
            g.enabled && (!prediction_reasons.is_empty() || (self.state == TrackState::Tracking && !jump.is_empty()));
        rec.reasons.extend(prediction_reasons);
        rec.reasons.extend(jump.iter().cloned());
        if reject {
            rec.status = FrameStatus::Rejected;
            self.reject(rec);
            return;
        }
        rec.status = FrameStatus::Accepted;
        rec.estimate = se3::to_rows4(&(se3::se3_exp(eps) * *prior));
        self.rejections = 0;
        if self.state == TrackState::Recovery {
            self.accepts = if jump.is_empty() { self.accepts + 1 } else { 0 };
            if self.accepts >= g.accepts_to_track {
                self.state = TrackState::Tracking;
                self.accepts = 0;
            }
        }
    }

    fn reject(&mut self, rec: &mut FrameRecord) {
        self.rejections += 1;
        self.accepts = 0;
        if self.state == TrackState::Tracking && self.rejections >= self.config.gating.rejections_to_recover {
            self.state = TrackState::Recovery;
        }
        rec.inv_cov = None;
    }
}

fn axes(flags: &[bool; 6]) -> Vec<&'static str> {
    ["x", "y", "z", "roll", "pitch", "yaw"].iter().zip(flags).filter(|(_, f)| **f).map(|(n, _)| *n).collect()
}

/// Coverage of a prediction: active azimuths (≥ 3 bins above `level`) and the measured evidence outside them.
pub fn prediction_coverage(cost: &ScanCost, pred: &[f32], level: f32) -> Coverage {
    let n_r = cost.scan.n_r;
    let (mut active, mut evidence, mut missed) = (0usize, 0f64, 0f64);
    for (k, &i) in cost.azimuths.iter().enumerate() {
        let on = pred[k * n_r..(k + 1) * n_r].iter().filter(|&&p| p > level).count() >= 3;
        let e: f64 = cost.scan.row(i).iter().map(|&v| v as f64).sum();
        evidence += e;
        if on {
            active += 1;
        } else {
            missed += e;
        }
    }
    Coverage {
        active_fraction: active as f64 / cost.azimuths.len().max(1) as f64,
        mismatch: if evidence > 0.0 { missed / evidence } else { 0.0 },
    }
}

/// `[x, y, z (m), roll, pitch, yaw (°)]` of `log(T · T_gt⁻¹)`.
pub fn pose_error(t: &DMat4, gt: &DMat4) -> [f64; 6] {
    let xi = se3::se3_log(&(*t * se3::inverse(gt)));
    [xi[0], xi[1], xi[2], xi[3].to_degrees(), xi[4].to_degrees(), xi[5].to_degrees()]
}

/// Runs the tracker over `frames` of the sequence.
pub fn localize_sequence(
    seq: &Sequence,
    maps: &mut MapContext,
    model: Option<&LoadedModel>,
    config: LocalizeConfig,
    frames: std::ops::Range<usize>,
    init: InitialPose,
    progress: &dyn Progress,
) -> Result<Vec<FrameRecord>, LocalizeError> {
    let mut tracker = Tracker::new(seq, model, config)?;
    let frames = frames.start.min(seq.radar.len())..frames.end.min(seq.radar.len());
    if frames.is_empty() {
        return Err(LocalizeError::Input {
            path: seq.root.join("radar"),
            problem: format!("no radar frames in the requested range (the sequence has {})", seq.radar.len()),
        });
    }
    let total = frames.len() as u64;
    let mut out = Vec::with_capacity(frames.len());
    for (n, k) in frames.enumerate() {
        if progress.cancelled() {
            return Err(Cancelled.into());
        }
        progress.update(&format!("{}: frame {k}", seq.name), n as u64, total);
        out.push(tracker.step(maps, k, init)?);
    }
    progress.update(&format!("{}: done", seq.name), total, total);
    Ok(out)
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

/// `diag(1/σⱼ²)`: what is known about a frame that was only dead-reckoned (optimistic: drift is not modelled).
pub fn prior_information(prior: &Prior) -> Mat6 {
    let s = prior.sigmas();
    let mut m = [[0.0; 6]; 6];
    for j in 0..6 {
        m[j][j] = 1.0 / (s[j] * s[j]);
    }
    Mat6(m)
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
            model: None,
            out_of_plane_model: None,
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {} frames ({:?}): {} accepted, {} rejected, {} flagged, {} in recovery",
            self.sequence,
            self.frames,
            self.config.method,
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
        line(f, "estimate", &self.rms_error)?;
        line(f, "prior   ", &self.rms_prior_error)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cov(active_fraction: f64, mismatch: f64) -> Coverage {
        Coverage { active_fraction, mismatch }
    }

    #[test]
    fn the_prediction_gate_blames_the_estimate_only_for_what_it_made_worse() {
        let g = GatingConfig::default();
        // Plausible: as much coverage as the prior, little evidence missed.
        assert!(g.prediction_reasons(&cov(0.8, 0.1), &cov(0.8, 0.1)).is_empty());
        // The prediction moved off the evidence: mismatch above 0.6 and 0.1 above the prior's.
        let r = g.prediction_reasons(&cov(0.8, 0.3), &cov(0.8, 0.7));
        assert_eq!(r, ["observed mismatch: 0.70 of the evidence unpredicted, 0.30 at the prior"]);
        // Open terrain: the model predicts no return at the prior either; the estimate changed nothing of that.
        assert!(g.prediction_reasons(&cov(0.1, 0.9), &cov(0.1, 0.92)).is_empty());
        // The reference's absolute test is a negative rise.
        let reference = GatingConfig { max_mismatch_rise: -1.0, ..g };
        assert_eq!(reference.prediction_reasons(&cov(0.1, 0.9), &cov(0.1, 0.92)).len(), 1);
        // Coverage collapse: below 0.75 of the prior's and more than 0.2 lower.
        let r = g.prediction_reasons(&cov(0.9, 0.1), &cov(0.6, 0.1));
        assert_eq!(r, ["coverage collapse: 0.60 of azimuths active, 0.90 at the prior"]);
        assert!(g.prediction_reasons(&cov(0.3, 0.1), &cov(0.2, 0.1)).is_empty(), "a drop of 0.1 is no collapse");
    }
}
