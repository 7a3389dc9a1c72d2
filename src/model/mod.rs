//! The learned lidar-to-radar forward model (SPEC §6, paper §III-B): a range patch `[B,1,61,61]` (metres, 0 = no
//! hit) → logits `[B,N_r]` of the azimuth's radar waveform (sigmoid gives intensity).
//!
//! CNN backbone (3 × conv-BN-ReLU-maxpool) → 49 tokens + learned positional embedding → Transformer encoder
//! (post-norm, GELU) → 1-D transposed-convolution translator and decoder up to N_r bins → fused with the geometry
//! skip branch (each lidar range mapped to its radar bin) → logits.

pub mod train;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor, nn};

/// The geometry skip branch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SkipBranch {
    /// The paper's binary occupancy: bin round(r/res) is 1 when any lidar range maps to it.
    Binary,
    /// The reference code's soft variant: a histogram of ranges smoothed by a 25-tap Gaussian (σ = 3 bins),
    /// saturated as 1 − e^(−x) and scaled by a learned scalar (init 0.4).
    Gaussian,
    /// Binary occupancy of the beam only: the patch's centre columns, ±[`BEAM_HALF_WIDTH`] of its width (±1.0° at
    /// the default 61 × 0.1° patch, about the radar's one-way half-power beamwidth of 1.8°). The paper's
    /// occupancy counts every range of the ±3° patch, and its loss then leaves the bins of targets beside the beam
    /// unsupervised (they are lidar-occupied, so not background): the prediction may show them, which blurs it
    /// across azimuths and flattens the cost in yaw. With the beam's occupancy, such bins are background the loss
    /// supervises too. Same weights as `Binary`, so one can start the other (`drlisa train --init`).
    Beam,
    /// The beam's two-way gain: each bin holds the largest (G_a·G_e)² of the lidar hits that map to it, with
    /// Gaussian azimuth and elevation patterns ([`BeamPattern`]) about the patch's centre pixel. The binary
    /// branches do not change while a hit moves inside the ±3° patch, so z, roll and pitch reach the cost only
    /// through the CNN; this branch changes with a hit's elevation, strongest at the beam's flanks where the ground
    /// enters it. The loss's occupancy stays the `Beam` branch's. Same weights as `Binary` and `Beam`.
    Pattern,
    /// No skip branch (the `--no-skip` ablation).
    None,
}

/// The radar beam the `Pattern` skip branch weighs a patch's pixels by: one-way half-power widths, Gaussian.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BeamPattern {
    /// One-way half-power azimuth beamwidth, degrees. Default 1.8 (the figure usually quoted for Navtech radars).
    pub azimuth_deg: f64,
    /// One-way half-power elevation beamwidth, degrees. Default 3 (no vendor pattern is public; the simulator's
    /// main lobe).
    pub elevation_deg: f64,
    /// Angular size of a patch pixel, degrees: the patch's resolution. Default 0.1.
    pub pixel_deg: f64,
    /// Elevation of the patch's centre row, degrees: the patch's `elevation_deg` (the beam's axis lies that far
    /// above the centre pixel). Default 0.
    pub centre_elevation_deg: f64,
    /// One-way elevation sidelobe floor, dB below the axis (e.g. −15): the elevation pattern is the larger of
    /// the Gaussian main lobe and this level, so the near ground, which a fan beam sees through its sidelobes,
    /// is not weighed to nothing. Default none (the main lobe only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub elevation_sidelobe_db: Option<f64>,
    /// Weigh elevation in decibels instead of linear power: `G_a² · max(0, 1 + 10·log10(G_e²) / range)`, 1 on
    /// the axis and 0 at `range` dB (two-way) down. The radar waveform is log-compressed power, so a hit 30 dB
    /// down the elevation pattern still moves it by a visible fraction of its span, where the linear gain is
    /// 0.001. The azimuth stays linear: in decibels it too weighs hits ±2.5° beside the beam, and the yaw basins
    /// collapsed (measured, docs/results.md). Default none (linear).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub elevation_db_range: Option<f64>,
    /// With the two options above: feed their pattern as a channel of its own beside the plain main-lobe
    /// pattern, so the fusion can tell a sidelobe hit from a weak one beside the axis (the fusion then takes 10
    /// channels; a 9-channel model starts it with the new channel's weights zero). Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub near_ground_channel: bool,
}

impl Default for BeamPattern {
    fn default() -> Self {
        BeamPattern {
            azimuth_deg: 1.8,
            elevation_deg: 3.0,
            pixel_deg: 0.1,
            centre_elevation_deg: 0.0,
            elevation_sidelobe_db: None,
            elevation_db_range: None,
            near_ground_channel: false,
        }
    }
}

impl BeamPattern {
    /// The pattern of the skip branch's first channel: this one, or with a near-ground channel beside it, this
    /// one without the sidelobe floor and decibels (the plain main lobe).
    pub fn first_channel(&self) -> BeamPattern {
        if !self.near_ground_channel {
            return self.clone();
        }
        BeamPattern {
            elevation_sidelobe_db: None,
            elevation_db_range: None,
            near_ground_channel: false,
            ..self.clone()
        }
    }

