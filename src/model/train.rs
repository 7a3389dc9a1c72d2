//! Training data and the training loop.
//!
//! Inputs are range patches rendered at ground-truth per-azimuth poses from submaps built with ground-truth poses;
//! targets are the preprocessed radar rows (range- and Doppler-corrected with ground-truth velocity, filtered,
//! cropped, normalized). Patches are kept in memory as u16 centimetres and targets as sparse rows, so epochs never
//! re-trace.

use super::{ForwardModel, ModelConfig, ModelError, ModelSidecar, SIDECAR_FORMAT, SkipBranch, mse_loss};
use crate::dataset::{DatasetError, RadarPng, Sequence, radar_png::resolution_for_stamp};
use crate::map::{MapError, SubmapMap};
use crate::mesh::Tracer;
use crate::patch::{PatchConfig, PatchRenderer};
use crate::progress::{Cancelled, Progress};
use crate::radar::{FilterConfig, PolarScan, correct_ranges, preprocess};
use crate::se3;
use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Tensor, nn, nn::OptimizerConfig};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossKind {
    /// The paper's co-visibility loss.
    Covis,
    /// The co-visibility loss with negatives drawn also from bins the lidar sees and the radar does not (the
    /// paper's B excludes them, which leaves the prediction there unsupervised; see `Background::WithLidar`).
    #[serde(rename = "covis-lidar")]
    CovisLidar,
    /// The co-visibility loss with every bin the lidar sees supervised (see `Background::AllLidar`).
    #[serde(rename = "covis-occupied")]
    CovisOccupied,
    /// Plain MSE over all bins.
    Mse,
}

/// Where the training targets come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetSource {
    /// The recorded scans (the paper's; the only source real data has).
    #[default]
    Measured,
    /// Simulated sequences only: the mean prepared waveform of `draws` receptions of each scan's clean power,
    /// each with fresh speckle ([`TargetOracle::draws`]), in place of the one recorded reception.
    /// The least-squares target the recorded scan is one noisy sample of; the normalization scale stays the
    /// recorded scans', so the model predicts on their scale.
    Oracle { draws: usize },
}

impl std::str::FromStr for TargetSource {
    type Err = String;

    /// `measured` or `oracle[:DRAWS]` (default 8 draws).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected `measured` or `oracle[:DRAWS]` with DRAWS ≥ 1, e.g. oracle:8");
        match s.split_once(':') {
            None if s == "measured" => Ok(TargetSource::Measured),
            None if s == "oracle" => Ok(TargetSource::Oracle { draws: 8 }),
            Some(("oracle", n)) => match n.parse::<usize>() {
                Ok(draws) if draws >= 1 => Ok(TargetSource::Oracle { draws }),
                _ => Err(bad()),
            },
            _ => Err(bad()),
        }
    }
}

/// Training settings (defaults are the paper's).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    pub preset: String,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub loss: LossKind,
    /// Weight of a plain MSE over every bin added to a co-visibility loss. Default 0 (the paper's). The
    /// co-visibility mask leaves bins with a radar return and no lidar hit near it unsupervised, and samples
    /// the empty ones sparsely, so a model's mean level there is free (docs/results.md: `drlisa lab quality`
    /// finds the shipped model 5–6 times as bright as the radar within 20 m on the farm worlds); the MSE term
    /// pins it to the mean return, and agrees with the co-visibility targets on the bins the mask keeps.
    pub mse_weight: f64,
    pub skip: SkipBranch,
    /// The beam of the `Pattern` skip branch as asked for: its pixel size and centre elevation are the patches'
    /// (`patch_deg`, `patch_elevation_deg`), the rest is read from here. The sidecar records the beam the model used.
    pub beam: crate::model::BeamPattern,
    /// Train on filtered waveforms (off: the `--no-filter` ablation).
    pub filter: bool,
    /// Fraction of each sequence's last frames held out for validation.
    pub val_fraction: f64,
    /// Co-visibility threshold τ, window (bins) and negative ratio.
    pub tau: f64,
    pub window: i64,
    pub negatives: f64,
    pub seed: i64,
    /// Use every n-th azimuth of each scan (1 = all 400).
    pub azimuth_stride: usize,
    /// Continue from `<out>.last.safetensors` and `<out>.log.json` of an interrupted run with the same settings
    /// (weights and epoch count resume; AdamW's moment estimates restart from zero).
    pub resume: bool,
    /// Start from this model's weights instead of a random initialization (fine-tuning); its preset, skip branch,
    /// range grid and patch geometry must be the ones trained here. Ignored when `resume` continues a run.
    pub init: Option<PathBuf>,
    /// The recorded scans (default) or the simulator's mean waveform (simulated sequences only).
    pub targets: TargetSource,
    /// Examples at moved poses too (needs the oracle's targets). Default None.
    pub augment: Option<Augment>,
    /// The pose-ranking term beside the waveform loss. Default None (the paper's training).
    pub pose_contrast: Option<PoseContrast>,
    /// The pose-change term beside the waveform loss (needs the oracle's targets; not with `pose_contrast`): the
    /// same moves, and the prediction's change from the truth's to each move's fits the simulator's
    /// ([`crate::model::pose_change_loss`]). Default None.
    pub pose_change: Option<PoseContrast>,
    /// Angular pixel spacing of the patches, degrees. Default 0.1 (the paper's: 61 pixels span ±3°).
    pub patch_deg: f64,
    /// Elevation of the patches' centre row, degrees (negative: looking down). Default 0 (the paper's).
    pub patch_elevation_deg: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            preset: "fast".into(),
            epochs: 50,
            batch: 64,
            learning_rate: 5e-4,
            loss: LossKind::Covis,
            mse_weight: 0.0,
            skip: SkipBranch::Binary,
            beam: Default::default(),
            filter: true,
            val_fraction: 0.2,
            tau: 1e-2,
            window: 4,
            negatives: 10.0,
            seed: 0,
            azimuth_stride: 1,
            resume: false,
            init: None,
            targets: TargetSource::Measured,
            augment: None,
            pose_contrast: None,
            pose_change: None,
            patch_deg: 0.1,
            patch_elevation_deg: 0.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("training data: {0}")]
    Data(String),
    #[error("training cancelled")]
    Cancelled(#[from] Cancelled),
}

/// One training example: a patch (cm) and its sparse target row (bin, filtered value before normalization).
pub struct Example {
    pub patch: Vec<u16>,
    pub target: Vec<(u16, f32)>,
}

/// Spreads a frame's augmentation stream over the seed's bits.
const AUGMENT_SALT: u64 = 0xA5A5_0F0F_3C3C_9696;

/// Extra examples at poses moved off the ground truth, with the oracle's targets rendered there (simulated
/// sequences only): what the waveform does when the radar moves out of the plane, on the scene it was
/// recorded in, which recorded scans at ground truth cannot show.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// ε drawn uniformly within ±this on x, y, z, m …
    pub half_m: f64,
    /// … and on roll, pitch, yaw, degrees.
    pub half_deg: f64,
    /// Moved copies per frame, each with its own ε (beside the frame at ground truth).
    pub copies: usize,
}

