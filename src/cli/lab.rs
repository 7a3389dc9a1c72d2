//! `drlisa lab`: research diagnostics of forward models and cost surfaces, beside the commands a user runs.

use super::{Bar, parse_frames};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum LabCommand {
    /// Check forward models' cost basins: is J_radar lowest at ground truth along each DoF?
    Basin(BasinArgs),
    /// Tabulate `lab basin --json` reports of several drives: each model's counts per drive, all its frames
    /// pooled, and on how many drives it has most frames on each DoF.
    BasinSummary(BasinSummaryArgs),
    /// Score forward models' waveforms on a sequence's frames at ground truth against two baselines, with the
    /// mean predicted and measured level per range band.
    Quality(QualityArgs),
}

pub fn run(command: &LabCommand) -> Result<()> {
    match command {
        LabCommand::Basin(args) => basin(args),
        LabCommand::BasinSummary(args) => basin_summary(args),
        LabCommand::Quality(args) => quality(args),
    }
}

/// Forward models to check on a sequence with ground truth against its teach map (`basin`, `quality`).
#[derive(Args, Debug)]
struct ModelCheckArgs {
    /// Sequence with ground truth (a repeat drive not used for training).
    #[arg(long)]
    seq: PathBuf,
    /// Teach map of the sequence's route.
    #[arg(long)]
    map: PathBuf,
    /// Forward models to compare on the same frames [default: the shipped model].
    #[arg(long, num_args = 1..)]
    model: Vec<PathBuf>,
}

impl ModelCheckArgs {
    fn sequence(&self) -> Result<drlisa::Sequence> {
        drlisa::Sequence::open(&self.seq).with_context(|| format!("opening sequence {}", self.seq.display()))
    }

    /// The models asked for, or the shipped one.
    fn models(&self) -> Result<Vec<PathBuf>> {
        if self.model.is_empty() {
            return Ok(vec![drlisa::model::shipped_model().map_err(|e| anyhow::anyhow!(e))?]);
        }
        Ok(self.model.clone())
    }
}

#[derive(Args, Debug)]
pub struct BasinArgs {
    #[command(flatten)]
    check: ModelCheckArgs,
    /// Radar frames as A..B or A..B:STEP (half-open).
    #[arg(long, default_value = "1..41:4")]
    frames: String,
    /// Also sweep this model (prepared as it was trained, e.g. unfiltered) and add the two-stage localizer's row
    /// (`localize --planar-warp --out-of-plane-model`): the first model's minima in x, y, yaw, this one's in z,
    /// roll, pitch.
    #[arg(long, value_name = "MODEL.safetensors")]
    out_of_plane_model: Option<PathBuf>,
    /// Also report each model's minima of the scale-free cost 1 − ⟨m̃, m⟩ / (‖m̃‖‖m‖) on the same sweeps (a
    /// diagnostic: whether the prediction's shape has its best fit at the truth whatever its overall level).
    #[arg(long)]
    correlation: bool,
    /// Use every n-th azimuth in the cost.
    #[arg(long, default_value_t = 4)]
    azimuth_stride: usize,
    /// Samples per sweep (odd): ±1 m in x, y, ±0.5 m in z, ±2° in rotation.
    #[arg(long, default_value_t = 21)]
    steps: usize,
    /// Also write the reports as JSON to this file: every frame's minima, its sweeps' J_radar curves (`costs`)
    /// and, for models, how far the prediction moves from the truth's at each sample (`sensitivity`).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also sweep with the simulator as the forward model (simulated sequences only): the scan re-rendered at
    /// each swept pose, the mean of N speckle draws. What the scan itself says about each DoF, the bound for any
    /// model.
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "8")]
    oracle: Option<usize>,
    /// The bins the oracle's cost sums over: all, only those within ±4 of a range of the ground-truth lidar
    /// patch (what a model fed with the map's patches can know about), or only the others.
    #[arg(long, value_enum, default_value_t = OracleBinsArg::All, requires = "oracle")]
    oracle_bins: OracleBinsArg,
    /// The oracle with the world's materials reduced to two (ground grass, everything else wood): a forward
    /// model that knows the geometry exactly and not the reflectivity.
    #[arg(long, requires = "oracle")]
    oracle_two_materials: bool,
    /// The oracle's radar in the lidar map instead of the simulated world: each frame's submap, ground grass
    /// and everything else wood, no traffic. A forward model made of nothing but the map and the radar's physics.
    #[arg(long, requires = "oracle", conflicts_with = "oracle_two_materials")]
    oracle_on_map: bool,
    /// Each oracle draw renders the beam with fresh sub-rays as well as fresh speckle: the prediction is the
    /// beam's integral, not the recorded scan's own sub-ray sample (DRAWS times slower).
    #[arg(long, requires = "oracle")]
    oracle_resample_beam: bool,
    /// Subtract the noise of the draws' mean (each bin's sample variance over N) from the oracle's cost, which
    /// otherwise prefers poses whose prediction is quieter (dimmer): the cost of the draws' expectation,
    /// estimated without bias. Needs N ≥ 2.
    #[arg(long, requires = "oracle")]
    oracle_unbiased: bool,
    /// The oracle's cost on waveforms without the Cen filter (cropped, normalized raw power, as `train
    /// --no-filter` prepares them), the recorded scan's too: what the ground clutter the filter zeroes says
    /// about each DoF. Its J_radar is not comparable with filtered models'.
    #[arg(long, requires = "oracle")]
    oracle_no_filter: bool,
    /// Also report each model's minima of each range band's part of J_radar (7–20, 20–40, 40–80, 80–120 m) on
    /// the same sweeps: which ranges put a DoF's minimum where.
    #[arg(long)]
    bands: bool,
    /// Sweep the oracle only, not the models (the first model still gives the scans' preprocessing).
    #[arg(long, requires = "oracle", conflicts_with = "correlation")]
    oracle_only: bool,
}