    /// What is wrong with the pattern's numbers, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(self.azimuth_deg.is_finite()
            && self.azimuth_deg > 0.0
            && self.elevation_deg.is_finite()
            && self.elevation_deg > 0.0)
        {
            return Some(format!("beamwidths {}°, {}° are not positive", self.azimuth_deg, self.elevation_deg));
        }
        if let Some(db) = self.elevation_sidelobe_db.filter(|db| !(db.is_finite() && *db < 0.0)) {
            return Some(format!("elevation sidelobe level {db} dB is not below the axis (negative)"));
        }
        if let Some(r) = self.elevation_db_range.filter(|r| !(r.is_finite() && *r > 0.0)) {
            return Some(format!("decibel range {r} dB is not positive"));
        }
        if self.near_ground_channel && self.elevation_sidelobe_db.is_none() && self.elevation_db_range.is_none() {
            return Some("a near-ground channel needs a sidelobe floor or a decibel range".into());
        }
        None
    }

    /// Two-way power gain `[S·S]` of an S×S patch's pixels, row-major, 1 on the beam's axis (the centre pixel
    /// of a centred patch).
    pub fn two_way_gain(&self, size: usize) -> Vec<f32> {
        let c = (size / 2) as f64;
        let g = |x: f64, w: f64| (-4.0 * std::f64::consts::LN_2 * (x / w).powi(2)).exp();
        let floor = self.elevation_sidelobe_db.map_or(0.0, |db| 10f64.powf(db / 10.0));
        let decibels = |two_way: f64, range: f64| (1.0 + 10.0 * two_way.max(1e-30).log10() / range).max(0.0);
        let mut out = Vec::with_capacity(size * size);
        for row in 0..size {
            // The row's elevation (row 0 looks up).
            let e = self.centre_elevation_deg + (c - row as f64) * self.pixel_deg;
            for col in 0..size {
                let a = (col as f64 - c) * self.pixel_deg;
                let (ga, ge) = (g(a, self.azimuth_deg), g(e, self.elevation_deg).max(floor));
                let gain = match self.elevation_db_range {
                    Some(range) => ga.powi(2) * decibels(ge.powi(2), range),
                    None => (ga * ge).powi(2),
                };
                out.push(gain as f32);
            }
        }
        out
    }
}

#[cfg(test)]
mod beam_tests {
    use super::BeamPattern;

    #[test]
    fn the_beam_axis_follows_the_patch_centre_row() {
        let argmax = |b: &BeamPattern| {
            let g = b.two_way_gain(61);
            let k = (0..g.len()).max_by(|&i, &j| g[i].total_cmp(&g[j])).unwrap();
            (k / 61, k % 61, g[k])
        };
        assert_eq!(argmax(&BeamPattern::default()), (30, 30, 1.0));
        // Rows +2° … −10° at 0.2°: the axis (0°) is row 10.
        let low = BeamPattern { pixel_deg: 0.2, centre_elevation_deg: -4.0, ..Default::default() };
        assert_eq!(argmax(&low), (10, 30, 1.0));
    }

    #[test]
    fn sidelobes_and_decibels_keep_the_near_ground() {
        // Row 60 of the lowered patch looks 10° down: 3.3 main-lobe widths off the axis.
        let low = BeamPattern { pixel_deg: 0.2, centre_elevation_deg: -4.0, ..Default::default() };
        let at = |b: &BeamPattern, row: usize, col: usize| b.two_way_gain(61)[row * 61 + col] as f64;
        assert!(at(&low, 60, 30) < 1e-10);
        let side = BeamPattern { elevation_sidelobe_db: Some(-15.0), ..low.clone() };
        assert!((at(&side, 60, 30) - 1e-3).abs() < 1e-9, "{}", at(&side, 60, 30));
        // 30 dB down of a 60 dB range is half; the axis stays 1; past the range it is 0.
        let db = BeamPattern { elevation_db_range: Some(60.0), ..side.clone() };
        assert!((at(&db, 60, 30) - 0.5).abs() < 1e-6, "{}", at(&db, 60, 30));
        assert_eq!(at(&db, 10, 30), 1.0);
        // The azimuth stays linear: 6° beside the beam is nothing.
        assert!(at(&db, 60, 0) < 1e-20);
        // The linear pattern is the default's, so old sidecars read as before.
        let json = serde_json::to_string(&low).unwrap();
        assert!(!json.contains("sidelobe") && !json.contains("db_range"), "{json}");
    }
}

/// Half-width of the `Beam` skip branch's columns as a fraction of the patch width (1/6: 21 of 61 columns).
pub const BEAM_HALF_WIDTH: f64 = 1.0 / 6.0;

impl SkipBranch {
    /// Whether the two branches have the same weights (so that one model's weights can start the other).
    pub fn same_weights(self, other: SkipBranch) -> bool {
        let class = |s: SkipBranch| match s {
            SkipBranch::Binary | SkipBranch::Beam | SkipBranch::Pattern => 0,
            SkipBranch::Gaussian => 1,
            SkipBranch::None => 2,
        };
        class(self) == class(other)
    }
}

/// Model size and geometry. Serialized into the model's JSON sidecar.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub preset: String,
    /// CNN channels of the three blocks.
    pub channels: [i64; 3],
    /// Token dimension (= last CNN channel count).
    pub dim: i64,
    pub layers: i64,
    pub heads: i64,
    pub feedforward: i64,
    /// Output bins and their size.
    pub n_r: i64,
    pub resolution_m: f64,
    /// Input patch side.
    pub patch_size: i64,
    pub skip: SkipBranch,
    /// The beam of the `Pattern` skip branch (unused by the others).
    #[serde(default)]
    pub beam: BeamPattern,
}

impl ModelConfig {
    /// The paper's model (≈4.05 M parameters).
    pub fn paper() -> ModelConfig {
        ModelConfig {
            preset: "paper".into(),
            channels: [64, 128, 256],
            dim: 256,
            layers: 4,
            heads: 8,
            feedforward: 1024,
            n_r: 2736,
            resolution_m: 0.04381,
            patch_size: 61,
            skip: SkipBranch::Binary,
            beam: BeamPattern::default(),
        }
    }

    /// The CPU-sized model (≈0.63 M parameters).
    pub fn fast() -> ModelConfig {
        ModelConfig {
            preset: "fast".into(),
            channels: [32, 64, 128],
            dim: 128,
            layers: 2,
            heads: 8,
            feedforward: 256,
            ..Self::paper()
        }
    }

    pub fn preset(name: &str) -> Option<ModelConfig> {
        match name {
            "paper" => Some(Self::paper()),
            "fast" => Some(Self::fast()),
            _ => None,
        }
    }

