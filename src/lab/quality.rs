//! Model quality on held-out frames: co-visibility-masked error and per-azimuth correlation of the predicted
//! waveforms, against two baselines computed on the same data — an all-zero prediction and the paper's skip branch
//! alone (the lidar occupancy of the whole patch). The mask is the paper's loss's, from that occupancy, whatever
//! the model's skip branch, so that models with different branches are scored on the same bins.

use crate::dataset::Sequence;
use crate::map::SubmapMap;
use crate::model::train::{SequenceData, TrainConfig, TrainError, build_sequence};
use crate::model::{LoadedModel, occupancy};
use crate::progress::Progress;
use serde::Serialize;
use std::path::Path;
use tch::Tensor;

/// One predictor's scores.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Scores {
    /// Mean squared error over the loss's mask: the co-visible windows R and 10·|C| background bins taken evenly
    /// from B (deterministic, where training samples them at random); targets normalized as in training.
    pub masked_mse: f64,
    /// Mean over azimuths of the Pearson correlation between prediction and target (7–120 m; azimuths whose
    /// target or prediction is constant count as 0).
    pub correlation: f64,
}

/// The mean level of the target and of the model's prediction over every bin of one range band: whether the
/// model predicts as much return as the radar measures there. A model too bright at short range pulls the cost
/// towards poses that show it less of the near ground, which a waveform loss averaged over all bins hides.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct BandLevel {
    /// The band's ranges, m.
    pub from_m: f64,
    pub to_m: f64,
    /// Mean normalized target, and mean prediction, over the band's bins of every azimuth.
    pub target: f64,
    pub model: f64,
}

/// The range bands of [`QualityReport::bands`], m: the near ground (which reaches the radar through its
/// elevation sidelobes), the ground entering the main lobe, and the far field.
pub const BANDS_M: [(f64, f64); 4] = [(7.0, 20.0), (20.0, 40.0), (40.0, 80.0), (80.0, 120.0)];

#[derive(Clone, Debug, Serialize)]
pub struct QualityReport {
    pub sequence: String,
    pub azimuths: usize,
    pub model: Scores,
    pub zero: Scores,
    pub occupancy: Scores,
    /// The mean levels per range band ([`BANDS_M`]).
    pub bands: Vec<BandLevel>,
}

impl std::fmt::Display for QualityReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{} ({} azimuths)      masked MSE   correlation", self.sequence, self.azimuths)?;
        for (name, s) in [("model", &self.model), ("all-zero", &self.zero), ("occupancy only", &self.occupancy)] {
            writeln!(f, "  {name:<16} {:>14.6} {:>13.4}", s.masked_mse, s.correlation)?;
        }
        writeln!(f, "  mean level        target         model   model/target")?;
        for b in &self.bands {
            let band = format!("{:.0}–{:.0} m", b.from_m, b.to_m);
            let ratio = if b.target > 0.0 { format!("{:.3}", b.model / b.target) } else { "–".into() };
            writeln!(f, "  {band:<14} {:>9.6} {:>13.6} {:>14}", b.target, b.model, ratio)?;
        }
        Ok(())
    }
}

