//! `drlisa train`: the lidar-to-radar forward model.

use super::Bar;
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ModelPreset {
    /// The paper's model (≈4.05 M parameters).
    Paper,
    /// A CPU-sized model (≈0.63 M parameters).
    Fast,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Loss {
    /// The paper's co-visibility loss.
    Covis,
    /// The co-visibility loss with negatives also on bins the lidar sees and the radar does not (not the paper's).
    CovisLidar,
    /// The co-visibility loss with every bin the lidar sees supervised (target 0 away from co-visible returns; not
    /// the paper's).
    CovisOccupied,
    /// Plain MSE over all bins (ablation).
    Mse,
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Training sequences (ground-truth poses needed).
    #[arg(long, num_args = 1.., required = true)]
    seq: Vec<PathBuf>,
    /// Maps built from those sequences, one per sequence.
    #[arg(long, num_args = 1.., required = true)]
    map: Vec<PathBuf>,
    /// Output weights (.safetensors; a .json sidecar is written beside it).
    #[arg(long)]
    out: PathBuf,
    /// Model size.
    #[arg(long, value_enum, default_value_t = ModelPreset::Fast, help_heading = "Model")]
    preset: ModelPreset,
    /// Training epochs (the paper uses 50).
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().epochs, help_heading = "Training")]
    epochs: usize,
    /// Training loss.
    #[arg(long, value_enum, default_value_t = Loss::Covis, help_heading = "Training")]
    loss: Loss,
    /// Ablation: drop the geometry skip branch.
    #[arg(long, help_heading = "Model")]
    no_skip: bool,
    /// Ablation: train on unfiltered radar waveforms.
    #[arg(long, help_heading = "Training")]
    no_filter: bool,
    /// Skip branch variant: the paper's binary occupancy, the reference code's Gaussian prior, the binary
    /// occupancy of the beam's columns only, or the beam's two-way gain of each bin's hits.
    #[arg(long, value_enum, default_value_t = SkipKind::Binary, help_heading = "Model")]
    skip: SkipKind,
    /// One-way half-power beamwidths in azimuth and elevation, degrees, of `--skip pattern` (Gaussian beams).
    #[arg(long, value_name = "AZ,EL", value_delimiter = ',', default_values_t = [drlisa::model::BeamPattern::default().azimuth_deg, drlisa::model::BeamPattern::default().elevation_deg], help_heading = "Model")]
    beam_deg: Vec<f64>,
    /// One-way elevation sidelobe floor of `--skip pattern`, dB (negative, e.g. -15): the near ground a fan
    /// beam sees through its sidelobes keeps a gain [default: the Gaussian main lobe only].
    #[arg(
        long,
        value_name = "DB",
        allow_negative_numbers = true,
        help_heading = "Experiments (measured, not adopted: docs/results.md)"
    )]
    beam_sidelobe_db: Option<f64>,
    /// `--skip pattern` weighs elevation by its two-way gain in decibels over this range (1 on the axis, 0 at
    /// DB down) instead of linear power, as the waveform is log-compressed; azimuth stays linear [default:
    /// linear].
    #[arg(long, value_name = "DB", help_heading = "Experiments (measured, not adopted: docs/results.md)")]
    beam_elevation_db_range: Option<f64>,
    /// Feed the pattern of `--beam-sidelobe-db` / `--beam-elevation-db-range` as a skip channel of its own
    /// beside the plain main-lobe pattern (a model without it starts one with it, the new weights zero).
    #[arg(long, help_heading = "Experiments (measured, not adopted: docs/results.md)")]
    beam_near_ground_channel: bool,
    /// Use every n-th azimuth of each scan (1 = all 400).
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().azimuth_stride, help_heading = "Training")]
    azimuth_stride: usize,
    /// Batch size.
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().batch, help_heading = "Training")]
    batch: usize,
    /// Random seed (weights, shuffling, negative sampling).
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().seed, help_heading = "Training")]
    seed: i64,
    /// Continue an interrupted run from OUT.last.safetensors and OUT.log.json.
    #[arg(long, help_heading = "Training")]
    resume: bool,
    /// Start from this model's weights (fine-tuning; same preset, skip branch and geometry) instead of a random
    /// initialization.
    #[arg(long, value_name = "MODEL.safetensors", conflicts_with = "resume", help_heading = "Training")]
    init: Option<PathBuf>,
    /// Add this weight times a plain MSE over every bin to a co-visibility loss (not the paper's): the mask
    /// leaves the model's mean level free where the radar returns and the lidar sees nothing, or nothing is seen.
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().mse_weight, help_heading = "Experiments (measured, not adopted: docs/results.md)")]
    mse_weight: f64,
    /// Angular pixel spacing of the 61 × 61 patches, degrees (0.1: ±3°, the paper's; 0.2: ±6°).
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().patch_deg, help_heading = "Model")]
    patch_deg: f64,
    /// Elevation of the patches' centre row, degrees; negative looks down, towards the ground nearer the radar
    /// (e.g. −4 with --patch-deg 0.2: rows from +2° to −10°). Within half the field of view. Default 0 (the paper's).
    #[arg(long, default_value_t = drlisa::model::train::TrainConfig::default().patch_elevation_deg, allow_hyphen_values = true, help_heading = "Model")]
    patch_elevation: f64,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SkipKind {
    Binary,
    Gaussian,
    /// Binary occupancy of the patch's centre third only (±1.0°: the radar's beam).
    Beam,
    /// The beam's two-way gain (Gaussian, 1.8° × 3° one-way half-power) of each bin's hits: follows a hit's
    /// elevation, so z, roll and pitch reach the skip branch.
    Pattern,
}