    /// Tokens after the backbone (61 → 30 → 15 → 7: 49).
    pub fn tokens(&self) -> i64 {
        let side = self.patch_size / 2 / 2 / 2;
        side * side
    }

    /// Multiply-adds ×2 (FLOPs) of one patch's forward pass, counted layer by layer (convolutions, attention,
    /// feed-forward, transposed convolutions; normalizations and activations ignored).
    pub fn flops_per_patch(&self) -> f64 {
        let c = self.channels;
        let mut f = 0.0;
        let mut side = self.patch_size as f64;
        let mut cin = 1.0;
        for &co in &c {
            f += 2.0 * side * side * cin * co as f64 * 9.0;
            side = (side / 2.0).floor();
            cin = co as f64;
        }
        let (t, d, ff) = (self.tokens() as f64, self.dim as f64, self.feedforward as f64);
        f += self.layers as f64
            * (2.0 * t * d * 3.0 * d + 2.0 * 2.0 * t * t * d + 2.0 * t * d * d + 2.0 * 2.0 * t * d * ff);
        let l1 = ((self.tokens() - 1) * 3 - 2 + 29) as f64;
        f += 2.0 * t * d * 64.0 * 29.0; // translator: every input position scatters into 29 taps
        let chans = [64.0, 64.0, 32.0, 16.0, 8.0];
        let mut len = l1;
        for i in 0..4 {
            f += 2.0 * len * chans[i] * chans[i + 1] * 4.0;
            len *= 2.0;
        }
        f += 2.0 * len * (9.0 * 8.0 + 8.0) * 5.0;
        f
    }

    /// Checks the geometry adds up to N_r bins.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        let b = &self.beam;
        if !(b.azimuth_deg > 0.0 && b.elevation_deg > 0.0 && b.pixel_deg > 0.0) {
            return bad(format!(
                "beam pattern widths and pixel size must be positive (azimuth {}°, elevation {}°, pixel {}°)",
                b.azimuth_deg, b.elevation_deg, b.pixel_deg
            ));
        }
        if self.dim != self.channels[2] {
            return bad(format!(
                "token dimension {} must equal the last CNN channel count {}",
                self.dim, self.channels[2]
            ));
        }
        if self.dim % self.heads != 0 {
            return bad(format!("{} heads do not divide the token dimension {}", self.heads, self.dim));
        }
        let translated = (self.tokens() - 1) * 3 - 2 + 29;
        if translated * 16 != self.n_r {
            return bad(format!("{} tokens decode to {} bins, not N_r = {}", self.tokens(), translated * 16, self.n_r));
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model configuration: {0}")]
    Config(String),
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

fn bn1(p: nn::Path, c: i64) -> nn::BatchNorm {
    // tch initializes BN weights Uniform(0, 1); PyTorch uses ones.
    nn::batch_norm1d(p, c, nn::BatchNormConfig { ws_init: nn::Init::Const(1.0), ..Default::default() })
}

fn bn2(p: nn::Path, c: i64) -> nn::BatchNorm {
    nn::batch_norm2d(p, c, nn::BatchNormConfig { ws_init: nn::Init::Const(1.0), ..Default::default() })
}

/// One post-norm Transformer encoder layer (as `nn.TransformerEncoderLayer(norm_first=False, activation="gelu")`).
#[derive(Debug)]
struct EncoderLayer {
    qkv: nn::Linear,
    out: nn::Linear,
    ff1: nn::Linear,
    ff2: nn::Linear,
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    heads: i64,
}

impl EncoderLayer {
    fn new(p: &nn::Path, dim: i64, heads: i64, ff: i64) -> EncoderLayer {
        EncoderLayer {
            qkv: nn::linear(p / "self_attn" / "in_proj", dim, 3 * dim, Default::default()),
            out: nn::linear(p / "self_attn" / "out_proj", dim, dim, Default::default()),
            ff1: nn::linear(p / "linear1", dim, ff, Default::default()),
            ff2: nn::linear(p / "linear2", ff, dim, Default::default()),
            norm1: nn::layer_norm(p / "norm1", vec![dim], Default::default()),
            norm2: nn::layer_norm(p / "norm2", vec![dim], Default::default()),
            heads,
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, t, d) = x.size3().expect("[B,T,D]");
        let hd = d / self.heads;
        let qkv = x.apply(&self.qkv).view([b, t, 3, self.heads, hd]).permute([2, 0, 3, 1, 4]);
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        let a = Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, 0.0, false, None, false);
        let a = a.transpose(1, 2).contiguous().view([b, t, d]).apply(&self.out);
        let x = (x + a).apply(&self.norm1);
        let f = x.apply(&self.ff1).gelu("none").apply(&self.ff2);
        (x + f).apply(&self.norm2)
    }
}

/// The forward model.
#[derive(Debug)]
pub struct ForwardModel {
    pub config: ModelConfig,
    convs: Vec<(nn::Conv2D, nn::BatchNorm)>,
    pos: Tensor,
    layers: Vec<EncoderLayer>,
    translator: (nn::ConvTranspose1D, nn::BatchNorm),
    decoder: Vec<(nn::ConvTranspose1D, nn::BatchNorm)>,
    fuse1: (nn::Conv1D, nn::BatchNorm),
    fuse2: nn::Conv1D,
    skip_scale: Option<Tensor>,
    /// The `Pattern` branch's two-way gain `[S·S]` of the patch's pixels (computed once, not per batch).
    pattern_gain: Option<Tensor>,
    /// The `near_ground_channel` pattern's gain (the sidelobe floor and decibels), when it has one.
    near_ground_gain: Option<Tensor>,
}

impl ForwardModel {
    /// Creates the variables under `p` (PyTorch-style names, so weights map one to one).
    pub fn new(p: &nn::Path, config: ModelConfig) -> Result<ForwardModel, ModelError> {
        config.validate()?;
        let c = config.channels;
        let conv = |i: usize, cin: i64, cout: i64| {
            let cfg = nn::ConvConfig { padding: 1, ..Default::default() };
            (
                nn::conv2d(p / "backbone" / (3 * i).to_string(), cin, cout, 3, cfg),
                bn2(p / "backbone" / (3 * i + 1).to_string(), cout),
            )
        };
        let convs = vec![conv(0, 1, c[0]), conv(1, c[0], c[1]), conv(2, c[1], c[2])];
        let pos = p.var("pos_embedding", &[1, config.tokens(), config.dim], nn::Init::Randn { mean: 0.0, stdev: 0.02 });
        let layers = (0..config.layers)
            .map(|i| {
                EncoderLayer::new(
                    &(p / "encoder" / "layers" / i.to_string()),
                    config.dim,
                    config.heads,
                    config.feedforward,
                )
            })
            .collect();
        let ct = |path: nn::Path, cin: i64, cout: i64, k: i64, s: i64| {
            nn::conv_transpose1d(
                path,
                cin,
                cout,
                k,
                nn::ConvTransposeConfig { stride: s, padding: 1, ..Default::default() },
            )
        };
        let translator = (ct(p / "translator" / "0", config.dim, 64, 29, 3), bn1(p / "translator" / "1", 64));
        let chans = [64, 64, 32, 16, 8];
        let decoder = (0..4)
            .map(|i| {
                (
                    ct(p / "decoder" / (3 * i).to_string(), chans[i], chans[i + 1], 4, 2),
                    bn1(p / "decoder" / (3 * i + 1).to_string(), chans[i + 1]),
                )
            })
            .collect();
        let fuse_in = match config.skip {
            SkipBranch::None => 8,
            SkipBranch::Pattern if config.beam.near_ground_channel => 10,
            _ => 9,
        };
        let c1 = nn::ConvConfig { padding: 2, ..Default::default() };
        let fuse1 = (nn::conv1d(p / "fusion" / "0", fuse_in, 8, 5, c1), bn1(p / "fusion" / "1", 8));
        let fuse2 = nn::conv1d(p / "fusion" / "3", 8, 1, 5, c1);
        let skip_scale =
            (config.skip == SkipBranch::Gaussian).then(|| p.var("depth_skip_scale", &[1], nn::Init::Const(0.4)));
        let gain =
            |b: &BeamPattern| Tensor::from_slice(&b.two_way_gain(config.patch_size as usize)).to_device(p.device());
        let pattern = config.skip == SkipBranch::Pattern;
        let two = pattern && config.beam.near_ground_channel;
        let pattern_gain = pattern.then(|| gain(&config.beam.first_channel()));
        let near_ground_gain = two.then(|| gain(&config.beam));
        Ok(ForwardModel {
            config,
            convs,
            pos,
            layers,
            translator,
            decoder,
            fuse1,
            fuse2,
            skip_scale,
            pattern_gain,
            near_ground_gain,
        })
    }

