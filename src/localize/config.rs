//! The localizer's configuration: one [`LocalizeConfig`] with its stages, and the named presets it starts from.
//!
//! `best` (the default of the CLI and the viewer) is the most accurate configuration measured on two cores;
//! `paper` is the paper's own. A `--config` file or the CLI's flags overlay a preset; `--print-config` prints
//! the result as the JSON that `--config` reads.

use super::cost::Prior;
use super::imfil::ImfilOptions;
use super::rltr::RltrConfig;
use super::terrain::TerrainPrior;
use super::tracker::Coverage;
use crate::se3::Vec6;
use serde::{Deserialize, Serialize};

/// A named starting configuration of the localizer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The best configuration measured: planar warp for x, y, yaw, the map's ground for z, roll, pitch, the
    /// prior's σ propagated from the last estimate ([`LocalizeConfig::best`]).
    #[default]
    Best,
    /// The paper's faithful configuration: the 6-D solve on all 400 azimuths ([`LocalizeConfig::paper`]).
    Paper,
}

impl Preset {
    pub const ALL: [Preset; 2] = [Preset::Best, Preset::Paper];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Best => "best",
            Preset::Paper => "paper",
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| format!("`{s}`: expected one of best, paper"))
    }
}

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

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Drlisa => "drlisa",
            Method::Rltr => "rltr",
        }
    }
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
    /// pulled the fast configuration's z to 2.1× the faithful solve's error on the bench's worlds; see
    /// docs/results.md, Benchmarks).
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

/// The motion check (an extension): the odometry's step to a frame against the constant-velocity step of the
/// last two frames the localizer placed. Where they part by more than `threshold_m`, the frame's prior and the
/// body velocity its scan is corrected with (Doppler, motion compensation) are the constant-velocity step's.
/// That step turns as the odometry's does: a gyro, or the registration's yaw rate, follows a turn's changing
/// rate, while the odometry's speed is what degenerates where the scene does not constrain the motion along
/// the road (docs/localization.md, "The motion check").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MotionCheck {
    /// The steps part by more than this at the frame, m. Default 0.2 (the gating's jump limit: an odometry step
    /// off by less is one the alignment may still correct).
    pub threshold_m: f64,
    /// The localizer's velocity counts only once it has placed this many frames in a row: its first estimates
    /// after the initial pose or a recovery still carry part of the prior's error, and a step extrapolated from
    /// two of them doubles it. Default 5.
    pub after_frames: usize,
}

impl Default for MotionCheck {
    fn default() -> Self {
        MotionCheck { threshold_m: 0.2, after_frames: 5 }
    }
}

impl std::str::FromStr for MotionCheck {
    type Err = String;

    /// `THRESHOLD_M`, e.g. `0.2`.
    fn from_str(s: &str) -> Result<Self, String> {
        let threshold_m = s.trim().parse().map_err(|_| format!("`{s}`: expected a threshold in m, e.g. 0.2"))?;
        Ok(MotionCheck { threshold_m, ..MotionCheck::default() })
    }
}

/// Everything `drlisa localize` can tune. [`Default`] is the `best` preset; [`LocalizeConfig::paper`] the paper's.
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
    /// Check the odometry's step against the localizer's own constant-velocity motion ([`MotionCheck`]; an
    /// extension). Default None.
    pub motion_check: Option<MotionCheck>,
    /// Motion-compensate each scan with its yaw rate changing through the sweep at the rate the odometry's
    /// neighbouring frames give (their yaw rates' central difference), instead of the paper's constant velocity;
    /// an extension, for fast changes of the turn rate (docs/results.md, the real drive's turn). Default false (the
    /// `best` preset: true).
    pub yaw_acceleration: bool,
}

impl Default for LocalizeConfig {
    /// The `best` preset: what `drlisa localize` and the viewer run unless told otherwise.
    fn default() -> Self {
        LocalizeConfig::preset(Preset::Best)
    }
}

impl LocalizeConfig {
    /// The configuration a preset names. Every default of the localizer is written here or in the stage types'
    /// own `Default`s; the CLI, the viewer and config files overlay them.
    pub fn preset(preset: Preset) -> Self {
        match preset {
            Preset::Paper => LocalizeConfig::paper(),
            Preset::Best => LocalizeConfig::best(),
        }
    }