pub fn run(args: &TrainArgs) -> Result<()> {
    use drlisa::model::train::{LossKind, TrainConfig};
    if args.seq.len() != args.map.len() {
        bail!("--seq and --map must pair up: {} sequences, {} maps", args.seq.len(), args.map.len());
    }
    if args.beam_deg.len() != 2 || !args.beam_deg.iter().all(|w| w.is_finite() && *w > 0.0) {
        bail!("--beam-deg needs two positive widths in degrees, AZ,EL (e.g. 1.8,3), not {:?}", args.beam_deg);
    }
    let beam = drlisa::model::BeamPattern {
        azimuth_deg: args.beam_deg[0],
        elevation_deg: args.beam_deg[1],
        elevation_sidelobe_db: args.beam_sidelobe_db,
        elevation_db_range: args.beam_elevation_db_range,
        near_ground_channel: args.beam_near_ground_channel,
        ..Default::default()
    };
    if let Some(problem) = beam.problem() {
        bail!("--beam-sidelobe-db / --beam-elevation-db-range / --beam-near-ground-channel: {problem}");
    }
    if !(args.mse_weight.is_finite() && args.mse_weight >= 0.0) {
        bail!("--mse-weight {}: needs a weight of 0 or more", args.mse_weight);
    }
    if args.mse_weight > 0.0 && matches!(args.loss, Loss::Mse) {
        bail!("--mse-weight adds an MSE to a co-visibility loss; --loss mse is one already");
    }
    let cfg = TrainConfig {
        preset: match args.preset {
            ModelPreset::Paper => "paper".into(),
            ModelPreset::Fast => "fast".into(),
        },
        epochs: args.epochs,
        batch: args.batch,
        loss: match args.loss {
            Loss::Covis => LossKind::Covis,
            Loss::CovisLidar => LossKind::CovisLidar,
            Loss::CovisOccupied => LossKind::CovisOccupied,
            Loss::Mse => LossKind::Mse,
        },
        skip: match (args.no_skip, args.skip) {
            (true, _) => drlisa::model::SkipBranch::None,
            (false, SkipKind::Binary) => drlisa::model::SkipBranch::Binary,
            (false, SkipKind::Gaussian) => drlisa::model::SkipBranch::Gaussian,
            (false, SkipKind::Beam) => drlisa::model::SkipBranch::Beam,
            (false, SkipKind::Pattern) => drlisa::model::SkipBranch::Pattern,
        },
        beam,
        filter: !args.no_filter,
        seed: args.seed,
        azimuth_stride: args.azimuth_stride,
        resume: args.resume,
        init: args.init.clone(),
        mse_weight: args.mse_weight,
        patch_deg: args.patch_deg,
        patch_elevation_deg: args.patch_elevation,
        ..TrainConfig::default()
    };
    let pairs: Vec<_> = args.seq.iter().cloned().zip(args.map.iter().cloned()).collect();
    let bar = Bar::new();
    let log = drlisa::model::train::train(&pairs, &args.out, &cfg, &bar)?;
    bar.finish();
    println!(
        "{} parameters, {} training / {} validation examples, normalization scale {:.4}, on {}",
        log.parameters, log.train_examples, log.val_examples, log.normalization_scale, log.device
    );
    for e in &log.epochs {
        println!("epoch {:3}: train {:.6}  val {:.6}  ({:.1} s)", e.epoch, e.train_loss, e.val_loss, e.seconds);
    }
    println!("best weights: {} (sidecar {})", args.out.display(), drlisa::model::sidecar_path(&args.out).display());
    Ok(())
}