    /// The skip branch's waveform `[B, N_r]` for patches `[B,1,S,S]` (also the lidar occupancy of the loss).
    /// With the `Beam` and `Pattern` branches, only the beam's columns count.
    pub fn occupancy(&self, patches: &Tensor) -> Tensor {
        match self.config.skip {
            SkipBranch::Beam | SkipBranch::Pattern => {
                occupancy(&beam_columns(patches), self.config.n_r, self.config.resolution_m)
            }
            _ => occupancy(patches, self.config.n_r, self.config.resolution_m),
        }
    }

    /// What the skip branch feeds the fusion `[B, N_r]` (without a skip branch, the occupancy, for display).
    pub fn skip_waveform(&self, patches: &Tensor) -> Tensor {
        match self.config.skip {
            SkipBranch::Pattern => self.beam_gain(patches),
            SkipBranch::Gaussian => {
                let prior = soft_prior(patches, self.config.n_r, self.config.resolution_m);
                prior * self.skip_scale.as_ref().expect("Gaussian skip has a scale")
            }
            _ => self.occupancy(patches),
        }
    }

    /// The `Pattern` skip branch's waveform `[B, N_r]`: per bin, the largest two-way beam gain of its hits (with
    /// a near-ground channel, of the main lobe).
    pub fn beam_gain(&self, patches: &Tensor) -> Tensor {
        self.gain_waveform(patches, &self.config.beam.first_channel(), self.pattern_gain.as_ref())
    }

    /// `pattern`'s gain of each bin's hits `[B, N_r]`, from the cached gain where the patch size is the model's.
    fn gain_waveform(&self, patches: &Tensor, pattern: &BeamPattern, cached: Option<&Tensor>) -> Tensor {
        let c = &self.config;
        let s = patches.size()[3];
        let gain = match cached {
            Some(g) if s == c.patch_size => g.to_device(patches.device()),
            _ => Tensor::from_slice(&pattern.two_way_gain(s as usize)).to_device(patches.device()),
        };
        beam_gain(patches, &gain, c.n_r, c.resolution_m)
    }

    /// The decoder's channels `[B, 8, N_r]` with the skip branch's waveform appended as a channel (and the
    /// near-ground channel after it, where the beam has one).
    fn with_skip(&self, y: Tensor, patches: &Tensor) -> Tensor {
        match self.config.skip {
            SkipBranch::None => y,
            SkipBranch::Pattern if self.config.beam.near_ground_channel => {
                let near = self.gain_waveform(patches, &self.config.beam, self.near_ground_gain.as_ref());
                Tensor::cat(&[y, self.skip_waveform(patches).unsqueeze(1), near.unsqueeze(1)], 1)
            }
            _ => Tensor::cat(&[y, self.skip_waveform(patches).unsqueeze(1)], 1),
        }
    }