    /// The paper's configuration, as the authors' reference code runs it: the 6-D IMFIL solve on all 400
    /// azimuths with the reference's 60-evaluation budget, the SE(2)-odometry prior with the paper's σ and λ,
    /// pose gating on.
    pub fn paper() -> Self {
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
            motion_check: None,
            yaw_acceleration: false,
        }
    }

    /// The best configuration measured (docs/results.md, "Localization"): x, y, yaw on one warped prediction of
    /// all 400 azimuths, z, roll, pitch from the teach map's ground, each prior's σ grown from the last
    /// estimate's with σ_yaw 0.2° instead of the paper's 0.05°, the odometry checked against the localizer's own
    /// motion, the scans compensated with their yaw rate changing. Five departures from [`LocalizeConfig::paper`]:
    /// the same as `drlisa localize --preset paper --planar-warp 8:0 --terrain-prior --propagate-prior --sigma-deg
    /// 1,1,0.2 --motion-check --yaw-acceleration`.
    pub fn best() -> Self {
        let mut cfg = LocalizeConfig {
            planar_warp: Some(PlanarWarpStage { out_of_plane_budget: 0, ..PlanarWarpStage::default() }),
            terrain: Some(TerrainPrior::default()),
            propagate_prior: true,
            motion_check: Some(MotionCheck::default()),
            yaw_acceleration: true,
            ..LocalizeConfig::paper()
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
        if let Some(m) = self.motion_check
            && !(m.threshold_m.is_finite() && m.threshold_m > 0.0)
        {
            return Err(format!("the motion check's threshold must be positive, got {} m", m.threshold_m));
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

impl LocalizeConfig {
    /// `self` with the fields of a JSON configuration (the `--config` file, or a `<sequence>.summary.json`'s
    /// `"config"`) laid over it: fields the JSON leaves out keep `self`'s values, so a file may hold only what
    /// it changes. A field this configuration does not have is an error, not ignored.
    pub fn overlay_json(&self, json: &serde_json::Value) -> Result<LocalizeConfig, String> {
        let mut merged = serde_json::to_value(self).map_err(|e| e.to_string())?;
        overlay(&mut merged, json, "")?;
        let cfg: LocalizeConfig = serde_json::from_value(merged).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }
}

impl LocalizeConfig {
    /// `self` with the configuration file at `path` laid over it (as [`LocalizeConfig::overlay_json`]); the error
    /// names the file.
    pub fn overlay_file(&self, path: &std::path::Path) -> Result<LocalizeConfig, String> {
        let bad = |e: String| format!("{}: not a localization configuration: {e}", path.display());
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        self.overlay_json(&json).map_err(bad)
    }
}

/// Lays `top` over `base` object by object; `path` names the field for errors.
fn overlay(base: &mut serde_json::Value, top: &serde_json::Value, path: &str) -> Result<(), String> {
    use serde_json::Value;
    match (base, top) {
        (Value::Object(b), Value::Object(t)) => {
            for (k, v) in t {
                let here = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                match b.get_mut(k) {
                    Some(slot) => overlay(slot, v, &here)?,
                    None => return Err(format!("unknown setting `{here}`")),
                }
            }
            Ok(())
        }
        (b, t) => {
            *b = t.clone();
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_preset_is_the_paper_with_five_departures() {
        let (best, paper) = (LocalizeConfig::best(), LocalizeConfig::paper());
        assert_eq!(LocalizeConfig::default(), best);
        let back = LocalizeConfig {
            planar_warp: None,
            terrain: None,
            propagate_prior: false,
            motion_check: None,
            yaw_acceleration: false,
            prior: Prior { sigma_deg: paper.prior.sigma_deg, ..best.prior },
            ..best
        };
        assert_eq!(back, paper);
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            LocalizeConfig::preset(p).validate().unwrap();
        }
        assert!("fast".parse::<Preset>().is_err());
    }

    #[test]
    fn a_json_overlay_changes_what_it_names_and_refuses_unknown_settings() {
        let paper = LocalizeConfig::paper();
        // A partial file: one nested field and a stage switched on with its own defaults for the rest.
        let json = serde_json::json!({ "prior": { "lambda": 1.5 }, "planar_warp": { "out_of_plane_budget": 0 } });
        let cfg = paper.overlay_json(&json).unwrap();
        assert_eq!(cfg.prior.lambda, 1.5);
        assert_eq!(cfg.prior.sigma_m, paper.prior.sigma_m);
        assert_eq!(cfg.planar_warp, Some(PlanarWarpStage { out_of_plane_budget: 0, ..PlanarWarpStage::default() }));
        assert_eq!(cfg.azimuth_stride, paper.azimuth_stride);
        // The whole configuration round-trips.
        let full = serde_json::to_value(LocalizeConfig::best()).unwrap();
        assert_eq!(paper.overlay_json(&full).unwrap(), LocalizeConfig::best());
        // A typo is an error naming the field; so is an invalid value.
        let e = paper.overlay_json(&serde_json::json!({ "prior": { "lamda": 1.0 } })).unwrap_err();
        assert!(e.contains("prior.lamda"), "{e}");
        assert!(paper.overlay_json(&serde_json::json!({ "azimuth_stride": 0 })).is_err());
        assert!(paper.overlay_json(&serde_json::json!({ "azimuth_stride": "four" })).is_err());
    }
}
