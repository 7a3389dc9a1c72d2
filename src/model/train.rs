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

/// The examples of one sequence, in frame order.
pub struct SequenceData {
    pub name: String,
    pub frames: Vec<Vec<Example>>,
    /// Per frame, the positive prepared values of the recorded scan at the examples' azimuths (what the
    /// normalization scale is taken from).
    pub measured: Vec<Vec<f32>>,
}

/// Renders the patches and preprocesses the targets of every radar frame of `seq` against `map`.
pub fn build_sequence(
    seq: &Sequence,
    map: &SubmapMap,
    map_dir: &Path,
    patch: &PatchConfig,
    filter: &FilterConfig,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<SequenceData, TrainError> {
    let radar_poses = seq.radar_poses.as_ref().ok_or_else(|| DatasetError::Missing {
        path: seq.root.join("applanix/radar_poses.csv"),
        what: "radar ground-truth poses (training needs them)",
    })?;
    let mut tracers: Vec<Option<Tracer>> = (0..map.vertices.len()).map(|_| None).collect();
    let mut frames = Vec::new();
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
        let polar = PolarScan::from_png(&png, resolution_for_stamp(frame.timestamp_us));
        let corrected =
            correct_ranges(&polar, seq.calib.misc.radar_offset, seq.calib.misc.radar_doppler_beta, Some(&vel));
        let prepared = preprocess(&corrected, &fcfg);
        let n_r = fcfg.output_bins;
        measured.push(
            azimuths
                .iter()
                .flat_map(|&i| prepared[i * n_r..(i + 1) * n_r].iter().copied().filter(|v| *v > 0.0))
                .collect(),
        );
        // Each azimuth's patch at its own ground-truth pose (the radar moves during the sweep), in the vertex frame.
        // The product keeps the identity move `T·exp(0)·T⁻¹` the localizer applies to a scan, so that the patches
        // are bit for bit those the shipped models were trained on (`scripts/train-shipped-model.sh`).
        let unmoved = stamp_pose * se3::se3_exp(&[0.0; 6]) * se3::inverse(&stamp_pose);
        let poses: Vec<DMat4> = azimuths
            .iter()
            .map(|&i| {
                let t_wr = radar_poses.pose_at_or_extrapolate(png.timestamps_us[i]).unwrap_or(stamp_pose);
                se3::inverse(&t_wr) * unmoved * t_wv
            })
            .collect();
        let stack = PatchRenderer::new(tracer, *patch).render_scan(&poses, &az_rad);
        let rows = sparse_rows(&prepared, &azimuths, n_r);
        frames.push(
            rows.into_iter()
                .enumerate()
                .map(|(a, target)| Example { patch: to_centimetres(stack.patch(a)), target })
                .collect(),
        );
    }
    if frames.is_empty() {
        return Err(TrainError::Data(format!("{}: no radar frame has a ground-truth pose", seq.root.display())));
    }
    Ok(SequenceData { name: seq.name.clone(), frames, measured })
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

/// One epoch's losses.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub seconds: f64,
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
    progress: &dyn Progress,
) -> Result<TrainLog, TrainError> {
    let (model_cfg, patch) = model_and_patch(cfg)?;
    let filter = FilterConfig { output_bins: model_cfg.n_r as usize, ..FilterConfig::default() };
    let data = training_data(pairs, &patch, &filter, cfg, progress)?;
    let (train_set, val_set) = split(&data, cfg.val_fraction);
    let device = crate::runtime::device();
    let starting = match cfg.init.as_ref().filter(|_| !cfg.resume) {
        Some(init) => Some((init, super::load(init, device)?)),
        None => None,
    };
    let previous = if cfg.resume { Some(read_log(out)?) } else { None };
    // A fine-tune keeps its starting model's normalization, as a resumed run keeps the interrupted one's: the
    // output layer is calibrated to it, and a scale taken afresh from other training data would start the model
    // too bright or too dark by their ratio (farm 108 alone gives 0.53 against the nine worlds' 0.69).
    let scale = match (&previous, &starting) {
        (Some(p), _) => p.normalization_scale,
        (None, Some((_, loaded))) => loaded.sidecar.normalization_scale,
        (None, None) => normalization_scale(&data, cfg.val_fraction)?,
    };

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
        epochs: Vec::new(),
    };
    let (n_r, s) = (model_cfg.n_r, model_cfg.patch_size);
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
    let mut rng = crate::rng::Rng::new(cfg.seed as u64);
    let mut best = f64::INFINITY;
    let mut first_epoch = 1;
    if let Some((init, loaded)) = &starting {
        check_can_start(init, loaded, &model_cfg, &patch)?;
        super::copy_weights(&mut vs, &loaded.vs)
            .map_err(|e| TrainError::Data(format!("{}: cannot copy its weights ({e})", init.display())))?;
    }
    if let Some(previous) = previous {
        if !same_training(&previous.config, cfg) {
            return Err(TrainError::Data(format!(
                "{}: the interrupted run used other settings",
                log_path(out).display()
            )));
        }
        vs.load(&last).map_err(|e| TrainError::Data(format!("{}: cannot resume from it ({e})", last.display())))?;
        best = previous.epochs.iter().map(|e| e.val_loss).fold(f64::INFINITY, f64::min);
        first_epoch = previous.epochs.len() + 1;
        // Replay the shuffles of the finished epochs so the data order continues where it stopped.
        for _ in 1..first_epoch {
            for i in (1..train_set.len()).rev() {
                let _ = (rng.uniform() * (i + 1) as f64) as usize;
            }
        }
        log.epochs = previous.epochs;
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
            s2 / c2.max(1) as f64
        })
    };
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
        for chunk in order.chunks(cfg.batch) {
            if progress.cancelled() {
                return Err(Cancelled.into());
            }
            let examples: Vec<&Example> = chunk.iter().map(|&i| train_set[i]).collect();
            let (x, y) = batch_tensors(&examples);
            let pred = model.forward_t(&x, true).sigmoid();
            let loss = loss_of(&pred, &y, &x);
            sum += loss.double_value(&[]) * examples.len() as f64;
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
        let val_loss = validate();
        log.epochs.push(EpochLog { epoch, train_loss, val_loss, seconds: start.elapsed().as_secs_f64() });
        if val_loss < best {
            best = val_loss;
            let sidecar = ModelSidecar {
                format: SIDECAR_FORMAT.into(),
                config: model_cfg.clone(),
                normalization_scale: scale,
                patch,
                filter: FilterConfig { enabled: cfg.filter, normalization: scale, ..filter },
                loss: loss_name(cfg.loss),
                mse_weight: cfg.mse_weight,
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
    record_final_loss(out, &log);
    Ok(log)
}

/// The sidecar of the best checkpoint records the training's end too: the last epoch's training loss.
fn record_final_loss(out: &Path, log: &TrainLog) {
    let side = super::sidecar_path(out);
    if let Ok(text) = std::fs::read_to_string(&side)
        && let Ok(mut sc) = serde_json::from_str::<ModelSidecar>(&text)
    {
        sc.final_train_loss = log.epochs.last().map_or(f64::NAN, |e| e.train_loss);
        let _ = std::fs::write(&side, serde_json::to_string_pretty(&sc).expect("plain data"));
    }
}

/// Whether an interrupted run's settings are those of the run that would resume it (what the weights depend on).
fn same_training(a: &TrainConfig, b: &TrainConfig) -> bool {
    (&a.preset, a.skip, &a.beam, a.loss, a.mse_weight, a.patch_deg, a.patch_elevation_deg)
        == (&b.preset, b.skip, &b.beam, b.loss, b.mse_weight, b.patch_deg, b.patch_elevation_deg)
}

/// The loss's name as the sidecar records it (`covis`, `covis-occupied`, …).
fn loss_name(loss: LossKind) -> String {
    serde_json::to_value(loss).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
}

/// The model's configuration and the patches' geometry that `cfg` asks for, checked.
fn model_and_patch(cfg: &TrainConfig) -> Result<(ModelConfig, PatchConfig), TrainError> {
    let mut model_cfg = ModelConfig::preset(&cfg.preset)
        .ok_or_else(|| ModelError::Config(format!("unknown preset {:?}", cfg.preset)))?;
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
    Ok((model_cfg, patch))
}

/// Every pair's examples; a map built from another drive than its sequence is refused.
fn training_data(
    pairs: &[(PathBuf, PathBuf)],
    patch: &PatchConfig,
    filter: &FilterConfig,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<Vec<SequenceData>, TrainError> {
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
        data.push(build_sequence(&seq, &map, map_dir, patch, filter, cfg, progress)?);
    }
    Ok(data)
}

/// How many of a sequence's frames train: the first (1 − val) of them, the rest validate (a temporal split).
fn training_frames(d: &SequenceData, val_fraction: f64) -> usize {
    (((d.frames.len() as f64) * (1.0 - val_fraction)).round() as usize).clamp(1, d.frames.len())
}

/// The training and validation examples of every sequence (validation is the training set where no frame is left).
fn split(data: &[SequenceData], val_fraction: f64) -> (Vec<&Example>, Vec<&Example>) {
    let (mut train_set, mut val_set) = (Vec::new(), Vec::new());
    for d in data {
        let n_train = training_frames(d, val_fraction);
        for (k, f) in d.frames.iter().enumerate() {
            if k < n_train { train_set.extend(f.iter()) } else { val_set.extend(f.iter()) }
        }
    }
    if val_set.is_empty() {
        val_set = train_set.clone();
    }
    (train_set, val_set)
}

/// The log of the interrupted run `--resume` continues.
fn read_log(out: &Path) -> Result<TrainLog, TrainError> {
    let path = log_path(out);
    let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| TrainError::Data(format!("{}: not a training log ({e})", path.display())))
}

/// The normalization: the 99.9th percentile of the training frames' positive filtered values, so that targets
/// fill [0, 1].
fn normalization_scale(data: &[SequenceData], val_fraction: f64) -> Result<f64, TrainError> {
    let mut values: Vec<f32> = Vec::new();
    for d in data {
        values.extend(d.measured[..training_frames(d, val_fraction)].iter().flatten());
    }
    if values.is_empty() {
        return Err(TrainError::Data("the filtered radar targets are all zero".into()));
    }
    values.sort_by(|a, b| a.total_cmp(b));
    Ok(values[((values.len() - 1) as f64 * 0.999) as usize].max(1e-6) as f64)
}

/// Whether the model at `init` can start training `model_cfg` on `patch`: the same preset and range grid, a skip
/// branch of the same weights, patches of the same size (their pixel spacing and elevation may differ).
fn check_can_start(
    init: &Path,
    loaded: &super::LoadedModel,
    model_cfg: &ModelConfig,
    patch: &PatchConfig,
) -> Result<(), TrainError> {
    let (a, b) = (&loaded.sidecar.config, model_cfg);
    // A model may start one with another skip branch of the same weights (binary → beam); the beam pattern shapes
    // the skip branch's input only, never a weight.
    let same = ModelConfig { skip: b.skip, beam: b.beam.clone(), ..a.clone() } == *b && a.skip.same_weights(b.skip);
    let same_patch = PatchConfig {
        resolution_deg: patch.resolution_deg,
        elevation_deg: patch.elevation_deg,
        ..loaded.sidecar.patch
    } == *patch;
    if same && same_patch {
        return Ok(());
    }
    // Name what differs: two `fast` models may differ only in the skip branch or the patch geometry.
    let describe = |c: &ModelConfig, p: &PatchConfig| {
        format!(
            "a {} model ({:?} skip, {} bins of {} m, {}-pixel patches)",
            c.preset, c.skip, c.n_r, c.resolution_m, p.size
        )
    };
    Err(TrainError::Data(format!(
        "{}: {} cannot start {}",
        init.display(),
        describe(a, &loaded.sidecar.patch),
        describe(b, patch)
    )))
}