    /// Logits `[B, N_r]`.
    pub fn forward_t(&self, patches: &Tensor, train: bool) -> Tensor {
        let b = patches.size()[0];
        let mut x = patches.shallow_clone();
        for (conv, bn) in &self.convs {
            x = x.apply(conv).apply_t(bn, train).relu().max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
        }
        // [B, C, 7, 7] → tokens [B, 49, C].
        let mut t = x.flatten(2, 3).transpose(1, 2) + &self.pos;
        for layer in &self.layers {
            t = layer.forward(&t);
        }
        let mut y = t.transpose(1, 2).apply(&self.translator.0).apply_t(&self.translator.1, train).relu();
        for (ct, bn) in &self.decoder {
            y = y.apply(ct).apply_t(bn, train).relu();
        }
        let fused = self.with_skip(y, patches);
        fused.apply(&self.fuse1.0).apply_t(&self.fuse1.1, train).relu().apply(&self.fuse2).view([b, self.config.n_r])
    }
}

/// Eval-mode BatchNorm as a per-channel affine map `y = s·x + t`.
fn bn_affine(bn: &nn::BatchNorm) -> (Tensor, Tensor) {
    let s = (&bn.running_var + 1e-5).rsqrt();
    let s = match &bn.ws {
        Some(w) => s * w,
        None => s,
    };
    let t = -&bn.running_mean * &s;
    let t = match &bn.bs {
        Some(b) => t + b,
        None => t,
    };
    (s, t)
}

/// Folds `bn` into a convolution whose weight has its output channels along `out_dim` (0 for convolutions, 1 for
/// transposed convolutions): `bn(conv(x)) = conv'(x)`.
fn fold(ws: &Tensor, bs: Option<&Tensor>, bn: &nn::BatchNorm, out_dim: usize) -> (Tensor, Tensor) {
    let (s, t) = bn_affine(bn);
    let mut shape = vec![1i64; ws.dim()];
    shape[out_dim] = -1;
    let w = ws * s.view(shape.as_slice());
    let b = match bs {
        Some(b) => b * &s + t,
        None => t,
    };
    (w, b)
}

/// 2×2 max-pooling (stride 2, odd edges dropped, as `max_pool2d`) as two strided maxima: the same values, and on
/// CPU about 10× faster than libtorch's `max_pool2d` for these shapes.
fn max_pool_2x2(x: &Tensor) -> Tensor {
    let size = x.size();
    let (h, w) = (size[2] / 2 * 2, size[3] / 2 * 2);
    let rows = x.slice(2, 0, h, 2).maximum(&x.slice(2, 1, h, 2));
    rows.slice(3, 0, w, 2).maximum(&rows.slice(3, 1, w, 2))
}

/// `x` `[N, C, H, W]` stored channels-last (strides `[HWC, 1, WC, C]`): the same values, no copy if it is already.
fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// `max_pool2d(conv2d(x, w, b, padding 1), 2)` for a 3×3 convolution: for each of the four offsets of the
/// pooling window, a stride-2 convolution computes just those outputs, and the four are reduced by an
/// elementwise maximum. The same values as convolving at full resolution and pooling (odd edges dropped), without
/// writing the full-resolution activations; on CPU about 5× faster for the first block (one input channel).
fn conv3x3_max_pool(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    let side = x.size()[2];
    let n = side / 2;
    let padded = x.constant_pad_nd([1, 1, 1, 1]);
    let mut out: Option<Tensor> = None;
    for dy in 0..2 {
        for dx in 0..2 {
            let window = padded.narrow(2, dy, 2 * n + 1).narrow(3, dx, 2 * n + 1);
            let y = window.conv2d(w, Some(b), [2, 2], [0, 0], [1, 1], 1);
            out = Some(match out {
                None => y,
                Some(o) => o.maximum(&y),
            });
        }
    }
    out.expect("four offsets")
}

impl ForwardModel {
    /// Logits `[B, N_r]` for inference: the same function as `forward_t(x, false)`, evaluated faster. BatchNorm
    /// is folded into the preceding (transposed) convolutions, pooling is [`max_pool_2x2`] or, in the first
    /// block, fused with the convolution ([`conv3x3_max_pool`]), and ReLU comes after pooling (they commute, so
    /// it touches a quarter of the values). Folding costs well under a millisecond, so it is redone per call and
    /// always matches the current weights.
    pub fn forward_inference(&self, patches: &Tensor) -> Tensor {
        let b = patches.size()[0];
        let mut x = patches.shallow_clone();
        for (conv, bn) in &self.convs {
            let (w, bias) = fold(&conv.ws, conv.bs.as_ref(), bn, 0);
            // One input channel: four strided convolutions beat one full-resolution convolution by far; with
            // more channels the full-resolution convolution is faster, and only the pooling is replaced. Those
            // run channels-last: a scan 3–5 % sooner on CPU (docs/models.md).
            x = if x.size()[1] == 1 {
                conv3x3_max_pool(&x, &w, &bias)
            } else {
                max_pool_2x2(&channels_last(&x).conv2d(&channels_last(&w), Some(&bias), [1, 1], [1, 1], [1, 1], 1))
            }
            .relu();
        }
        // Channels-last [B, C, 7, 7] flattens to tokens [B, 49, C] without a copy.
        let mut t = x.flatten(2, 3).transpose(1, 2) + &self.pos;
        for layer in &self.layers {
            t = layer.forward(&t);
        }
        let (w, bias) = fold(&self.translator.0.ws, self.translator.0.bs.as_ref(), &self.translator.1, 1);
        let mut y = t.transpose(1, 2).conv_transpose1d(&w, Some(&bias), [3], [1], [0], 1, [1]).relu();
        for (ct, bn) in &self.decoder {
            let (w, bias) = fold(&ct.ws, ct.bs.as_ref(), bn, 1);
            y = y.conv_transpose1d(&w, Some(&bias), [2], [1], [0], 1, [1]).relu();
        }
        let fused = self.with_skip(y, patches);
        let (w, bias) = fold(&self.fuse1.0.ws, self.fuse1.0.bs.as_ref(), &self.fuse1.1, 0);
        let z = fused.conv1d(&w, Some(&bias), [1], [2], [1], 1).relu();
        z.conv1d(&self.fuse2.ws, self.fuse2.bs.as_ref(), [1], [2], [1], 1).view([b, self.config.n_r])
    }
}

/// Copies `src`'s weights into `dst` by name. A model with a near-ground channel starts from one without it:
/// the fusion's weights of the channel it lacks are zero, so the started model predicts exactly as `src` does.
pub fn copy_weights(dst: &mut nn::VarStore, src: &nn::VarStore) -> Result<(), String> {
    const FUSION_IN: &str = "fusion.0.weight";
    let theirs = src.variables();
    let mut ours = dst.variables();
    let _guard = tch::no_grad_guard();
    for (name, var) in ours.iter_mut() {
        let Some(from) = theirs.get(name) else { return Err(format!("it has no variable `{name}`")) };
        let (to, have) = (var.size(), from.size());
        if to == have {
            var.copy_(from);
        } else if name == FUSION_IN && to.len() == 3 && to[0] == have[0] && to[2] == have[2] && to[1] == have[1] + 1 {
            var.narrow(1, 0, have[1]).copy_(from);
            let _ = var.narrow(1, have[1], 1).zero_();
        } else {
            return Err(format!("`{name}` is {have:?} there, {to:?} here"));
        }
    }
    Ok(())
}

/// Bin index of every pixel (`n_r` for no hit or out of range) as `[B, S·S]` longs.
fn bin_index(patches: &Tensor, n_r: i64, res: f64) -> Tensor {
    let b = patches.size()[0];
    let r = patches.reshape([b, -1]);
    let idx = (&r / res).round().to_kind(Kind::Int64);
    let valid = r.gt(0.0).logical_and(&idx.lt(n_r));
    idx.where_self(&valid, &Tensor::from(n_r).to_device(r.device()))
}

/// The centre columns of patches `[B,1,S,S]` that the `Beam` skip branch counts: `[B,1,S,W]`.
pub fn beam_columns(patches: &Tensor) -> Tensor {
    let s = patches.size()[3];
    let half = (BEAM_HALF_WIDTH * s as f64).round() as i64;
    let centre = s / 2;
    let from = (centre - half).max(0);
    patches.narrow(3, from, (centre + half + 1).min(s) - from).contiguous()
}

/// The paper's binary occupancy waveform `[B, n_r]`.
pub fn occupancy(patches: &Tensor, n_r: i64, res: f64) -> Tensor {
    let b = patches.size()[0];
    let idx = bin_index(patches, n_r, res);
    let ones = Tensor::ones_like(&idx).to_kind(Kind::Float);
    let hist = Tensor::zeros([b, n_r + 1], (Kind::Float, patches.device())).scatter_add(1, &idx, &ones);
    hist.narrow(1, 0, n_r).gt(0.0).to_kind(Kind::Float)
}

/// Per bin, the largest `gain[pixel]` (`[S·S]`) of the hits of patches `[B,1,S,S]` that map to it: `[B, n_r]`.
pub fn beam_gain(patches: &Tensor, gain: &Tensor, n_r: i64, res: f64) -> Tensor {
    let b = patches.size()[0];
    let idx = bin_index(patches, n_r, res);
    let src = gain.to_kind(patches.kind()).unsqueeze(0).expand_as(&idx).contiguous();
    let out = Tensor::zeros([b, n_r + 1], (patches.kind(), patches.device()));
    // `scatter_reduce.two` (tch names it internal_): amax, keeping the zeros of bins without hits.
    out.internal_scatter_reduce(1, &idx, &src, "amax", true).narrow(1, 0, n_r)
}

/// The reference's soft prior: counts smoothed by a peak-normalized Gaussian (σ = 3 bins, 25 taps), 1 − e^(−x).
fn soft_prior(patches: &Tensor, n_r: i64, res: f64) -> Tensor {
    let b = patches.size()[0];
    let idx = bin_index(patches, n_r, res);
    let ones = Tensor::ones_like(&idx).to_kind(Kind::Float);
    let hist =
        Tensor::zeros([b, n_r + 1], (Kind::Float, patches.device())).scatter_add(1, &idx, &ones).narrow(1, 0, n_r);
    let taps: Vec<f32> = (-12..=12).map(|k: i32| (-0.5 * (k as f32 / 3.0).powi(2)).exp()).collect();
    let kernel = Tensor::from_slice(&taps).to_device(patches.device()).view([1, 1, 25]);
    let smoothed = hist.unsqueeze(1).conv1d(&kernel, None::<Tensor>, [1], [12], [1], 1).squeeze_dim(1);
    1.0 - (-smoothed).exp()
}

/// The paper's co-visibility loss, eq. (1)–(3), for predicted intensities `pred = σ(logits)` `[B,N]`, filtered
/// radar targets `[B,N]` and lidar occupancy `[B,N]`:
/// C = {l = 1 ∧ r > τ}; R = C widened by ±`window` bins; B = {k ∉ R, l = 0, r < τ}; N ⊂ B with |N| = 10|C|
/// sampled at random; MSE over M = R ∪ N with targets r on R and 0 on N. With no co-visible bin at all the mask
/// is empty and the loss is 0 (no gradient), rather than NaN.
pub fn covisibility_loss(
    pred: &Tensor,
    target: &Tensor,
    occupancy: &Tensor,
    tau: f64,
    window: i64,
    negatives: f64,
) -> Tensor {
    covisibility(pred, target, occupancy, tau, window, negatives, Background::Paper)
}

/// Which bins outside the co-visible region R a co-visibility loss supervises ([`covisibility_loss_with`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Background {
    /// The paper's B = {k ∉ R, l = 0, r < τ}: negatives sampled from bins neither sensor sees.
    Paper,
    /// B = {k ∉ R, r < τ}: negatives may also fall on bins the lidar sees and the radar does not. The paper's B
    /// leaves the prediction on those bins unsupervised, so a model may predict returns wherever there is lidar
    /// geometry (open terrain, in the simulated farm worlds) and the cost then prefers poses that see less of it.
    /// Not the paper's; `--loss covis-lidar`.
    WithLidar,
    /// The paper's negatives plus every bin the lidar sees, M = R ∪ {l = 1} ∪ N, target 0 off R: the model is
    /// trained towards the mean filtered return over all the geometry it is shown, not only near co-visible peaks
    /// (on open terrain the filtered return is sparse speckle, and the paper's loss leaves the prediction between
    /// the peaks free). Not the paper's; `--loss covis-occupied`.
    AllLidar,
}