impl std::str::FromStr for Augment {
    type Err = String;

    /// `HALF_M,HALF_DEG[,COPIES]`, e.g. `0.3,1` (one copy).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected HALF_M,HALF_DEG[,COPIES], e.g. 0.3,1 or 0.3,1,2 (COPIES ≥ 1)");
        let f: Vec<&str> = s.split(',').collect();
        if !(2..=3).contains(&f.len()) {
            return Err(bad());
        }
        let (Ok(half_m), Ok(half_deg)) = (f[0].parse::<f64>(), f[1].parse::<f64>()) else { return Err(bad()) };
        let copies = match f.get(2) {
            None => 1,
            Some(c) => c.parse::<usize>().map_err(|_| bad())?,
        };
        if !(half_m.is_finite() && half_deg.is_finite() && half_m >= 0.0 && half_deg >= 0.0 && copies >= 1) {
            return Err(bad());
        }
        Ok(Augment { half_m, half_deg, copies })
    }
}

/// Spreads a frame's pose-contrast moves over the seed's bits.
const CONTRAST_SALT: u64 = 0x5EED_C0DE_0BAD_F00D;

/// The out-of-plane components of ε the pose-ranking term moves: z, roll, pitch.
pub const CONTRAST_AXES: [usize; 3] = [2, 3, 4];

/// A pose-ranking term beside the waveform loss (an addition to the paper's training, which fits waveforms only):
/// the localizer minimizes J_radar over poses, so a model is only as good as the basin its predictions make. Each
/// training frame also gets its patches rendered at the ground truth moved by ±δ along z, roll and pitch (one |δ|
/// per frame and axis, drawn uniformly in [HALF/4, HALF], moved as the localizer moves a scan); every step, the
/// model predicts AZIMUTHS random azimuths of one frame at the truth and at the six moves, and
/// [`crate::model::pose_ranking_loss`] asks the recorded scan's cost to be lowest at the truth. The targets stay
/// the recorded scans, so this works on real data too.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseContrast {
    /// Weight of the ranking term against the waveform loss.
    pub weight: f64,
    /// Largest |δ| on z, m …
    pub half_m: f64,
    /// … and on roll and pitch, degrees.
    pub half_deg: f64,
    /// Azimuths of a frame per step.
    pub azimuths: usize,
}

impl std::str::FromStr for PoseContrast {
    type Err = String;

    /// `WEIGHT[,HALF_M,HALF_DEG[,AZIMUTHS]]`, e.g. `0.01` (0.3 m, 1°, 16 azimuths).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("`{s}`: expected WEIGHT[,HALF_M,HALF_DEG[,AZIMUTHS]], e.g. 0.01 or 0.01,0.3,1,16 (all > 0)");
        let f: Vec<&str> = s.split(',').collect();
        if ![1, 3, 4].contains(&f.len()) {
            return Err(bad());
        }
        let num = |i: usize, default: f64| f.get(i).map_or(Ok(default), |v| v.parse::<f64>().map_err(|_| bad()));
        let (weight, half_m, half_deg) = (num(0, 0.0)?, num(1, 0.3)?, num(2, 1.0)?);
        let azimuths = match f.get(3) {
            None => 16,
            Some(a) => a.parse::<usize>().map_err(|_| bad())?,
        };
        if !([weight, half_m, half_deg].iter().all(|v| v.is_finite() && *v > 0.0) && azimuths >= 1) {
            return Err(bad());
        }
        Ok(PoseContrast { weight, half_m, half_deg, azimuths })
    }
}

/// One frame's patches at the pose-contrast (or pose-change) moves.
pub struct FrameContrast {
    /// The moves ε, `+δ` then `−δ` for each of [`CONTRAST_AXES`].
    pub eps: Vec<se3::Vec6>,
    /// `[move][azimuth]` patches (cm), azimuths as the frame's first examples (those at the ground truth).
    pub patches: Vec<Vec<Vec<u16>>>,
    /// With `TrainConfig::pose_change` (else empty): `[azimuth]` the oracle's sparse target rows at the truth and
    /// `[move][azimuth]` at the moves, the beam's integral without speckle
    /// ([`TargetOracle::expected_draws_resampled`]). Not the recorded scan's sub-rays: those put
    /// range-spread bumps at their ground hits, which move by metres with a degree of pitch and which no forward
    /// model of the physics could know. Not speckled either: a reception's speckle stays where it is while a
    /// return shifts in range. Even so, two draws' change is nearly all sub-ray noise on the test world (a floor
    /// of 1.05 without speckle, 1.07 with): the term wants many draws.
    pub reference: Vec<Vec<(u16, f32)>>,
    pub targets: Vec<Vec<Vec<(u16, f32)>>>,
    /// With the pose-change term and 2 draws or more: the squared noise in the targets' change, summed over the
    /// moves, azimuths and bins (prepared values, before the normalization), estimated from the difference of
    /// the changes of the two halves of the draws.
    pub noise: Option<f64>,
}

/// A radar that re-renders a recorded scan at a moved pose: the source of noise-free training targets
/// (`TargetSource::Oracle`). The simulator provides one for the sequences it wrote (`sim::oracle`); the core
/// trains on the recorded scans without one.
pub trait TargetOracle {
    /// Radar frames of the drive it renders.
    fn frames(&self) -> usize;
    /// Frame `k`'s stamp, µs.
    fn stamp(&self, k: usize) -> i64;
    /// `draws` receptions of scan `k` moved by `eps`, each with fresh speckle.
    fn draws(&self, k: usize, eps: &se3::Vec6, draws: usize) -> Vec<RadarPng>;
    /// As [`TargetOracle::draws`], None unless the render reproduces `recorded` (the scan's power) exactly.
    fn draws_checked(&self, k: usize, eps: &se3::Vec6, draws: usize, recorded: &[u8]) -> Option<Vec<RadarPng>>;
    /// `draws` speckle-free renders of the beam's integral with fresh sub-rays.
    fn expected_draws_resampled(&self, k: usize, eps: &se3::Vec6, draws: usize) -> Vec<RadarPng>;
}

/// Opens the [`TargetOracle`] of a sequence folder.
pub trait OracleSource {
    fn open(&self, seq: &Path) -> Result<Box<dyn TargetOracle>, String>;
}

/// The examples of one sequence, in frame order.
pub struct SequenceData {
    pub name: String,
    pub frames: Vec<Vec<Example>>,
    /// Per frame, its patches at the pose-contrast moves (with `TrainConfig::pose_contrast` or `pose_change`).
    pub contrast: Vec<Option<FrameContrast>>,
    /// Per frame, the positive prepared values of the recorded scan at the examples' azimuths (what the
    /// normalization scale is taken from, whatever the targets are).
    pub measured: Vec<Vec<f32>>,
}