#[derive(Args, Debug)]
pub struct BasinSummaryArgs {
    /// Reports written by `drlisa lab basin --json`, one a drive (each labelled by its file name).
    #[arg(required = true, num_args = 1.., value_name = "REPORT.json")]
    reports: Vec<PathBuf>,
}

#[derive(Args, Debug)]
pub struct QualityArgs {
    #[command(flatten)]
    check: ModelCheckArgs,
    /// Score every N-th azimuth of every frame.
    #[arg(long, default_value_t = 4)]
    azimuth_stride: usize,
    /// Also write the reports as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum OracleBinsArg {
    All,
    Lidar,
    NoLidar,
}

fn basin(args: &BasinArgs) -> Result<()> {
    use drlisa::lab::basin::{BasinConfig, BasinReport, cost_basins};
    let (range, step) = match args.frames.split_once(':') {
        Some((r, s)) => (r, s.parse::<usize>().with_context(|| format!("--frames {}: bad step `{s}`", args.frames))?),
        None => (args.frames.as_str(), 1),
    };
    let range = parse_frames(range)?;
    let frames: Vec<usize> = range.step_by(step.max(1)).collect();
    if args.oracle_unbiased && args.oracle.is_some_and(|d| d < 2) {
        bail!("--oracle-unbiased estimates the noise of the draws' mean from the draws: give --oracle 2 or more");
    }
    let seq = args.check.sequence()?;
    // Before the models' sweeps: a sequence the simulator did not write fails now, not after them.
    let oracle = match args.oracle {
        Some(_) => {
            let o = drlisa::sim::oracle::Oracle::open(&args.check.seq)
                .with_context(|| format!("--oracle needs a simulated sequence ({})", args.check.seq.display()))?;
            Some(if args.oracle_two_materials { o.with_two_materials() } else { o })
        }
        None => None,
    };
    let mut maps = drlisa::localize::MapContext::open(&args.check.map)?;
    let mut models = args.check.models()?;
    if let Some(p) = &args.out_of_plane_model {
        if args.oracle_only {
            bail!("--out-of-plane-model combines two models' sweeps: it does not go with --oracle-only");
        }
        if !models.contains(p) {
            models.push(p.clone());
        }
    }
    let cfg = drlisa::localize::LocalizeConfig { azimuth_stride: args.azimuth_stride.max(1), ..Default::default() };
    let basin = BasinConfig { steps: args.steps.max(3) | 1, bands: args.bands, ..BasinConfig::default() };
    let mut reports = Vec::new();
    // Each model's own row among the reports (its correlation and band rows follow it).
    let mut model_rows = Vec::new();
    for path in models.iter().filter(|_| !args.oracle_only) {
        let loaded = drlisa::model::load(path, drlisa::runtime::device())?;
        let name = path.file_stem().map_or("model".into(), |s| s.to_string_lossy().to_string());
        let bar = Bar::new();
        let r = cost_basins(&seq, &mut maps, &loaded, &name, &frames, &cfg, &basin, &bar)?;
        bar.finish();
        let correlation = r.correlation().filter(|_| args.correlation);
        let bands = r.bands();
        model_rows.push((path.clone(), reports.len()));
        reports.push(r);
        reports.extend(correlation);
        reports.extend(bands);
    }
    if let Some(p) = &args.out_of_plane_model {
        // The first model's row (the planar stage's) and the out-of-plane model's.
        let row = |m: &PathBuf| model_rows.iter().find(|(q, _)| q == m).map(|&(_, i)| &reports[i]);
        if let Some(two) = row(&models[0]).zip(row(p)).and_then(|(a, b)| BasinReport::two_stage(a, b)) {
            reports.push(two);
        }
    }
    if let (Some(draws), Some(oracle)) = (args.oracle, &oracle) {
        // The first model's preprocessing (normalization, output bins); its network is not used.
        let loaded = drlisa::model::load(&models[0], drlisa::runtime::device())?;
        let bar = Bar::new();
        use drlisa::lab::basin::OracleBins;
        let oracle_bins = match args.oracle_bins {
            OracleBinsArg::All => OracleBins::All,
            OracleBinsArg::Lidar => OracleBins::Lidar,
            OracleBinsArg::NoLidar => OracleBins::NoLidar,
        };
        let basin = BasinConfig {
            oracle_draws: draws.max(1),
            oracle_bins,
            oracle_on_map: args.oracle_on_map,
            oracle_resample_beam: args.oracle_resample_beam,
            oracle_unbiased: args.oracle_unbiased,
            oracle_no_filter: args.oracle_no_filter,
            ..basin
        };
        let r = drlisa::lab::basin::oracle_basins(&seq, oracle, Some(&mut maps), &loaded, &frames, &cfg, &basin, &bar)?;
        bar.finish();
        reports.push(r);
    }
    print!("{}", BasinReport::table(&reports));
    print!("{}", BasinReport::depth_table(&reports));
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&reports)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn basin_summary(args: &BasinSummaryArgs) -> Result<()> {
    use drlisa::lab::basin::{read_reports, summary};
    let mut files = Vec::new();
    for path in &args.reports {
        let label = path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().to_string());
        files.push((label, read_reports(path)?));
    }
    print!("{}", summary(&files).map_err(|e| anyhow::anyhow!(e))?);
    Ok(())
}

fn quality(args: &QualityArgs) -> Result<()> {
    let seq = args.check.sequence()?;
    let maps = drlisa::localize::MapContext::open(&args.check.map)?;
    let models = args.check.models()?;
    let mut reports = Vec::new();
    for path in &models {
        let loaded = drlisa::model::load(path, drlisa::runtime::device())?;
        let bar = Bar::new();
        let stride = args.azimuth_stride.max(1);
        let r = drlisa::lab::quality::evaluate(&loaded, &seq, &maps.map, &maps.dir, stride, &bar)?;
        bar.finish();
        println!("{}\n{r}", path.display());
        reports.push((path.display().to_string(), r));
    }
    if let Some(path) = &args.json {
        let json: Vec<_> = reports.iter().map(|(m, r)| serde_json::json!({ "model": m, "report": r })).collect();
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