/// [`covisibility_loss`] with another choice of the supervised background.
pub fn covisibility_loss_with(
    background: Background,
    pred: &Tensor,
    target: &Tensor,
    occupancy: &Tensor,
    tau: f64,
    window: i64,
    negatives: f64,
) -> Tensor {
    covisibility(pred, target, occupancy, tau, window, negatives, background)
}

fn covisibility(
    pred: &Tensor,
    target: &Tensor,
    occupancy: &Tensor,
    tau: f64,
    window: i64,
    negatives: f64,
    kind: Background,
) -> Tensor {
    let c = occupancy.gt(0.5).logical_and(&target.gt(tau)).to_kind(Kind::Float);
    let r = c.unsqueeze(1).max_pool1d([2 * window + 1], [1], [window], [1], false).squeeze_dim(1).gt(0.5);
    let background = if kind == Background::WithLidar {
        r.logical_not().logical_and(&target.lt(tau))
    } else {
        r.logical_not().logical_and(&occupancy.le(0.5)).logical_and(&target.lt(tau))
    };
    // Sample |N| = ratio·|C| background bins per batch: keep each with probability ratio·|C| / |B|.
    let n_c = c.sum(Kind::Float);
    let n_b = background.to_kind(Kind::Float).sum(Kind::Float).clamp_min(1.0);
    let p_keep = (n_c * negatives / n_b).clamp_max(1.0);
    let sampled = background.logical_and(&Tensor::rand_like(pred).lt_tensor(&p_keep));
    let mut mask = r.logical_or(&sampled);
    if kind == Background::AllLidar {
        mask = mask.logical_or(&occupancy.gt(0.5));
    }
    let mask = mask.to_kind(Kind::Float);
    let y = target * r.to_kind(Kind::Float);
    let err = (pred - y).square() * &mask;
    err.sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

/// Plain MSE over all bins (the `--loss mse` ablation).
pub fn mse_loss(pred: &Tensor, target: &Tensor) -> Tensor {
    (pred - target).square().mean(Kind::Float)
}

/// Everything a model file's JSON sidecar records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelSidecar {
    pub format: String,
    pub config: ModelConfig,
    /// Filtered radar waveforms are divided by this before training and inference.
    pub normalization_scale: f64,
    pub patch: crate::patch::PatchConfig,
    pub filter: crate::radar::FilterConfig,
    pub loss: String,
    /// The weight of the plain MSE added to it (`drlisa train --mse-weight`; older sidecars and the paper's: 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub mse_weight: f64,
    pub training_sequences: Vec<String>,
    pub epochs: usize,
    pub best_epoch: usize,
    pub final_train_loss: f64,
    pub best_val_loss: f64,
    pub parameters: i64,
}