/// Renders the patches and preprocesses the targets of every radar frame of `seq` against `map`.
#[allow(clippy::too_many_arguments)] // the sequence, its map, how to render and prepare, what to train on
pub fn build_sequence(
    seq: &Sequence,
    map: &SubmapMap,
    map_dir: &Path,
    patch: &PatchConfig,
    filter: &FilterConfig,
    cfg: &TrainConfig,
    oracles: Option<&dyn OracleSource>,
    progress: &dyn Progress,
) -> Result<SequenceData, TrainError> {
    let radar_poses = seq.radar_poses.as_ref().ok_or_else(|| DatasetError::Missing {
        path: seq.root.join("applanix/radar_poses.csv"),
        what: "radar ground-truth poses (training needs them)",
    })?;
    let oracle = match cfg.targets {
        TargetSource::Measured => None,
        TargetSource::Oracle { draws } => {
            let source = oracles.ok_or_else(|| {
                TrainError::Data(format!("{}: oracle targets need the simulator's radar", seq.root.display()))
            })?;
            Some((source.open(&seq.root).map_err(TrainError::Data)?, draws.max(1)))
        }
    };
    let mut tracers: Vec<Option<Tracer>> = (0..map.vertices.len()).map(|_| None).collect();
    let mut frames = Vec::new();
    let mut contrast = Vec::new();
    let mut measured = Vec::new();
    let mut vertex = 0;
    for (k, frame) in seq.radar.iter().enumerate() {
        if progress.cancelled() {
            return Err(Cancelled.into());
        }
        progress.update(&format!("{}: patches", seq.name), k as u64, seq.radar.len() as u64);
        let Some(stamp_pose) = radar_poses.pose_at_or_extrapolate(frame.timestamp_us) else { continue };
        vertex = map.nearest_vertex(&(stamp_pose * seq.calib.t_radar_lidar), vertex);
        if tracers[vertex].is_none() {
            tracers[vertex] = Some(Tracer::new(&map.load_mesh(map_dir, vertex)?));
        }
        let tracer = tracers[vertex].as_ref().expect("just built");
        let png = RadarPng::read(&frame.path)?;
        let azimuths: Vec<usize> = (0..png.azimuths()).step_by(cfg.azimuth_stride.max(1)).collect();
        let t_wv = map.vertices[vertex].pose();
        let az_rad: Vec<f64> = azimuths.iter().map(|&i| png.azimuth_rad(i)).collect();
        // Targets: ground-truth radar velocity (sensor frame) for the Doppler correction.
        let v = radar_poses.find(frame.timestamp_us).map(|r| r.body_velocity()).unwrap_or([0.0; 6]);
        let velocity = DVec3::new(v[0], v[1], v[2]);
        let vel = |_: usize| velocity;
        let fcfg = FilterConfig { enabled: cfg.filter, normalization: 1.0, ..*filter };
        let prepare = |png: &RadarPng| {
            let polar = PolarScan::from_png(png, resolution_for_stamp(frame.timestamp_us));
            let corrected =
                correct_ranges(&polar, seq.calib.misc.radar_offset, seq.calib.misc.radar_doppler_beta, Some(&vel));
            preprocess(&corrected, &fcfg)
        };
        let recorded = prepare(&png);
        let n_r = fcfg.output_bins;
        measured.push(
            azimuths
                .iter()
                .flat_map(|&i| recorded[i * n_r..(i + 1) * n_r].iter().copied().filter(|v| *v > 0.0))
                .collect(),
        );
        // The ground truth, then (oracle targets) the augmented poses: exp(ε^)·T_rm at the scan's stamp, each
        // azimuth moved with it, as the localizer and the oracle move a scan.
        let moved_poses = |eps: &se3::Vec6| -> Vec<DMat4> {
            let moved = stamp_pose * se3::se3_exp(eps) * se3::inverse(&stamp_pose);
            azimuths
                .iter()
                .map(|&i| {
                    let t_wr = radar_poses.pose_at_or_extrapolate(png.timestamps_us[i]).unwrap_or(stamp_pose);
                    se3::inverse(&t_wr) * moved * t_wv
                })
                .collect()
        };
        let mut rng = crate::rng::Rng::derive(cfg.seed as u64, frame.timestamp_us as u64, AUGMENT_SALT);
        let copies = cfg.augment.map_or(0, |a| a.copies);
        let mut examples = Vec::new();
        for copy in 0..=copies {
            let eps: se3::Vec6 = match cfg.augment.filter(|_| copy > 0) {
                None => [0.0; 6],
                Some(a) => std::array::from_fn(|j| {
                    let half = if j < 3 { a.half_m } else { a.half_deg.to_radians() };
                    rng.range(-half, half)
                }),
            };
            let stack = PatchRenderer::new(tracer, *patch).render_scan(&moved_poses(&eps), &az_rad);
            let filtered = match &oracle {
                None => recorded.clone(),
                Some((oracle, draws)) => {
                    progress.update(&format!("{}: oracle targets", seq.name), k as u64, seq.radar.len() as u64);
                    oracle_targets(oracle.as_ref(), k, frame, &eps, *draws, &png, &prepare)?
                }
            };
            let rows = sparse_rows(&filtered, &azimuths, n_r);
            examples.extend(
                rows.into_iter()
                    .enumerate()
                    .map(|(a, target)| Example { patch: to_centimetres(stack.patch(a)), target }),
            );
        }
        frames.push(examples);
        let moves = cfg.pose_contrast.or(cfg.pose_change);
        contrast.push(moves.map(|pc| {
            let mut rng = crate::rng::Rng::derive(cfg.seed as u64, frame.timestamp_us as u64, CONTRAST_SALT);
            let eps: Vec<se3::Vec6> = CONTRAST_AXES
                .iter()
                .flat_map(|&j| {
                    let half = if j < 3 { pc.half_m } else { pc.half_deg.to_radians() };
                    let delta = rng.range(0.25 * half, half);
                    [1.0, -1.0].map(|sign| std::array::from_fn(|k| if k == j { sign * delta } else { 0.0 }))
                })
                .collect();
            let patches = eps
                .iter()
                .map(|e| {
                    let stack = PatchRenderer::new(tracer, *patch).render_scan(&moved_poses(e), &az_rad);
                    (0..azimuths.len()).map(|a| to_centimetres(stack.patch(a))).collect()
                })
                .collect();
            // The beam's integral at the truth, then at each move (the first is the change's reference).
            let (mut targets, mut noise) = (Vec::new(), None);
            if let (Some((oracle, draws)), Some(_)) = (&oracle, cfg.pose_change) {
                progress.update(
                    &format!("{}: oracle targets at the moves", seq.name),
                    k as u64,
                    seq.radar.len() as u64,
                );
                // Per pose, the mean of each half of the draws and of all.
                let halves: Vec<[Vec<f32>; 3]> = std::iter::once(&[0.0; 6])
                    .chain(&eps)
                    .map(|e| {
                        let p: Vec<Vec<f32>> =
                            oracle.expected_draws_resampled(k, e, *draws).iter().map(prepare).collect();
                        let h = p.len() / 2;
                        [mean_of(&p[..h]), mean_of(&p[h..]), mean_of(&p)]
                    })
                    .collect();
                // The halves' changes differ by their noise alone: E‖(Δ_a − Δ_b) / 2‖² is the noise in
                // the change of the mean of all.
                noise = (*draws >= 2).then(|| {
                    let bins = |i: usize| i * n_r..(i + 1) * n_r;
                    halves[1..]
                        .iter()
                        .flat_map(|m| azimuths.iter().flat_map(move |&i| bins(i).map(move |j| (m, j))))
                        .map(|(m, j)| {
                            let d = (m[0][j] - halves[0][0][j]) - (m[1][j] - halves[0][1][j]);
                            0.25 * (d as f64).powi(2)
                        })
                        .sum::<f64>()
                });
                targets = halves.iter().map(|h| sparse_rows(&h[2], &azimuths, n_r)).collect();
            }
            let reference = if targets.is_empty() { Vec::new() } else { targets.remove(0) };
            FrameContrast { eps, patches, reference, targets, noise }
        }));
    }
    if frames.is_empty() {
        return Err(TrainError::Data(format!("{}: no radar frame has a ground-truth pose", seq.root.display())));
    }
    Ok(SequenceData { name: seq.name.clone(), frames, contrast, measured })
}