/// Scores `loaded` on every `stride`-th azimuth of the radar frames of `seq` against `map`.
pub fn evaluate(
    loaded: &LoadedModel,
    seq: &Sequence,
    map: &SubmapMap,
    map_dir: &Path,
    stride: usize,
    progress: &dyn Progress,
) -> Result<QualityReport, TrainError> {
    let cfg = TrainConfig { azimuth_stride: stride, filter: loaded.sidecar.filter.enabled, ..TrainConfig::default() };
    let data: SequenceData =
        build_sequence(seq, map, map_dir, &loaded.sidecar.patch, &loaded.sidecar.filter, &cfg, progress)?;
    let mc = &loaded.model.config;
    let (n_r, s) = (mc.n_r as usize, mc.patch_size);
    let scale = loaded.sidecar.normalization_scale;
    let first = (7.0 / mc.resolution_m).ceil() as usize;
    let device = loaded.vs.device();
    let mut acc = [Acc::default(), Acc::default(), Acc::default()];
    let band_bins: Vec<(usize, usize)> = BANDS_M
        .iter()
        .map(|&(a, b)| {
            // A model whose range grid ends before a band's far edge scores what it has of it (maybe nothing).
            let bin = |m: f64| ((m / mc.resolution_m).ceil() as usize).min(n_r);
            (bin(a), bin(b))
        })
        .collect();
    // Per band: the sums of target and prediction, and the bins summed.
    let mut levels = vec![(0f64, 0f64, 0usize); BANDS_M.len()];
    let mut count = 0;
    for frame in &data.frames {
        let m = frame.len() as i64;
        let patches: Vec<f32> = frame.iter().flat_map(|e| e.patch.iter().map(|&c| c as f32 * 0.01)).collect();
        let x = Tensor::from_slice(&patches).view([m, 1, s, s]).to_device(device);
        let pred: Vec<f32> = tch::no_grad(|| {
            Vec::try_from(loaded.model.forward_t(&x, false).sigmoid().to_device(tch::Device::Cpu).flatten(0, 1))
        })
        .map_err(|e| TrainError::Data(format!("prediction: {e}")))?;
        let occ: Vec<f32> =
            Vec::try_from(occupancy(&x, mc.n_r, mc.resolution_m).to_device(tch::Device::Cpu).flatten(0, 1))
                .map_err(|e| TrainError::Data(format!("occupancy: {e}")))?;
        for (k, e) in frame.iter().enumerate() {
            let mut target = vec![0f32; n_r];
            for &(j, v) in &e.target {
                target[j as usize] = (v as f64 / scale).min(1.0) as f32;
            }
            let o = &occ[k * n_r..(k + 1) * n_r];
            let p = &pred[k * n_r..(k + 1) * n_r];
            let zero = vec![0f32; n_r];
            let mask = covis_mask(o, &target, cfg.tau, cfg.window as usize);
            for (a, guess) in acc.iter_mut().zip([p, &zero[..], o]) {
                a.add(guess, &target, &mask, first);
            }
            for (l, &(from, to)) in levels.iter_mut().zip(&band_bins) {
                l.0 += target[from..to].iter().map(|&v| v as f64).sum::<f64>();
                l.1 += p[from..to].iter().map(|&v| v as f64).sum::<f64>();
                l.2 += to - from;
            }
            count += 1;
        }
    }
    let [model, zero, occ] = acc.map(|a| a.scores());
    let bands = BANDS_M
        .iter()
        .zip(levels)
        .map(|(&(from_m, to_m), (t, m, n))| {
            let n = n.max(1) as f64;
            BandLevel { from_m, to_m, target: t / n, model: m / n }
        })
        .collect();
    Ok(QualityReport { sequence: data.name, azimuths: count, model, zero, occupancy: occ, bands })
}

/// R ∪ N of the co-visibility loss, N = 10·|C| bins spread evenly over the background B.
fn covis_mask(occ: &[f32], target: &[f32], tau: f64, window: usize) -> Vec<bool> {
    let n = occ.len();
    let c: Vec<bool> = (0..n).map(|k| occ[k] > 0.5 && target[k] as f64 > tau).collect();
    let mut mask = vec![false; n];
    for k in (0..n).filter(|&k| c[k]) {
        for m in &mut mask[k.saturating_sub(window)..(k + window + 1).min(n)] {
            *m = true;
        }
    }
    let background: Vec<usize> = (0..n).filter(|&k| !mask[k] && occ[k] <= 0.5 && (target[k] as f64) < tau).collect();
    let want = 10 * c.iter().filter(|&&v| v).count();
    if want > 0 && !background.is_empty() {
        let step = (background.len() as f64 / want as f64).max(1.0);
        let mut x = 0.0;
        while (x as usize) < background.len() {
            mask[background[x as usize]] = true;
            x += step;
        }
    }
    mask
}

#[derive(Default, Clone, Copy)]
struct Acc {
    se: f64,
    n: f64,
    corr: f64,
    rows: f64,
}

impl Acc {
    fn add(&mut self, pred: &[f32], target: &[f32], mask: &[bool], first: usize) {
        for k in 0..pred.len() {
            if mask[k] {
                self.se += (pred[k] as f64 - target[k] as f64).powi(2);
                self.n += 1.0;
            }
        }
        let (p, t) = (&pred[first..], &target[first..]);
        let len = p.len() as f64;
        let (mp, mt) = (p.iter().map(|&v| v as f64).sum::<f64>() / len, t.iter().map(|&v| v as f64).sum::<f64>() / len);
        let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
        for (a, b) in p.iter().zip(t) {
            let (x, y) = (*a as f64 - mp, *b as f64 - mt);
            sxy += x * y;
            sxx += x * x;
            syy += y * y;
        }
        self.corr += if sxx > 0.0 && syy > 0.0 { sxy / (sxx * syy).sqrt() } else { 0.0 };
        self.rows += 1.0;
    }

    fn scores(self) -> Scores {
        Scores { masked_mse: self.se / self.n.max(1.0), correlation: self.corr / self.rows.max(1.0) }
    }
}