pub const SIDECAR_FORMAT: &str = "drlisa-forward-model-1";

/// The sidecar path of a weights file: `model.safetensors` → `model.json`.
pub fn sidecar_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// A loaded model with its sidecar.
pub struct LoadedModel {
    pub vs: nn::VarStore,
    pub model: ForwardModel,
    pub sidecar: ModelSidecar,
}

/// Number of trainable parameters.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

/// Saves weights (safetensors) and the sidecar.
pub fn save(vs: &nn::VarStore, weights: &Path, sidecar: &ModelSidecar) -> Result<(), ModelError> {
    if weights.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        return Err(ModelError::File {
            path: weights.into(),
            problem: "model weights must be a .safetensors file".into(),
        });
    }
    if let Some(d) = weights.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).map_err(|e| ModelError::File { path: d.into(), problem: e.to_string() })?;
    }
    vs.save(weights).map_err(|e| ModelError::File { path: weights.into(), problem: format!("cannot write: {e}") })?;
    let side = sidecar_path(weights);
    std::fs::write(&side, serde_json::to_string_pretty(sidecar).expect("plain data"))
        .map_err(|e| ModelError::File { path: side, problem: e.to_string() })
}

/// Loads a model file, checking the sidecar and every variable's shape against the architecture it describes.
pub fn load(weights: &Path, device: tch::Device) -> Result<LoadedModel, ModelError> {
    let err = |path: &Path, problem: String| ModelError::File { path: path.into(), problem };
    if !weights.exists() {
        return Err(err(weights, "missing (model weights)".into()));
    }
    let side = sidecar_path(weights);
    let text =
        std::fs::read_to_string(&side).map_err(|e| err(&side, format!("cannot read the model's JSON sidecar: {e}")))?;
    let sidecar: ModelSidecar =
        serde_json::from_str(&text).map_err(|e| err(&side, format!("not a drlisa model sidecar: {e}")))?;
    if sidecar.format != SIDECAR_FORMAT {
        return Err(err(&side, format!("format {:?}, expected {SIDECAR_FORMAT:?}", sidecar.format)));
    }
    if !(sidecar.normalization_scale.is_finite() && sidecar.normalization_scale > 0.0) {
        return Err(err(&side, format!("normalization scale {} is not positive", sidecar.normalization_scale)));
    }
    let beam = &sidecar.config.beam;
    if let Some(problem) = beam.problem() {
        return Err(err(&side, format!("the beam pattern: {problem}")));
    }
    if sidecar.config.skip == SkipBranch::Pattern && (beam.pixel_deg - sidecar.patch.resolution_deg).abs() > 1e-9 {
        return Err(err(
            &side,
            format!("the beam pattern's pixel is {}°, the patches' {}°", beam.pixel_deg, sidecar.patch.resolution_deg),
        ));
    }
    if sidecar.config.skip == SkipBranch::Pattern
        && (beam.centre_elevation_deg - sidecar.patch.elevation_deg).abs() > 1e-9
    {
        return Err(err(
            &side,
            format!(
                "the beam pattern's centre row is at {}°, the patches' at {}°",
                beam.centre_elevation_deg, sidecar.patch.elevation_deg
            ),
        ));
    }
    sidecar.patch.validate().map_err(|e| err(&side, format!("patch geometry: {e}")))?;
    let mut vs = nn::VarStore::new(device);
    let model = ForwardModel::new(&vs.root(), sidecar.config.clone())?;
    // Compare names and shapes before loading, so a mismatch says what differs.
    let file = tch::Tensor::read_safetensors(weights)
        .map_err(|e| err(weights, format!("not a readable safetensors file: {e}")))?;
    let expected = vs.variables();
    let found: std::collections::HashMap<String, Vec<i64>> = file.iter().map(|(n, t)| (n.clone(), t.size())).collect();
    // Every difference, in name order, so the message is complete and the same on every run.
    let mut names: Vec<&String> = expected.keys().collect();
    names.sort();
    let mut wrong_shape = Vec::new();
    let mut missing = Vec::new();
    for name in names {
        match found.get(name) {
            None => missing.push(name.clone()),
            Some(shape) if *shape != expected[name].size() => {
                wrong_shape.push(format!("{name} has shape {shape:?}, needs {:?}", expected[name].size()))
            }
            _ => {}
        }
    }
    let mut extra: Vec<&String> = found.keys().filter(|k| !expected.contains_key(*k)).collect();
    extra.sort();
    if !(wrong_shape.is_empty() && missing.is_empty() && extra.is_empty()) {
        let mut parts = Vec::new();
        if !wrong_shape.is_empty() {
            parts.push(format!("{} variables of the wrong shape (first: {})", wrong_shape.len(), wrong_shape[0]));
        }
        if !missing.is_empty() {
            parts.push(format!("{} missing (first: {})", missing.len(), missing[0]));
        }
        if !extra.is_empty() {
            parts.push(format!("{} unexpected (first: {})", extra.len(), extra[0]));
        }
        return Err(err(
            weights,
            format!(
                "weights do not match the {} architecture the sidecar describes: {}",
                sidecar.config.preset,
                parts.join("; ")
            ),
        ));
    }
    vs.load(weights).map_err(|e| err(weights, format!("cannot load: {e}")))?;
    vs.freeze();
    Ok(LoadedModel { vs, model, sidecar })
}