/// The positive values of a prepared scan's rows `azimuths` (`n_r` bins each) as sparse (bin, value) rows.
fn sparse_rows(prepared: &[f32], azimuths: &[usize], n_r: usize) -> Vec<Vec<(u16, f32)>> {
    azimuths
        .iter()
        .map(|&i| {
            let row = &prepared[i * n_r..(i + 1) * n_r];
            row.iter().enumerate().filter(|(_, v)| **v > 0.0).map(|(j, v)| (j as u16, *v)).collect()
        })
        .collect()
}

/// A patch's ranges (m) as the cache keeps them, u16 centimetres.
fn to_centimetres(patch: &[f32]) -> Vec<u16> {
    patch.iter().map(|r| (r * 100.0).round().clamp(0.0, 65535.0) as u16).collect()
}

/// The mean prepared waveform of `draws` fresh receptions of scan `k` moved by `eps`; at ε = 0 after checking
/// that the simulator re-renders the recorded scan (`recorded`, read from `frame`'s file) byte for byte.
fn oracle_targets(
    oracle: &dyn TargetOracle,
    k: usize,
    frame: &crate::dataset::sequence::Frame,
    eps: &se3::Vec6,
    draws: usize,
    recorded: &RadarPng,
    prepare: &dyn Fn(&RadarPng) -> Vec<f32>,
) -> Result<Vec<f32>, TrainError> {
    let stale = |why: &str| {
        TrainError::Data(format!(
            "{}: {why}; the oracle targets need the drive its sim.json describes (simulate it again)",
            frame.path.display()
        ))
    };
    if k >= oracle.frames() || oracle.stamp(k) != frame.timestamp_us {
        return Err(stale("this scan is not the simulated drive's scan of the same number and stamp"));
    }
    // Every frame's ground-truth copy (ε = 0) comes first and checks the render against the recorded scan.
    let receptions = if *eps == [0.0; 6] {
        oracle.draws_checked(k, eps, draws, &recorded.power).ok_or_else(|| {
            stale("the simulator does not re-render it byte for byte (written by another version of drlisa?)")
        })?
    } else {
        oracle.draws(k, eps, draws)
    };
    Ok(mean_prepared(&receptions, prepare))
}

/// The mean of `receptions` after `prepare`.
fn mean_prepared(receptions: &[RadarPng], prepare: &dyn Fn(&RadarPng) -> Vec<f32>) -> Vec<f32> {
    mean_of(&receptions.iter().map(prepare).collect::<Vec<_>>())
}

/// The bin-by-bin mean of equally long waveforms (empty for none).
fn mean_of(waveforms: &[Vec<f32>]) -> Vec<f32> {
    let n = waveforms.len() as f32;
    let mut rows = waveforms.iter();
    let first = rows.next().cloned().unwrap_or_default();
    rows.fold(first, |mut mean, p| {
        mean.iter_mut().zip(p).for_each(|(m, v)| *m += v);
        mean
    })
    .into_iter()
    .map(|m| m / n)
    .collect()
}

/// One epoch's losses.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub seconds: f64,
    /// With a pose-ranking or pose-change term: its training and validation values (the waveform losses above
    /// exclude it) …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_pose_loss: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_pose_loss: Option<f64>,
    /// … and the fraction of validation moves whose cost exceeds the ground truth's (D > 0; against the recorded
    /// scan for the ranking term, against the oracle's target at the truth for the change term).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_pose_ranked: Option<f64>,
}

/// The starting model's validation figures (before the first epoch) with a pose term.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InitialValidation {
    pub val_loss: f64,
    pub val_pose_loss: f64,
    pub val_pose_ranked: f64,
}

/// What `train` returns and writes as `<out>.log.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainLog {
    pub config: TrainConfig,
    pub train_examples: usize,
    pub val_examples: usize,
    pub normalization_scale: f64,
    pub parameters: i64,
    pub device: String,
    /// The pose-ranking term's temperature T: the median |D| of the starting model on training frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_temperature: Option<f64>,
    /// The pose-change term's scale: the mean over (up to 32) training frames' moves and azimuths of the oracle's
    /// ‖m̄_move − m̄_truth‖² (normalized waveforms), so the term is about 1 for a prediction that does not move.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_change_scale: Option<f64>,
    /// The change term's floor on the validation frames: the part of it that the noise in the oracle's change
    /// alone makes (a mean of DRAWS renders), in the term's units. A model that predicts the expected change
    /// exactly scores about this; `(1 − val) / (1 − floor)` is the fraction of the learnable change it gets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_change_floor: Option<f64>,
    /// With a pose-ranking term, the starting model's validation, the baseline the epochs compare with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial: Option<InitialValidation>,
    pub epochs: Vec<EpochLog>,
}

pub fn log_path(weights: &Path) -> PathBuf {
    weights.with_extension("log.json")
}

/// The weights after the latest finished epoch, kept while a run is unfinished so it can resume.
pub fn last_path(weights: &Path) -> PathBuf {
    weights.with_extension("last.safetensors")
}