/// Predicted intensities `[n, N_r]` for a stack of patches, in batches, without gradients.
pub fn predict(
    model: &ForwardModel,
    patches: &crate::patch::PatchStack,
    device: tch::Device,
    batch: usize,
) -> Vec<f32> {
    predict_between(model, patches, device, batch, || {})
}

/// [`predict`], calling `between` before every batch but the first (where the viewer's background localization
/// waits while the frame on screen needs the cores).
pub fn predict_between(
    model: &ForwardModel,
    patches: &crate::patch::PatchStack,
    device: tch::Device,
    batch: usize,
    mut between: impl FnMut(),
) -> Vec<f32> {
    let _guard = tch::no_grad_guard();
    let s = patches.size as i64;
    let n = patches.len();
    let mut out = Vec::with_capacity(n * model.config.n_r as usize);
    for (k, start) in (0..n).step_by(batch.max(1)).enumerate() {
        if k > 0 {
            between();
        }
        let m = batch.min(n - start);
        let slice = &patches.ranges[start * (s * s) as usize..(start + m) * (s * s) as usize];
        let x = Tensor::from_slice(slice).view([m as i64, 1, s, s]).to_device(device);
        let y = model.forward_inference(&x).sigmoid().to_device(tch::Device::Cpu);
        out.extend(Vec::<f32>::try_from(y.flatten(0, 1)).expect("float tensor"));
    }
    out
}

/// The name of the default model, `assets/models/<name>.safetensors`: the `fast` preset with the beam-pattern
/// skip branch ([`SkipBranch::Pattern`]), at the end of a lineage of fine-tunes from the paper's binary-skip
/// model (docs/models.md; `scripts/train-shipped-model.sh` reproduces it).
pub const SHIPPED_MODEL: &str = "fast-pattern";

/// The name of the shipped out-of-plane model (`localize --out-of-plane-model`): trained on the unfiltered
/// waveform on lowered 0.2° patches, for z, roll and pitch (docs/models.md).
pub const OUT_OF_PLANE_MODEL: &str = "fast-unfiltered-low-heave";

/// The shipped model, written from the binary into the cache (so an installed binary needs no assets folder).
pub fn shipped_model() -> Result<PathBuf, String> {
    let dir = crate::runtime::cache_dir().join("models");
    let weights = dir.join(format!("{SHIPPED_MODEL}.safetensors"));
    let bytes: &[u8] = include_bytes!("../../assets/models/fast-pattern.safetensors");
    let sidecar: &[u8] = include_bytes!("../../assets/models/fast-pattern.json");
    let same = std::fs::read(&weights).map(|b| b == bytes).unwrap_or(false)
        && std::fs::read(crate::model::sidecar_path(&weights)).map(|b| b == sidecar).unwrap_or(false);
    if !same {
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        std::fs::write(&weights, bytes).map_err(|e| format!("{}: {e}", weights.display()))?;
        std::fs::write(crate::model::sidecar_path(&weights), sidecar).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    Ok(weights)
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