/// Trains a model on `(sequence, map folder)` pairs and writes the best-validation weights to `out`.
pub fn train(
    pairs: &[(PathBuf, PathBuf)],
    out: &Path,
    cfg: &TrainConfig,
    oracles: Option<&dyn OracleSource>,
    progress: &dyn Progress,
) -> Result<TrainLog, TrainError> {
    let mut model_cfg = ModelConfig::preset(&cfg.preset)
        .ok_or_else(|| ModelError::Config(format!("unknown preset {:?}", cfg.preset)))?;
    if (cfg.augment.is_some() || cfg.pose_change.is_some()) && cfg.targets == TargetSource::Measured {
        return Err(TrainError::Data(
            "augmented poses and the pose-change term need the oracle's targets (--targets oracle): no scan was \
             recorded there"
                .into(),
        ));
    }
    if cfg.pose_contrast.is_some() && cfg.pose_change.is_some() {
        return Err(TrainError::Data("one pose term at a time: the pose-ranking or the pose-change term".into()));
    }
    let pose_term_cfg = cfg.pose_contrast.or(cfg.pose_change);
    model_cfg.skip = cfg.skip;
    let patch =
        PatchConfig { resolution_deg: cfg.patch_deg, elevation_deg: cfg.patch_elevation_deg, ..PatchConfig::default() };
    patch.validate().map_err(|e| {
        TrainError::Data(format!("patch pixel spacing {}°, elevation {}°: {e}", cfg.patch_deg, cfg.patch_elevation_deg))
    })?;
    model_cfg.beam = crate::model::BeamPattern {
        pixel_deg: patch.resolution_deg,
        centre_elevation_deg: patch.elevation_deg,
        ..cfg.beam.clone()
    };
    let filter = FilterConfig { output_bins: model_cfg.n_r as usize, ..FilterConfig::default() };
    let mut data = Vec::new();
    for (seq_dir, map_dir) in pairs {
        let seq = Sequence::open(seq_dir)?;
        let map = SubmapMap::read(map_dir)?;
        if let Some(s) = seq.radar_poses.as_ref().and_then(|t| t.span_us())
            && let Some(v) = map.vertices.first()
            && (v.lidar_us < s.0 - 600_000_000 || v.lidar_us > s.1 + 600_000_000)
        {
            return Err(TrainError::Data(format!(
                "{} was built from {}, not from {} (training needs each sequence's own ground-truth map)",
                map_dir.display(),
                map.teach_sequence,
                seq.name
            )));
        }
        data.push(build_sequence(&seq, &map, map_dir, &patch, &filter, cfg, oracles, progress)?);
    }
    // Temporal split per sequence: the first (1 − val) of the frames train, the rest validate.
    let training_frames = |d: &SequenceData| {
        (((d.frames.len() as f64) * (1.0 - cfg.val_fraction)).round() as usize).clamp(1, d.frames.len())
    };
    let mut train_set: Vec<&Example> = Vec::new();
    let mut val_set: Vec<&Example> = Vec::new();
    for d in &data {
        let n_train = training_frames(d);
        for (k, f) in d.frames.iter().enumerate() {
            if k < n_train { train_set.extend(f.iter()) } else { val_set.extend(f.iter()) }
        }
    }
    if val_set.is_empty() {
        val_set = train_set.clone();
    }
    // Pose-contrast groups, split as their frames are: (the frame's examples at the truth, its moved patches).
    let mut train_groups: Vec<(&[Example], &FrameContrast)> = Vec::new();
    let mut val_groups: Vec<(&[Example], &FrameContrast)> = Vec::new();
    for d in &data {
        let n_train = training_frames(d);
        for (k, (f, c)) in d.frames.iter().zip(&d.contrast).enumerate() {
            let Some(c) = c else { continue };
            let group = (&f[..c.patches[0].len()], c);
            if k < n_train { train_groups.push(group) } else { val_groups.push(group) }
        }
    }
    if val_groups.is_empty() {
        val_groups = train_groups.clone();
    }
    // Normalization: the 99.9th percentile of the positive filtered values, so targets fill [0, 1].
    // Taken from the recorded scans also when the targets are the oracle's: inference sees recorded scans.
    let mut values: Vec<f32> = Vec::new();
    for d in &data {
        let n_train = training_frames(d);
        values.extend(d.measured[..n_train].iter().flatten());
    }
    if values.is_empty() {
        return Err(TrainError::Data("the filtered radar targets are all zero".into()));
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let mut scale = values[((values.len() - 1) as f64 * 0.999) as usize].max(1e-6) as f64;
    // A fine-tune keeps its starting model's normalization, as a resumed run keeps the interrupted one's: the
    // output layer is calibrated to it, and a scale taken afresh from other training data would start the model
    // too bright or too dark by their ratio (farm 108 alone gives 0.53 against the nine worlds' 0.69).
    let device = crate::runtime::device();
    let starting = match cfg.init.as_ref().filter(|_| !cfg.resume) {
        Some(init) => Some((init, super::load(init, device)?)),
        None => None,
    };
    let previous: Option<TrainLog> = if cfg.resume {
        let text = std::fs::read_to_string(log_path(out)).map_err(|e| DatasetError::io(&log_path(out), e))?;
        Some(
            serde_json::from_str(&text)
                .map_err(|e| TrainError::Data(format!("{}: not a training log ({e})", log_path(out).display())))?,
        )
    } else {
        None
    };
    if let Some((_, loaded)) = &starting {
        scale = loaded.sidecar.normalization_scale;
    }
    if let Some(p) = &previous {
        scale = p.normalization_scale;
    }

    tch::manual_seed(cfg.seed);
    let mut vs = nn::VarStore::new(device);
    let model = ForwardModel::new(&vs.root(), model_cfg.clone())?;
    let last = last_path(out);
    let mut opt = nn::AdamW::default().build(&vs, cfg.learning_rate).map_err(ModelError::from)?;
    let parameters = super::parameter_count(&vs);
    let mut log = TrainLog {
        config: cfg.clone(),
        train_examples: train_set.len(),
        val_examples: val_set.len(),
        normalization_scale: scale,
        parameters,
        device: crate::runtime::describe(),
        pose_temperature: None,
        pose_change_scale: None,
        pose_change_floor: None,
        initial: None,
        epochs: Vec::new(),
    };
    let n_r = model_cfg.n_r;
    let s = model_cfg.patch_size;
    let batch_tensors = |examples: &[&Example]| -> (Tensor, Tensor) {
        let m = examples.len() as i64;
        let patches: Vec<f32> = examples.iter().flat_map(|e| e.patch.iter().map(|&c| c as f32 * 0.01)).collect();
        let mut target = vec![0f32; examples.len() * n_r as usize];
        for (k, e) in examples.iter().enumerate() {
            for &(j, v) in &e.target {
                target[k * n_r as usize + j as usize] = (v as f64 / scale).min(1.0) as f32;
            }
        }
        (
            Tensor::from_slice(&patches).view([m, 1, s, s]).to_device(device),
            Tensor::from_slice(&target).view([m, n_r]).to_device(device),
        )
    };
    let background = match cfg.loss {
        LossKind::Covis => Some(super::Background::Paper),
        LossKind::CovisLidar => Some(super::Background::WithLidar),
        LossKind::CovisOccupied => Some(super::Background::AllLidar),
        LossKind::Mse => None,
    };
    let loss_of = |pred: &Tensor, target: &Tensor, patches: &Tensor| match background {
        Some(b) => {
            let occupancy = model.occupancy(patches);
            let covis = super::covisibility_loss_with(b, pred, target, &occupancy, cfg.tau, cfg.window, cfg.negatives);
            if cfg.mse_weight > 0.0 { covis + mse_loss(pred, target) * cfg.mse_weight } else { covis }
        }
        None => mse_loss(pred, target),
    };
    // The change term's targets of a frame's azimuths `picks`, `[1 + moves, picks, n_r]`: the beam's integral at
    // the truth, then at each move.
    let change_targets = |moved: &FrameContrast, picks: &[usize]| -> Tensor {
        let poses = std::iter::once(&moved.reference).chain(&moved.targets);
        let mut t = vec![0f32; (1 + moved.targets.len()) * picks.len() * n_r as usize];
        for (row, target) in poses.flat_map(|m| picks.iter().map(move |&a| &m[a])).enumerate() {
            for &(j, v) in target {
                t[row * n_r as usize + j as usize] = (v as f64 / scale).min(1.0) as f32;
            }
        }
        Tensor::from_slice(&t).view([1 + moved.targets.len() as i64, picks.len() as i64, n_r]).to_device(device)
    };
    // The pose term of one frame's azimuths `picks` (predicted from the truth's patches, then each move's) and
    // D, the moves' cost above the truth's against the target at the truth (the recorded scan for the ranking
    // term, the beam's integral for the change term): the ranking term's softplus(−D / T), or the change term's
    // error in the predictions' change, over its scale.
    let pose_term = |group: &(&[Example], &FrameContrast), picks: &[usize], train: bool, scale_or_t: f64| {
        let (truth, moved) = group;
        let targets: Vec<&Example> = picks.iter().map(|&k| &truth[k]).collect();
        let (at_truth, y) = batch_tensors(&targets);
        let patches: Vec<f32> = moved
            .patches
            .iter()
            .flat_map(|m| picks.iter().map(move |&a| &m[a]))
            .flat_map(|p| p.iter().map(|&c| c as f32 * 0.01))
            .collect();
        let (a, moves) = (picks.len() as i64, moved.patches.len() as i64);
        let x = Tensor::cat(&[at_truth, Tensor::from_slice(&patches).view([moves * a, 1, s, s]).to_device(device)], 0);
        let pred = model.forward_t(&x, train).sigmoid().view([moves + 1, a, n_r]);
        if cfg.pose_change.is_some() {
            let target = change_targets(moved, picks);
            let (_, d) = super::pose_ranking_loss(&pred.detach(), &target.get(0), 1.0);
            (super::pose_change_loss(&pred, &target, scale_or_t), d)
        } else {
            super::pose_ranking_loss(&pred, &y, scale_or_t)
        }
    };
    // Validation's azimuths of a frame: evenly spread, the same every epoch.
    let spread = |n: usize, k: usize| -> Vec<usize> { (0..k.min(n)).map(|i| i * n / k.min(n)).collect() };
    // What the selection compares: the waveform loss plus the weighted pose term.
    let selected =
        |e: &EpochLog| e.val_loss + pose_term_cfg.map_or(0.0, |pc| pc.weight * e.val_pose_loss.unwrap_or(0.0));
    let mut rng = crate::rng::Rng::new(cfg.seed as u64);
    let mut best = f64::INFINITY;
    let mut first_epoch = 1;
    if let Some((init, loaded)) = &starting {
        let (a, b) = (&loaded.sidecar.config, &model_cfg);
        // A model may start one with another skip branch of the same weights (binary → beam).
        // The beam pattern shapes the skip branch's input only, never a weight.
        let same = ModelConfig { skip: b.skip, beam: b.beam.clone(), ..a.clone() } == *b && a.skip.same_weights(b.skip);
        // The weights fit patches of any pixel spacing and elevation of the same size: a model may start one with
        // a wider or a lower view.
        let same_patch = PatchConfig {
            resolution_deg: patch.resolution_deg,
            elevation_deg: patch.elevation_deg,
            ..loaded.sidecar.patch
        } == patch;
        if !same || !same_patch {
            // Name what differs: two `fast` models may differ only in the skip branch or the patch geometry.
            let describe = |c: &ModelConfig, p: &PatchConfig| {
                format!(
                    "a {} model ({:?} skip, {} bins of {} m, {}-pixel patches)",
                    c.preset, c.skip, c.n_r, c.resolution_m, p.size
                )
            };
            return Err(TrainError::Data(format!(
                "{}: {} cannot start {}",
                init.display(),
                describe(a, &loaded.sidecar.patch),
                describe(b, &patch)
            )));
        }
        super::copy_weights(&mut vs, &loaded.vs)
            .map_err(|e| TrainError::Data(format!("{}: cannot copy its weights ({e})", init.display())))?;
    }
    if let Some(previous) = previous {
        if previous.config.preset != cfg.preset
            || previous.config.skip != cfg.skip
            || previous.config.beam != cfg.beam
            || previous.config.loss != cfg.loss
            || previous.config.mse_weight != cfg.mse_weight
            || previous.config.targets != cfg.targets
            || previous.config.augment != cfg.augment
            || previous.config.pose_contrast != cfg.pose_contrast
            || previous.config.pose_change != cfg.pose_change
            || previous.config.patch_deg != cfg.patch_deg
            || previous.config.patch_elevation_deg != cfg.patch_elevation_deg
        {
            return Err(TrainError::Data(format!(
                "{}: the interrupted run used other settings",
                log_path(out).display()
            )));
        }
        vs.load(&last).map_err(|e| TrainError::Data(format!("{}: cannot resume from it ({e})", last.display())))?;
        best = previous.epochs.iter().map(selected).fold(f64::INFINITY, f64::min);
        (log.pose_temperature, log.pose_change_scale, log.pose_change_floor, log.initial) =
            (previous.pose_temperature, previous.pose_change_scale, previous.pose_change_floor, previous.initial);
        first_epoch = previous.epochs.len() + 1;
        // Replay the shuffles of the finished epochs so the data order continues where it stopped.
        for _ in 1..first_epoch {
            for i in (1..train_set.len()).rev() {
                let _ = (rng.uniform() * (i + 1) as f64) as usize;
            }
        }
        log.epochs = previous.epochs;
    }
    if pose_term_cfg.is_some() && train_groups.is_empty() {
        return Err(TrainError::Data("the pose term has no training frame".into()));
    }
    // The change term's scale: the oracle's mean ‖m̄_move − m̄_truth‖² of an azimuth on (up to 32 of) the training
    // frames, every azimuth of each.
    let change_scale = match (cfg.pose_change, cfg.resume) {
        (None, _) => None,
        (Some(_), true) => log.pose_change_scale,
        (Some(_), false) => {
            let step = train_groups.len().div_ceil(32);
            let (mut sum, mut rows) = (0.0, 0usize);
            for (truth, moved) in train_groups.iter().step_by(step) {
                let picks: Vec<usize> = (0..truth.len()).collect();
                let t = change_targets(moved, &picks);
                let change = t.narrow(0, 1, moved.targets.len() as i64) - t.narrow(0, 0, 1);
                sum += change.square().sum(tch::Kind::Double).double_value(&[]);
                rows += moved.targets.len() * picks.len();
            }
            Some((sum / rows.max(1) as f64).max(1e-9))
        }
    };
    log.pose_change_scale = change_scale;
    if let (Some(c), false) = (change_scale, cfg.resume) {
        let (noise, rows) = val_groups.iter().fold((Some(0.0), 0usize), |(sum, rows), (truth, moved)| {
            (sum.zip(moved.noise).map(|(s, n)| s + n), rows + moved.targets.len() * truth.len())
        });
        log.pose_change_floor = noise.map(|n| n / (scale * scale) / rows.max(1) as f64 / c);
    }
    // The ranking term's temperature: the starting model's median |D| on (up to 32 of) the training frames, so
    // the term starts near ln 2 whatever the scale of the cost. The change term's is its scale.
    let term_scale = match (&cfg.pose_contrast, cfg.resume) {
        (None, _) => change_scale,
        (Some(_), true) => log.pose_temperature,
        (Some(pc), false) => {
            let step = train_groups.len().div_ceil(32);
            let mut d: Vec<f64> = tch::no_grad(|| {
                train_groups
                    .iter()
                    .step_by(step)
                    .flat_map(|g| {
                        let (_, d) = pose_term(g, &spread(g.0.len(), pc.azimuths), false, 1.0);
                        Vec::<f64>::try_from(d.to_kind(tch::Kind::Double)).unwrap_or_default()
                    })
                    .map(f64::abs)
                    .collect()
            });
            d.sort_by(f64::total_cmp);
            Some(d.get(d.len() / 2).copied().unwrap_or(1.0).max(1e-9))
        }
    };
    if cfg.pose_contrast.is_some() {
        log.pose_temperature = term_scale;
    }
    let validate = || {
        // Fixed negative samples, so epochs compare.
        tch::manual_seed(cfg.seed + 1);
        tch::no_grad(|| {
            let (mut s2, mut c2) = (0.0, 0usize);
            for chunk in val_set.chunks(cfg.batch.max(1) * 4) {
                let (x, y) = batch_tensors(chunk);
                let pred = model.forward_t(&x, false).sigmoid();
                s2 += loss_of(&pred, &y, &x).double_value(&[]) * chunk.len() as f64;
                c2 += chunk.len();
            }
            let pose = pose_term_cfg.zip(term_scale).map(|(pc, t)| {
                let (mut loss, mut ranked, mut moves) = (0.0, 0usize, 0usize);
                for g in &val_groups {
                    let (l, d) = pose_term(g, &spread(g.0.len(), pc.azimuths), false, t);
                    let d = Vec::<f64>::try_from(d.to_kind(tch::Kind::Double)).unwrap_or_default();
                    loss += l.double_value(&[]);
                    ranked += d.iter().filter(|v| **v > 0.0).count();
                    moves += d.len();
                }
                (loss / val_groups.len().max(1) as f64, ranked as f64 / moves.max(1) as f64)
            });
            (s2 / c2.max(1) as f64, pose)
        })
    };
    if pose_term_cfg.is_some()
        && !cfg.resume
        && let (val_loss, Some((val_pose_loss, val_pose_ranked))) = validate()
    {
        log.initial = Some(InitialValidation { val_loss, val_pose_loss, val_pose_ranked });
    }
    let total_batches = (cfg.epochs * train_set.len().div_ceil(cfg.batch)) as u64;
    let mut done_batches = (first_epoch as u64 - 1) * train_set.len().div_ceil(cfg.batch) as u64;
    for epoch in first_epoch..=cfg.epochs {
        let start = std::time::Instant::now();
        // Shuffle (Fisher–Yates, seeded).
        let mut order: Vec<usize> = (0..train_set.len()).collect();
        for i in (1..order.len()).rev() {
            let j = (rng.uniform() * (i + 1) as f64) as usize;
            order.swap(i, j.min(i));
        }
        let (mut sum, mut count) = (0.0, 0usize);
        let (mut pose_sum, mut pose_steps) = (0.0, 0usize);
        // The pose term's frames and azimuths, from a stream of their own (the shuffles replay on resume).
        let mut pick_rng = crate::rng::Rng::derive(cfg.seed as u64, epoch as u64, CONTRAST_SALT);
        for chunk in order.chunks(cfg.batch) {
            if progress.cancelled() {
                return Err(Cancelled.into());
            }
            let examples: Vec<&Example> = chunk.iter().map(|&i| train_set[i]).collect();
            let (x, y) = batch_tensors(&examples);
            let pred = model.forward_t(&x, true).sigmoid();
            let mut loss = loss_of(&pred, &y, &x);
            sum += loss.double_value(&[]) * examples.len() as f64;
            if let (Some(pc), Some(t)) = (pose_term_cfg, term_scale) {
                let g = &train_groups
                    [((pick_rng.uniform() * train_groups.len() as f64) as usize).min(train_groups.len() - 1)];
                // A partial Fisher–Yates draw of the frame's azimuths.
                let mut all: Vec<usize> = (0..g.0.len()).collect();
                let k = pc.azimuths.min(all.len());
                for i in 0..k {
                    let j = i + ((pick_rng.uniform() * (all.len() - i) as f64) as usize).min(all.len() - i - 1);
                    all.swap(i, j);
                }
                let (pose_loss, _) = pose_term(g, &all[..k], true, t);
                pose_sum += pose_loss.double_value(&[]);
                pose_steps += 1;
                loss += pose_loss * pc.weight;
            }
            opt.backward_step(&loss);
            count += examples.len();
            done_batches += 1;
            progress.update(
                &format!("epoch {epoch}/{} loss {:.5}", cfg.epochs, sum / count as f64),
                done_batches,
                total_batches,
            );
        }
        let train_loss = sum / count.max(1) as f64;
        let (val_loss, pose) = validate();
        let entry = EpochLog {
            epoch,
            train_loss,
            val_loss,
            seconds: start.elapsed().as_secs_f64(),
            train_pose_loss: (pose_steps > 0).then(|| pose_sum / pose_steps as f64),
            val_pose_loss: pose.map(|p| p.0),
            val_pose_ranked: pose.map(|p| p.1),
        };
        let value = selected(&entry);
        log.epochs.push(entry);
        if value < best {
            best = value;
            let sidecar = ModelSidecar {
                format: SIDECAR_FORMAT.into(),
                config: model_cfg.clone(),
                normalization_scale: scale,
                patch,
                filter: FilterConfig { enabled: cfg.filter, normalization: scale, ..filter },
                loss: serde_json::to_value(cfg.loss)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default(),
                mse_weight: cfg.mse_weight,
                targets: cfg.targets,
                pose_contrast: cfg.pose_contrast,
                pose_change: cfg.pose_change,
                training_sequences: data.iter().map(|d| d.name.clone()).collect(),
                epochs: cfg.epochs,
                best_epoch: epoch,
                final_train_loss: train_loss,
                best_val_loss: best,
                parameters,
            };
            super::save(&vs, out, &sidecar)?;
        }
        vs.save(&last).map_err(|e| TrainError::Data(format!("{}: cannot write ({e})", last.display())))?;
        std::fs::write(log_path(out), serde_json::to_string_pretty(&log).expect("plain data"))
            .map_err(|e| DatasetError::io(&log_path(out), e))?;
    }
    // The run finished: the resume point is no longer needed.
    let _ = std::fs::remove_file(&last);
    // The sidecar of the best checkpoint records the training's end too.
    let side = super::sidecar_path(out);
    if let Ok(text) = std::fs::read_to_string(&side)
        && let Ok(mut sc) = serde_json::from_str::<ModelSidecar>(&text)
    {
        sc.final_train_loss = log.epochs.last().map_or(f64::NAN, |e| e.train_loss);
        let _ = std::fs::write(&side, serde_json::to_string_pretty(&sc).expect("plain data"));
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_and_augment_flags_parse_and_refuse_nonsense() {
        assert_eq!("measured".parse(), Ok(TargetSource::Measured));
        assert_eq!("oracle".parse(), Ok(TargetSource::Oracle { draws: 8 }));
        assert_eq!("oracle:16".parse(), Ok(TargetSource::Oracle { draws: 16 }));
        for bad in ["oracle:0", "oracle:x", "recorded", "oracle:"] {
            assert!(bad.parse::<TargetSource>().is_err(), "{bad}");
        }
        assert_eq!("0.3,1".parse(), Ok(Augment { half_m: 0.3, half_deg: 1.0, copies: 1 }));
        assert_eq!("0.3,1,2".parse(), Ok(Augment { half_m: 0.3, half_deg: 1.0, copies: 2 }));
        for bad in ["0.3", "0.3,1,0", "-1,1", "NaN,1", "0.3,inf", "0.3,1,2,3", "a,b"] {
            assert!(bad.parse::<Augment>().is_err(), "{bad}");
        }
        let pc = |weight, half_m, half_deg, azimuths| PoseContrast { weight, half_m, half_deg, azimuths };
        assert_eq!("0.01".parse(), Ok(pc(0.01, 0.3, 1.0, 16)));
        assert_eq!("0.1,0.2,0.5".parse(), Ok(pc(0.1, 0.2, 0.5, 16)));
        assert_eq!("0.1,0.2,0.5,32".parse(), Ok(pc(0.1, 0.2, 0.5, 32)));
        for bad in ["0", "-0.1", "0.1,0.2", "0.1,0.2,0.5,0", "0.1,0,1", "NaN", "0.1,0.2,0.5,8,1", "x"] {
            assert!(bad.parse::<PoseContrast>().is_err(), "{bad}");
        }
    }

    #[test]
    fn pose_ranking_loss_on_hand_made_waveforms() {
        use crate::model::pose_ranking_loss;
        // Two azimuths of four bins; the truth's prediction fits, the moves' are off by 0.1 and 0.2 everywhere.
        let target = Tensor::from_slice(&[0.0f32, 0.5, 1.0, 0.2, 0.1, 0.0, 0.7, 0.3]).view([2, 4]);
        let off = |e: f64| &target + e;
        let pred = Tensor::stack(&[target.shallow_clone(), off(0.1), off(-0.2)], 0);
        let (loss, d) = pose_ranking_loss(&pred, &target, 0.02);
        // D = ½·Σ e² / A = ½·8·e² / 2: 0.02 and 0.08.
        let d = Vec::<f32>::try_from(d).unwrap();
        assert!((d[0] - 0.02).abs() < 1e-6 && (d[1] - 0.08).abs() < 1e-6, "{d:?}");
        let softplus = |x: f64| (1.0 + x.exp()).ln();
        let expected = 0.5 * (softplus(-1.0) + softplus(-4.0));
        assert!((loss.double_value(&[]) - expected).abs() < 1e-6, "{} vs {expected}", loss.double_value(&[]));
        // A truth that costs more than its moves is penalized beyond ln 2, and the gradient pulls the truth's
        // prediction towards the measurement and the moves' away from it.
        let pred = Tensor::stack(&[off(0.2), off(0.1), target.shallow_clone()], 0).set_requires_grad(true);
        let (loss, _) = pose_ranking_loss(&pred, &target, 0.02);
        assert!(loss.double_value(&[]) > 2f64.ln());
        loss.backward();
        let g = pred.grad();
        assert!(g.get(0).sum(tch::Kind::Float).double_value(&[]) > 0.0, "descent lowers the truth's +0.2 error");
        assert!(g.get(1).sum(tch::Kind::Float).double_value(&[]) < 0.0, "and raises the moves' error");
        // Equal costs: ln 2 exactly.
        let pred = Tensor::stack(&[off(0.1), off(-0.1)], 0);
        assert!((pose_ranking_loss(&pred, &target, 1.0).0.double_value(&[]) - 2f64.ln()).abs() < 1e-6);
    }

    #[test]
    fn pose_change_loss_on_hand_made_waveforms() {
        use crate::model::pose_change_loss;
        // Two azimuths of four bins at the truth and two moves; the oracle's waveform changes by +0.1 in every
        // bin at the first move and by −0.2 in bin 1 only at the second.
        let truth = Tensor::from_slice(&[0.0f32, 0.5, 1.0, 0.2, 0.1, 0.0, 0.7, 0.3]).view([2, 4]);
        let bump = Tensor::from_slice(&[0.0f32, -0.2, 0.0, 0.0, 0.0, -0.2, 0.0, 0.0]).view([2, 4]);
        let target = Tensor::stack(&[truth.shallow_clone(), &truth + 0.1, &truth + &bump], 0);
        let value = |pred: &Tensor, scale| pose_change_loss(pred, &target, scale).double_value(&[]);
        // The targets themselves, or any prediction off by the same waveform at every pose: no error.
        assert!(value(&target, 1.0).abs() < 1e-9);
        assert!(value(&(&target * 1.0 + 0.3), 1.0).abs() < 1e-9, "an error at the truth alone costs nothing");
        // A prediction that does not move: the changes' mean squared norm, (4·0.01 + 0.04) / 2 = 0.04 an
        // azimuth; over a scale of 0.04, 1.
        let still = Tensor::stack(&[truth.shallow_clone(), truth.shallow_clone(), truth.shallow_clone()], 0);
        assert!((value(&still, 1.0) - 0.04).abs() < 1e-7, "{}", value(&still, 1.0));
        assert!((value(&still, 0.04) - 1.0).abs() < 1e-5);
        // Its gradient moves each move's prediction the oracle's way, and the truth's the other way.
        let pred = still.set_requires_grad(true);
        pose_change_loss(&pred, &target, 1.0).backward();
        let g = pred.grad();
        assert!(g.get(1).sum(tch::Kind::Float).double_value(&[]) < 0.0, "descent raises the first move's");
        assert!(g.get(2).get(0).get(1).double_value(&[]) > 0.0, "and lowers bin 1 of the second's");
        assert!(g.get(0).sum(tch::Kind::Float).double_value(&[]) > 0.0);
    }
}
