//! The `drlisa` command line (SPEC §9). The command set and flags are a stable contract: scripts depend on it.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "drlisa",
    version,
    about = "Dr-LiSA: direct radar-lidar scan alignment for SE(3) localization",
    long_about = "Dr-LiSA localizes 2-D spinning-radar scans in full SE(3) against 3-D lidar submap meshes, by \
                  predicting each azimuth's radar waveform from a ray-traced lidar range patch and minimizing the \
                  photometric error with implicit filtering.\n\nWith no command, drlisa opens the viewer on the \
                  built-in demo data. Data is read and written in the Boreas dataset layout."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Open the interactive debugging viewer.
    View(ViewArgs),
    /// Generate a procedural world and Boreas-layout teach/repeat sequences.
    Simulate(SimulateArgs),
    /// Build teach submaps (OBJ meshes + map.json) from a sequence's lidar scans.
    Map(MapArgs),
    /// Train the lidar-to-radar forward model.
    Train(TrainArgs),
    /// Localize every radar frame of a repeat sequence against a teach map.
    Localize(LocalizeArgs),
    /// Print the localization error table (as pyboreas eval_local computes it).
    Eval(EvalArgs),
    /// Benchmark a frame's localization: timings, ratios against baselines measured in the same run.
    Bench(BenchArgs),
    /// Check forward models' cost basins: is J_radar lowest at ground truth along each DoF?
    Basin(BasinArgs),
    /// Tabulate `basin --json` reports of several drives: each model's counts per drive, all its frames pooled,
    /// and on how many drives it has most frames on each DoF.
    BasinSummary(BasinSummaryArgs),
    /// Score forward models' waveforms on a sequence's frames at ground truth against two baselines, with the
    /// mean predicted and measured level per range band.
    Quality(QualityArgs),
    /// Summarize a sequence: frames per sensor, time span, distance travelled, radar width and resolution.
    Info(InfoArgs),
    /// Export a figure from core data, headless.
    Export(ExportArgs),
    /// Generate the built-in demo data on first use (cached) and summarize it.
    Demo,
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
struct BasinArgs {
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
struct BasinSummaryArgs {
    /// Reports written by `drlisa basin --json`, one a drive (each labelled by its file name).
    #[arg(required = true, num_args = 1.., value_name = "REPORT.json")]
    reports: Vec<PathBuf>,
}

#[derive(Args, Debug)]
struct QualityArgs {
    #[command(flatten)]
    check: ModelCheckArgs,
    /// Score every N-th azimuth of every frame.
    #[arg(long, default_value_t = 4)]
    azimuth_stride: usize,
    /// Also write the reports as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct ViewArgs {
    /// Boreas dataset root (or one sequence folder) to open [default: the built-in demo data].
    #[arg(long)]
    data: Option<PathBuf>,
    /// Submap folder (with map.json) [default: the demo map].
    #[arg(long)]
    map: Option<PathBuf>,
    /// Forward-model file (.safetensors with its .json sidecar) [default: the shipped model].
    #[arg(long)]
    model: Option<PathBuf>,
    /// The planar warp's z, roll, pitch model, as `localize --out-of-plane-model`: re-localization and the
    /// background localization use it while the planar warp (parameter panel) has a z, roll, pitch budget.
    #[arg(long, value_name = "MODEL.safetensors")]
    out_of_plane_model: Option<PathBuf>,
    /// Radar frame to show first.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Open the window, load the frame with every panel filled, save a PNG of the window to this file and exit.
    #[arg(long, value_name = "FILE.png")]
    screenshot: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Route {
    Suburbs,
    Industrial,
    Regional,
    Farm,
}

#[derive(Args, Debug)]
struct SimulateArgs {
    /// World type to generate.
    #[arg(long, value_enum)]
    route: Route,
    /// Seed of the world, trajectories and sensor noise (the output is a deterministic function of it).
    #[arg(long)]
    seed: u64,
    /// Radar frames per sequence.
    #[arg(long, default_value_t = 40)]
    frames: usize,
    /// Follow this Boreas applanix pose CSV (e.g. a real drive's applanix/radar_poses.csv): the road is laid
    /// along its path and driven with its speed profile; the world around it is generated for --route.
    #[arg(long, value_name = "POSES.csv")]
    trajectory: Option<PathBuf>,
    /// Seconds into the --trajectory recording where the simulated drive starts.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0, requires = "trajectory")]
    trajectory_start: f64,
    /// Output root; writes sim-<route>-s<seed>-{teach,repeat1,...,world}/ under it.
    #[arg(long)]
    out: PathBuf,
    /// Repeat sequences to generate.
    #[arg(long, default_value_t = 1)]
    repeats: usize,
    /// Range bins per radar azimuth (0.04381 m each; Boreas-RT rows have up to 6848).
    #[arg(long, default_value_t = 3000)]
    radar_bins: usize,
    /// Lidar firings per revolution (128 beams each).
    #[arg(long, default_value_t = 1024)]
    lidar_columns: usize,
    /// Lidar scans per second.
    #[arg(long, default_value_t = 10.0)]
    lidar_hz: f64,
    /// Also write lidar scans for the repeat sequences (teach always has them).
    #[arg(long)]
    repeat_lidar: bool,
    /// Farm: leave out the pole line and fence lines (the farm worlds of the generator before session 8).
    #[arg(long)]
    no_roadside: bool,
    /// Moving vehicles in each repeat drive (seen by the radar, never in the map; their own random stream, so the
    /// world and the drive do not change with it).
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().traffic)]
    traffic: usize,
    /// Suspension roll and pitch amplitude, degrees (the vehicle's attitude beside the terrain's; more gives
    /// training drives more out-of-plane variety).
    #[arg(long, default_value_t = drlisa::sim::DriveConfig::default().suspension_deg)]
    suspension_deg: f64,
    /// Suspension heave amplitude, m.
    #[arg(long, default_value_t = drlisa::sim::DriveConfig::default().heave_m)]
    heave_m: f64,
    /// How the radar integrates its beam: one jittered sub-ray per beam cell (every dataset before session 25),
    /// or a deterministic elevation grid whose cells spread their power over the range between their edges'
    /// hits (continuous ground clutter; speckle the only noise).
    #[arg(long, value_enum, default_value_t = BeamQuadrature::Jittered)]
    beam_quadrature: BeamQuadrature,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum BeamQuadrature {
    /// 9 × 22 jittered sub-rays an azimuth, each deposited at its hit's range.
    Jittered,
    /// Per jittered azimuth column, a 0.25° elevation grid refined at edges, cells spread over range.
    RangeSpread,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PoseSource {
    /// Ground-truth applanix poses.
    Gt,
    /// Odometry poses.
    Odometry,
}

#[derive(Args, Debug)]
struct MapArgs {
    /// Teach sequence folder.
    #[arg(long)]
    seq: PathBuf,
    /// Output map folder (map.json + <id>.obj).
    #[arg(long)]
    out: PathBuf,
    /// Poses to place the lidar scans with.
    #[arg(long, value_enum, default_value_t = PoseSource::Gt)]
    poses: PoseSource,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Preset {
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
struct TrainArgs {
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
    #[arg(long, value_enum, default_value_t = Preset::Fast)]
    preset: Preset,
    /// Training epochs (the paper uses 50).
    #[arg(long, default_value_t = 50)]
    epochs: usize,
    /// Training loss.
    #[arg(long, value_enum, default_value_t = Loss::Covis)]
    loss: Loss,
    /// Ablation: drop the geometry skip branch.
    #[arg(long)]
    no_skip: bool,
    /// Ablation: train on unfiltered radar waveforms.
    #[arg(long)]
    no_filter: bool,
    /// Skip branch variant: the paper's binary occupancy, the reference code's Gaussian prior, the binary
    /// occupancy of the beam's columns only, or the beam's two-way gain of each bin's hits.
    #[arg(long, value_enum, default_value_t = SkipKind::Binary)]
    skip: SkipKind,
    /// One-way half-power beamwidths in azimuth and elevation, degrees, of `--skip pattern` (Gaussian beams).
    #[arg(long, value_name = "AZ,EL", value_delimiter = ',', default_values_t = [1.8, 3.0])]
    beam_deg: Vec<f64>,
    /// One-way elevation sidelobe floor of `--skip pattern`, dB (negative, e.g. -15): the near ground a fan
    /// beam sees through its sidelobes keeps a gain [default: the Gaussian main lobe only].
    #[arg(long, value_name = "DB", allow_negative_numbers = true)]
    beam_sidelobe_db: Option<f64>,
    /// `--skip pattern` weighs elevation by its two-way gain in decibels over this range (1 on the axis, 0 at
    /// DB down) instead of linear power, as the waveform is log-compressed; azimuth stays linear [default:
    /// linear].
    #[arg(long, value_name = "DB")]
    beam_elevation_db_range: Option<f64>,
    /// Feed the pattern of `--beam-sidelobe-db` / `--beam-elevation-db-range` as a skip channel of its own
    /// beside the plain main-lobe pattern (a model without it starts one with it, the new weights zero).
    #[arg(long)]
    beam_near_ground_channel: bool,
    /// Use every n-th azimuth of each scan (1 = all 400).
    #[arg(long, default_value_t = 1)]
    azimuth_stride: usize,
    /// Batch size.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Random seed (weights, shuffling, negative sampling).
    #[arg(long, default_value_t = 0)]
    seed: i64,
    /// Continue an interrupted run from OUT.last.safetensors and OUT.log.json.
    #[arg(long)]
    resume: bool,
    /// Start from this model's weights (fine-tuning; same preset, skip branch and geometry) instead of a random
    /// initialization.
    #[arg(long, value_name = "MODEL.safetensors", conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Training targets: the recorded scans, or (simulated sequences) the simulator's mean prepared waveform over
    /// DRAWS fresh speckle receptions of each scan (default 8), a noise-free target.
    #[arg(long, value_name = "measured|oracle[:DRAWS]", default_value = "measured")]
    targets: drlisa::model::train::TargetSource,
    /// With oracle targets: COPIES more examples per frame (default 1) at poses moved uniformly within ±HALF_M on
    /// x, y, z and ±HALF_DEG on roll, pitch, yaw, the oracle's waveform rendered at each.
    #[arg(long, value_name = "HALF_M,HALF_DEG[,COPIES]")]
    augment: Option<drlisa::model::train::Augment>,
    /// A pose-ranking term beside the waveform loss (not the paper's): patches also at the truth moved by ±δ on z,
    /// roll and pitch (|δ| in [HALF/4, HALF], default 0.3 m and 1°), and every step AZIMUTHS (default 16) of one
    /// frame's azimuths must cost less at the truth than at its moves, weighted by WEIGHT.
    #[arg(long, value_name = "WEIGHT[,HALF_M,HALF_DEG[,AZIMUTHS]]")]
    pose_contrast: Option<drlisa::model::train::PoseContrast>,
    /// A pose-change term beside the waveform loss (not the paper's; needs --targets oracle): the same moves as
    /// --pose-contrast, the oracle's beam integral without speckle (DRAWS renders of fresh sub-rays) at the truth and at each, and
    /// every step the change of AZIMUTHS (default 16) of one frame's predictions from the truth to each move must
    /// fit the oracle's change, weighted by WEIGHT.
    #[arg(long, value_name = "WEIGHT[,HALF_M,HALF_DEG[,AZIMUTHS]]", conflicts_with = "pose_contrast")]
    pose_change: Option<drlisa::model::train::PoseContrast>,
    /// Add this weight times a plain MSE over every bin to a co-visibility loss (not the paper's): the mask
    /// leaves the model's mean level free where the radar returns and the lidar sees nothing, or nothing is seen.
    #[arg(long, default_value_t = 0.0)]
    mse_weight: f64,
    /// Angular pixel spacing of the 61 × 61 patches, degrees (0.1: ±3°, the paper's; 0.2: ±6°).
    #[arg(long, default_value_t = 0.1)]
    patch_deg: f64,
    /// Elevation of the patches' centre row, degrees; negative looks down, towards the ground nearer the radar
    /// (e.g. −4 with --patch-deg 0.2: rows from +2° to −10°). Within half the field of view. Default 0 (the paper's).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    patch_elevation: f64,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum OracleBinsArg {
    All,
    Lidar,
    NoLidar,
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

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Method {
    /// Direct radar-lidar alignment (this paper).
    Drlisa,
    /// RLT&R-style baseline: CFAR points + ICP in SE(2).
    Rltr,
}

#[derive(Args, Debug)]
struct LocalizeArgs {
    /// Teach map folder.
    #[arg(long)]
    map: PathBuf,
    /// Repeat sequence folder.
    #[arg(long)]
    seq: PathBuf,
    /// Forward-model file (.safetensors with its .json sidecar) [default: the shipped model]; the rltr method does
    /// not use one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output folder: <sequence>.txt (pyboreas localization file), <sequence>.frames.csv (per-frame record),
    /// <sequence>.summary.json (configuration and totals).
    #[arg(long)]
    out: PathBuf,
    /// Radar frames to localize, as A..B (half-open) [default: all].
    #[arg(long, value_name = "A..B")]
    frames: Option<String>,
    /// Localization method.
    #[arg(long, value_enum, default_value_t = Method::Drlisa)]
    method: Method,
    /// IMFIL evaluation budget per frame (the reference's 60).
    #[arg(long, default_value_t = 60)]
    budget: usize,
    /// Use every n-th azimuth in the cost (1 = all of them, the paper).
    #[arg(long, default_value_t = 1)]
    azimuth_stride: usize,
    /// Run IMFIL's coarse scales first on every STRIDE-th azimuth, up to scale LAST_SCALE (default 3) with at
    /// most BUDGET evaluations (default 40, out of --budget), then the finer scales on --azimuth-stride's.
    #[arg(long, value_name = "STRIDE[:LAST_SCALE[:BUDGET]]")]
    coarse: Option<drlisa::localize::CoarseStage>,
    /// Predict every --azimuth-stride azimuth once at the prior and solve x, y, yaw on that prediction warped
    /// (milliseconds an evaluation), then z, roll, pitch on the model at every STRIDE-th azimuth (default 8) with
    /// at most BUDGET evaluations (default 12; 0 keeps the prior's, e.g. with --terrain-prior); ROUNDS > 1
    /// (default 1) re-predicts at the estimate and repeats.
    #[arg(long, value_name = "STRIDE[:BUDGET[:ROUNDS]]", conflicts_with = "coarse")]
    planar_warp: Option<drlisa::localize::PlanarWarpStage>,
    /// With --planar-warp: solve z, roll, pitch with this forward model, on the scan prepared as it was trained
    /// (e.g. assets/models/fast-unfiltered-low-heave.safetensors, trained with --no-filter: on open terrain the
    /// filter zeroes the ground clutter that tells z, roll and pitch); x, y, yaw and the gating stay --model's.
    #[arg(long, value_name = "MODEL.safetensors")]
    out_of_plane_model: Option<PathBuf>,
    /// Fuse the teach map's ground under the odometry prior into its z, roll and pitch, with σ SIGMA_Z_M
    /// (default 0.02 m) and SIGMA_TILT_DEG (default 0.2°). An extension of the paper, whose SE(2)-odometry prior
    /// carries them over from the last estimate.
    #[arg(long, value_name = "SIGMA_Z_M[:SIGMA_TILT_DEG]", num_args = 0..=1, default_missing_value = "0.02:0.2")]
    terrain_prior: Option<drlisa::localize::terrain::TerrainPrior>,
    /// Grow each frame's prior σ from the last estimate's (σ² of the estimate plus the odometry's σ², capped at half
    /// the box) instead of the fixed --sigma-m/--sigma-deg. An extension of the paper.
    #[arg(long)]
    propagate_prior: bool,
    /// Patches by tracing every pixel's ray on its own (the plain reference) instead of rasterizing them.
    #[arg(long)]
    ray_by_ray: bool,
    /// Prior weight λ (tracking).
    #[arg(long, default_value_t = 2.5)]
    lambda: f64,
    /// Prior σ of x, y, z in metres, comma-separated.
    #[arg(long, value_name = "X,Y,Z", default_value = "0.5,0.2,0.2")]
    sigma_m: String,
    /// Prior σ of roll, pitch, yaw in degrees, comma-separated.
    #[arg(long, value_name = "R,P,Y", default_value = "1,1,0.05")]
    sigma_deg: String,
    /// Turn pose gating (jump and coverage checks, recovery mode) off.
    #[arg(long)]
    no_gating: bool,
    /// Initial radar pose T_world_radar as 12 numbers (3×4 row-major, map world frame) instead of ground truth.
    #[arg(long, value_name = "12 NUMBERS", allow_hyphen_values = true)]
    init_pose: Option<String>,
    /// Read every setting from this JSON file (a serialized LocalizeConfig, as in <sequence>.summary.json's
    /// "config"; missing fields take their defaults) instead of the flags above; --method still applies.
    #[arg(long, value_name = "FILE.json")]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Folder with result files (<sequence>.txt).
    #[arg(long)]
    pred: PathBuf,
    /// Dataset root holding the repeat sequences with ground truth.
    #[arg(long)]
    gt: PathBuf,
    /// Teach (reference) sequence name under --gt.
    #[arg(long = "ref")]
    reference: String,
}

#[derive(Args, Debug)]
struct BenchArgs {
    /// Also write the measurements as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Skip the localization section (the faithful and fast configurations; most of the run time).
    #[arg(long)]
    no_localization: bool,
    /// Localize in this many simulated worlds (suburbs seed 7, then industrial 8, regional 9, farm 10, suburbs
    /// 11, …): ≈ 5 min each here, most of it the faithful configuration; the RMSE comparison pools their frames.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=32))]
    worlds: u64,
    /// Forward model the localization section runs with (default: the shipped model).
    #[arg(long, value_name = "MODEL.safetensors", conflicts_with = "no_localization")]
    model: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct InfoArgs {
    /// Sequence folder (Boreas layout).
    #[arg(long)]
    seq: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Figure {
    /// The radar scan in polar and Cartesian form, side by side.
    Polar,
    /// Measured | predicted | difference at ground truth (needs --map), colour range from the scan.
    Scans,
    Patch,
    /// 1-D cost slices at ground truth (needs --map); 2-D slices x–y, yaw–x, pitch–z with --pairs.
    Cost,
    Trajectory,
    /// Per-frame errors of the estimates in --pred against ground truth (needs --map).
    Errors,
    /// Height, roll and pitch of the estimates in --pred and of ground truth (Fig. 7; needs --map).
    Tracking,
    Waveform,
    /// Bird's-eye view of the lidar scan nearest the radar frame.
    Lidar,
    /// The radar scan raw, range/Doppler-corrected and filtered, stacked (0–120 m).
    Filtered,
}

#[derive(Args, Debug)]
struct ExportArgs {
    /// Sequence folder.
    #[arg(long)]
    seq: PathBuf,
    /// Radar frame index.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Which figure.
    #[arg(long, value_enum)]
    figure: Figure,
    /// Output file; the extension picks PNG or SVG.
    #[arg(long, value_name = "FILE.png|.svg")]
    out: PathBuf,
    /// Teach map (patch, waveform, cost; trajectory with --pred).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Forward model for patch, waveform and cost [default: the shipped model].
    #[arg(long)]
    model: Option<PathBuf>,
    /// Azimuth index for patch and waveform.
    #[arg(long, default_value_t = 100)]
    azimuth: usize,
    /// Use every n-th azimuth in the cost slices.
    #[arg(long, default_value_t = 4)]
    azimuth_stride: usize,
    /// Localization output folder whose <sequence>.txt adds the estimates to the trajectory figure.
    #[arg(long)]
    pred: Option<PathBuf>,
    /// Figure size in pixels, WxH.
    #[arg(long, default_value = "1600x600")]
    size: String,
    /// 2-D cost slices to add to the cost figure, as DoF pairs (x, y, z, roll, pitch, yaw), e.g. x-y,yaw-x,pitch-z.
    #[arg(long, value_delimiter = ',')]
    pairs: Vec<String>,
}

fn main() {
    use clap::{CommandFactory, FromArgMatches};
    // The long version says which compute device libtorch sees (and proves the binary finds libtorch).
    let matches = Cli::command().long_version(drlisa::runtime::describe()).get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    if let Err(e) = run(cli) {
        eprintln!("error: {}", error_chain(&e));
        std::process::exit(1);
    }
}

/// The error and its causes, each cause once: the library's errors already end with their source's text
/// (`path: No such file…`), which `{:#}` would repeat.
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        None => {
            view(&ViewArgs { data: None, map: None, model: None, out_of_plane_model: None, frame: 0, screenshot: None })
        }
        Some(Command::View(args)) => view(&args),
        Some(Command::Simulate(args)) => simulate(&args),
        Some(Command::Map(args)) => map(&args),
        Some(Command::Train(args)) => train(&args),
        Some(Command::Localize(args)) => localize(&args),
        Some(Command::Eval(args)) => {
            let report = drlisa::eval::evaluate(&args.pred, &args.gt, &args.reference)?;
            println!("{report}");
            Ok(())
        }
        Some(Command::Bench(args)) => bench(&args),
        Some(Command::Basin(args)) => basin(&args),
        Some(Command::BasinSummary(args)) => basin_summary(&args),
        Some(Command::Quality(args)) => quality(&args),
        Some(Command::Export(args)) => export(&args),
        Some(Command::Info(args)) => info(&args),
        Some(Command::Demo) => demo(),
    }
}

/// An indicatif bar behind the core's progress trait. Where stderr is not a terminal (a log file, CI), indicatif
/// draws nothing, so the bar writes plain lines instead: the first stage, a stage that ends, a new stage (its
/// numbers aside) 5 s or more after the last line, and every 30 s, so that a long run's log shows where it is.
struct Bar {
    bar: indicatif::ProgressBar,
    /// With stderr not a terminal: when the last line was written and the stage it named, numbers stripped.
    log: Option<std::sync::Mutex<(std::time::Instant, String)>>,
}

impl Bar {
    fn new() -> Bar {
        let bar = indicatif::ProgressBar::new(1);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg:28} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
                .expect("valid template")
                .progress_chars("=> "),
        );
        let log = (!std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .then(|| std::sync::Mutex::new((std::time::Instant::now(), String::new())));
        Bar { bar, log }
    }

    /// A bar that writes no plain lines (for a command that logs its own steps).
    fn without_log() -> Bar {
        Bar { log: None, ..Bar::new() }
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl drlisa::progress::Progress for Bar {
    fn update(&self, stage: &str, done: u64, total: u64) {
        self.bar.set_length(total);
        self.bar.set_position(done);
        self.bar.set_message(stage.to_string());
        if let Some(log) = &self.log {
            let Ok(mut last) = log.lock() else { return };
            let key: String = stage.chars().filter(|c| !c.is_ascii_digit() && *c != '.').collect();
            let since = last.0.elapsed().as_secs();
            // Stages that alternate every step (patches, targets, patches, …) would write a line each.
            let new_stage = key != last.1 && (since >= 5 || last.1.is_empty());
            if new_stage || done == total || since >= 30 {
                let elapsed = self.bar.elapsed().as_secs();
                eprintln!("{stage} ({done}/{total}, {}:{:02})", elapsed / 60, elapsed % 60);
                *last = (std::time::Instant::now(), key);
            }
        }
    }
}

fn simulate(args: &SimulateArgs) -> Result<()> {
    use drlisa::sim::{Route as R, SimConfig};
    let mut cfg = SimConfig {
        route: match args.route {
            Route::Suburbs => R::Suburbs,
            Route::Industrial => R::Industrial,
            Route::Regional => R::Regional,
            Route::Farm => R::Farm,
        },
        seed: args.seed,
        frames: args.frames,
        repeats: args.repeats,
        repeat_lidar: args.repeat_lidar,
        ..SimConfig::default()
    };
    cfg.radar.bins = args.radar_bins;
    cfg.lidar.columns = args.lidar_columns;
    cfg.lidar.rate_hz = args.lidar_hz;
    cfg.world.rural_roadside = !args.no_roadside;
    cfg.traffic = args.traffic;
    for (flag, v, most) in [("--suspension-deg", args.suspension_deg, 10.0), ("--heave-m", args.heave_m, 1.0)] {
        if !(v.is_finite() && (0.0..=most).contains(&v)) {
            bail!("{flag} {v}: needs a value from 0 to {most}");
        }
    }
    cfg.drive.suspension_deg = args.suspension_deg;
    cfg.drive.heave_m = args.heave_m;
    cfg.radar.beam_quadrature = match args.beam_quadrature {
        BeamQuadrature::Jittered => drlisa::sim::radar::BeamQuadrature::Jittered,
        BeamQuadrature::RangeSpread => drlisa::sim::radar::BeamQuadrature::RangeSpread,
    };
    cfg.trajectory = args
        .trajectory
        .clone()
        .map(|path| drlisa::sim::recorded::TrajectorySource { path, start_s: args.trajectory_start });
    let bar = Bar::new();
    let start = std::time::Instant::now();
    let out = drlisa::sim::simulate(&cfg, &args.out, &bar)?;
    bar.finish();
    println!("world   {}", out.world_dir.display());
    println!("teach   {}", out.teach.display());
    for r in &out.repeats {
        println!("repeat  {}", r.display());
    }
    if let (Some(src), Some(m)) = (&cfg.trajectory, out.recorded_distance_m) {
        println!("followed {m:.1} m of {} from {:.1} s into it", src.path.display(), src.start_s);
    }
    println!("simulated {} radar frames per sequence in {:.1} s", cfg.frames, start.elapsed().as_secs_f64());
    Ok(())
}

fn export(args: &ExportArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq)?;
    let ext = args.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("png" | "svg")) {
        bail!("{}: the extension must be .png or .svg", args.out.display());
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let (w, h) = args
        .size
        .split_once('x')
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .filter(|(a, b)| (64..=8192).contains(a) && (64..=8192).contains(b))
        .with_context(|| format!("--size {:?}: expected WxH between 64 and 8192", args.size))?;
    let frame = seq.radar.get(args.frame).with_context(|| {
        format!("{}: no radar frame {} (the sequence has {})", seq.root.display(), args.frame, seq.radar.len())
    })?;
    let img: image::DynamicImage = match args.figure {
        Figure::Polar => {
            let scan = drlisa::dataset::RadarPng::read(&frame.path)?;
            let res = drlisa::dataset::radar_png::resolution_for_stamp(frame.timestamp_us);
            drlisa::figures::radar_polar_and_cartesian(&scan, res, seq.calib.misc.radar_offset, 80.0).into()
        }
        Figure::Lidar => {
            let nearest = seq
                .lidar
                .iter()
                .min_by_key(|l| (l.timestamp_us - frame.timestamp_us).abs())
                .with_context(|| format!("{}: the sequence has no lidar scans", seq.root.display()))?;
            let scan = drlisa::dataset::LidarScan::read(&nearest.path)?;
            drlisa::figures::lidar_bev(&scan, 80.0, 800).into()
        }
        Figure::Filtered => {
            use drlisa::radar::{FilterConfig, PolarScan, correct_ranges, preprocess};
            let png = drlisa::dataset::RadarPng::read(&frame.path)?;
            let res = drlisa::dataset::radar_png::resolution_for_stamp(frame.timestamp_us);
            let scan = PolarScan::from_png(&png, res);
            // Doppler from the sequence's radar odometry when it has one.
            let odo_path = seq.root.join(drlisa::dataset::odometry::RELATIVE_PATH);
            let velocity = if odo_path.exists() {
                let odo = drlisa::dataset::Odometry::read(&odo_path)?;
                odo.find(frame.timestamp_us).map(|r| glam::DVec3::new(r.vx, r.vy, 0.0))
            } else {
                None
            };
            let v = |_: usize| velocity.unwrap_or_default();
            let misc = seq.calib.misc;
            let corrected = correct_ranges(
                &scan,
                misc.radar_offset,
                misc.radar_doppler_beta,
                velocity.map(|_| &v as &(dyn Fn(usize) -> glam::DVec3 + Sync)),
            );
            let cfg = FilterConfig::default();
            let filtered = preprocess(&corrected, &cfg);
            let n = cfg.output_bins.min(scan.bins);
            let crop = |s: &PolarScan| -> Vec<f32> { (0..s.azimuths()).flat_map(|i| s.row(i)[..n].to_vec()).collect() };
            let fmax = filtered.iter().cloned().fold(0.0f32, f32::max).max(1e-6);
            let f: Vec<f32> = (0..scan.azimuths())
                .flat_map(|i| filtered[i * cfg.output_bins..i * cfg.output_bins + n].to_vec())
                .collect();
            drlisa::figures::preprocessing_stages(
                &drlisa::figures::polar_f32(&crop(&scan), n, 1.0),
                &drlisa::figures::polar_f32(&crop(&corrected), n, 1.0),
                &drlisa::figures::polar_f32(&f, n, fmax),
                1600,
                400,
            )
            .into()
        }
        Figure::Patch | Figure::Waveform | Figure::Cost | Figure::Scans => {
            return export_model_figure(args, &seq, w, h);
        }
        Figure::Trajectory => return export_trajectory(args, &seq, w, h),
        Figure::Errors | Figure::Tracking => return export_estimates(args, &seq, w, h),
    };
    drlisa::figures::save_raster(&img.to_rgb8(), &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Patch, waveform and cost figures: the frame predicted at its ground-truth pose against the map.
fn export_model_figure(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::localize::{LocalizeConfig, MapContext, Tracker, inspect, slices};
    let map_dir = args.map.as_ref().context("--map is required for patch, waveform and cost figures")?;
    let mut maps = MapContext::open(map_dir)?;
    let model_path = match &args.model {
        Some(p) => p.clone(),
        None => drlisa::model::shipped_model().map_err(|e| anyhow::anyhow!(e))?,
    };
    let loaded = drlisa::model::load(&model_path, drlisa::runtime::device())?;
    let cfg = LocalizeConfig { azimuth_stride: args.azimuth_stride.max(1), ..LocalizeConfig::default() };
    let tracker = Tracker::new(seq, Some(&loaded), cfg)?;
    let (vertex, _) = tracker.prior(&maps, args.frame, drlisa::localize::InitialPose::GroundTruth)?;
    let gt = tracker
        .ground_truth(&maps, args.frame, vertex)
        .with_context(|| format!("{}: frame {} has no ground-truth pose", seq.root.display(), args.frame))?;
    let fi = inspect::inspect_frame(&tracker, &mut maps, &loaded, args.frame, vertex, &gt, &cfg, 1)?;
    let a = args.azimuth.min(fi.azimuths() - 1);
    let io = |e: std::io::Error| anyhow::anyhow!("writing {}: {e}", args.out.display());
    match args.figure {
        Figure::Patch => {
            let scale = (w.min(h) / fi.patches.size as u32).max(1);
            let img = drlisa::figures::range_patch(fi.patches.patch(a), fi.patches.size, 120.0, scale);
            drlisa::figures::save_raster(&img, &args.out).map_err(io)?;
        }
        Figure::Waveform => {
            drlisa::figures::save_plot(&drlisa::figures::panels::waveform_plot(&fi, a), &args.out, w, h).map_err(io)?
        }
        Figure::Scans => {
            let vmax = drlisa::figures::panels::auto_range(&fi);
            let img = drlisa::figures::panels::scan_triptych(&fi, vmax, a, w, h);
            drlisa::figures::save_raster(&img, &args.out).map_err(io)?;
        }
        _ => {
            let axis = |n: &str| slices::AXIS_NAMES.iter().position(|a| *a == n);
            let pairs = args
                .pairs
                .iter()
                .map(|p| {
                    p.split_once('-')
                        .and_then(|(a, b)| Some((axis(a)?, axis(b)?)))
                        .with_context(|| format!("--pairs: `{p}` is not two of x, y, z, roll, pitch, yaw"))
                })
                .collect::<Result<Vec<_>>>()?;
            let (_, scan) = tracker.measured_scan(args.frame)?;
            let tracer = maps.tracer(vertex)?;
            let cost = drlisa::localize::ScanCost::new(tracer, &loaded, &scan, gt, &cfg);
            let bar = Bar::new();
            let s = slices::slices_1d(&cost, &[0.0; 6], &[0, 1, 2, 3, 4, 5], &slices::default_half_widths(), 11, &bar)?;
            let mut plots: Vec<_> = s.iter().map(|x| drlisa::figures::panels::cost_plot(x, None, Some(0.0))).collect();
            for &(a, b) in &pairs {
                let s2 = slices::slice_2d(&cost, &[0.0; 6], (a, b), &slices::default_half_widths(), 9, &bar)?;
                plots.push(drlisa::figures::panels::slice_2d_plot(&s2, None, Some((0.0, 0.0))));
            }
            bar.finish();
            drlisa::figures::save_plot_grid(&plots, 3, &args.out, w, h).map_err(io)?;
            for x in &s {
                let (k, unit) = if x.axis >= 3 { (180.0 / std::f64::consts::PI, "°") } else { (1.0, " m") };
                let half = x.offsets.last().unwrap_or(&0.0) * k;
                println!(
                    "{:>5}: minimum at {:+.3}{unit} of ±{half:.3}{unit}",
                    slices::AXIS_NAMES[x.axis],
                    x.argmin() * k
                );
            }
        }
    }
    println!("wrote {} (frame {}, azimuth {a}, at ground truth)", args.out.display(), args.frame);
    Ok(())
}

/// Ground truth, odometry and (with --pred and --map) the estimates of a localized run.
fn export_trajectory(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::se3;
    let xy = |t: &glam::DMat4| {
        let p = se3::translation(t);
        (p.x, p.y)
    };
    let gt: Vec<(f64, f64)> =
        seq.radar_poses.as_ref().map(|p| p.rows.iter().map(|r| xy(&r.pose())).collect()).unwrap_or_default();
    let odo = drlisa::localize::tracker::read_odometry(seq).ok();
    let anchor =
        seq.radar_poses.as_ref().and_then(|p| p.rows.first()).map(|r| r.pose()).unwrap_or(glam::DMat4::IDENTITY);
    let odometry: Vec<(f64, f64)> = odo
        .map(|o| {
            let base = o.rows.first().map(|r| se3::inverse(&r.pose())).unwrap_or(glam::DMat4::IDENTITY);
            o.rows.iter().map(|r| xy(&(anchor * base * r.pose()))).collect()
        })
        .unwrap_or_default();
    let mut estimate = Vec::new();
    if let Some(pred) = &args.pred {
        let map_dir = args.map.as_ref().context("--pred needs --map to place the estimates")?;
        let map = drlisa::map::SubmapMap::read(map_dir)?;
        let results = drlisa::dataset::LocalizationResults::read(&pred.join(format!("{}.txt", seq.name)))?;
        for r in &results.rows {
            let v = map.vertices.iter().find(|v| v.lidar_us == r.ref_lidar_us).with_context(|| {
                format!("{}: reference {} µs is not a vertex of the map", pred.display(), r.ref_lidar_us)
            })?;
            estimate.push(xy(&(v.pose() * r.t_s1_s2)));
        }
    }
    if gt.is_empty() && odometry.is_empty() && estimate.is_empty() {
        bail!("{}: no ground truth, odometry or estimates to draw", seq.root.display());
    }
    let plot = drlisa::figures::panels::trajectory_plot(&gt, &odometry, &estimate);
    drlisa::figures::save_plot(&plot, &args.out, w, h).with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Errors and Fig.-7 tracking of the estimates in `--pred` against the sequence's ground truth.
fn export_estimates(args: &ExportArgs, seq: &drlisa::Sequence, w: u32, h: u32) -> Result<()> {
    use drlisa::figures::panels::{self, TrackingRow};
    use drlisa::se3;
    let pred = args.pred.as_ref().context("--pred (a localization output folder) is required for this figure")?;
    let map_dir = args.map.as_ref().context("--map is required to place the estimates")?;
    let map = drlisa::map::SubmapMap::read(map_dir)?;
    let results = drlisa::dataset::LocalizationResults::read(&pred.join(format!("{}.txt", seq.name)))?;
    let t_rl = seq.calib.t_radar_lidar;
    let frame_of: std::collections::HashMap<i64, usize> =
        seq.radar.iter().enumerate().map(|(k, f)| (f.timestamp_us, k)).collect();
    let (mut errors, mut rows) = (Vec::new(), Vec::new());
    for r in &results.rows {
        let v = map.vertices.iter().find(|v| v.lidar_us == r.ref_lidar_us).with_context(|| {
            format!("{}: reference {} µs is not a vertex of the map", pred.display(), r.ref_lidar_us)
        })?;
        let k = *frame_of
            .get(&r.radar_us)
            .with_context(|| format!("{}: {} µs is not a radar frame of {}", pred.display(), r.radar_us, seq.name))?;
        let t_wr = v.pose() * r.t_s1_s2;
        let gt = seq.gt_pose(drlisa::dataset::Sensor::Radar, r.radar_us);
        if let Some(gt) = gt {
            // As the per-frame CSV: log(T̂_rv · T_rv,gt⁻¹), translation m, rotation °.
            let xi = se3::se3_log(&(se3::inverse(&t_wr) * gt));
            errors.push((k, std::array::from_fn(|j| if j >= 3 { xi[j].to_degrees() } else { xi[j] })));
        }
        rows.push(TrackingRow {
            frame: k,
            estimate: se3::z_roll_pitch(&(t_wr * t_rl)),
            prior: None,
            truth: gt.map(|g| se3::z_roll_pitch(&(g * t_rl))),
        });
    }
    let plots: Vec<_> = match args.figure {
        Figure::Errors => vec![panels::error_plot(&errors, false), panels::error_plot(&errors, true)],
        _ => (0..3).map(|j| panels::tracking_plot(&rows, j)).collect(),
    };
    drlisa::figures::save_plot_grid(&plots, 1, &args.out, w, h)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn map(args: &MapArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq)?;
    let source = match args.poses {
        PoseSource::Gt => drlisa::map::PoseSource::Gt,
        PoseSource::Odometry => drlisa::map::PoseSource::Odometry,
    };
    let bar = Bar::new();
    let start = std::time::Instant::now();
    let map = drlisa::map::build_map(&seq, source, &drlisa::map::MapConfig::default(), &args.out, &bar)?;
    bar.finish();
    let triangles: usize = (0..map.vertices.len())
        .map(|k| map.load_mesh(&args.out, k).map(|m| m.triangles.len()))
        .collect::<Result<Vec<_>, _>>()?
        .iter()
        .sum();
    println!(
        "{} submaps ({} triangles) from {} lidar scans in {:.1} s: {}",
        map.vertices.len(),
        triangles,
        seq.lidar.len(),
        start.elapsed().as_secs_f64(),
        args.out.join("map.json").display()
    );
    Ok(())
}

fn train(args: &TrainArgs) -> Result<()> {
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
            Preset::Paper => "paper".into(),
            Preset::Fast => "fast".into(),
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
        targets: args.targets,
        augment: args.augment,
        pose_contrast: args.pose_contrast,
        pose_change: args.pose_change,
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
    if let Some(t) = log.pose_temperature {
        println!("pose-ranking term: temperature {t:.3e} (the starting model's median |D|)");
    }
    if let Some(c) = log.pose_change_scale {
        println!("pose-change term: scale {c:.3e} (the oracle's mean squared change of an azimuth's waveform)");
    }
    if let Some(f) = log.pose_change_floor {
        println!("pose-change term: floor {f:.4} on the validation frames (the oracle's own noise in its change)");
    }
    if let Some(i) = &log.initial {
        println!(
            "starting model: val {:.6}  pose: val {:.4}, {:.1} % of validation moves cost more than the truth",
            i.val_loss,
            i.val_pose_loss,
            100.0 * i.val_pose_ranked
        );
    }
    for e in &log.epochs {
        let pose = match (e.val_pose_loss, e.val_pose_ranked) {
            (Some(l), Some(r)) => format!(
                "  pose: train {}  val {l:.4}, {:.1} % of validation moves cost more than the truth",
                e.train_pose_loss.map_or("-".into(), |t| format!("{t:.4}")),
                100.0 * r
            ),
            _ => String::new(),
        };
        println!("epoch {:3}: train {:.6}  val {:.6}  ({:.1} s){pose}", e.epoch, e.train_loss, e.val_loss, e.seconds);
    }
    println!("best weights: {} (sidecar {})", args.out.display(), drlisa::model::sidecar_path(&args.out).display());
    Ok(())
}

fn bench(args: &BenchArgs) -> Result<()> {
    let bar = Bar::new();
    let report =
        drlisa::bench::run(&bar, if args.no_localization { 0 } else { args.worlds as usize }, args.model.as_deref())
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    bar.finish();
    println!("{report}");
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn basin(args: &BasinArgs) -> Result<()> {
    use drlisa::localize::basin::{BasinConfig, BasinReport, cost_basins};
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
        use drlisa::localize::basin::OracleBins;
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
        let r = drlisa::localize::basin::oracle_basins(
            &seq,
            oracle,
            Some(&mut maps),
            &loaded,
            &frames,
            &cfg,
            &basin,
            &bar,
        )?;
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
    use drlisa::localize::basin::{read_reports, summary};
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
        let r = drlisa::model::quality::evaluate(&loaded, &seq, &maps.map, &maps.dir, stride, &bar)?;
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

fn demo() -> Result<()> {
    let dir = drlisa::sim::demo::demo_dir();
    let cached = dir.join("COMPLETE").exists();
    let bar = Bar::new();
    let start = std::time::Instant::now();
    let out = drlisa::sim::demo::ensure(&bar)?;
    bar.finish();
    if cached {
        println!("demo data (cached): {}", dir.display());
    } else {
        println!("generated the demo data in {:.1} s: {}", start.elapsed().as_secs_f64(), dir.display());
    }
    println!("size on disk: {:.1} MB\n", dir_size(&dir) as f64 / 1e6);
    for seq in std::iter::once(&out.teach).chain(&out.repeats) {
        println!("{}\n", drlisa::Sequence::open(seq)?.summary()?);
    }
    Ok(())
}

fn dir_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| {
            let p = e.path();
            if p.is_dir() { dir_size(&p) } else { e.metadata().map(|m| m.len()).unwrap_or(0) }
        })
        .sum()
}

fn info(args: &InfoArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq).with_context(|| format!("opening sequence {}", args.seq.display()))?;
    let summary = seq.summary()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!("{summary}");
    }
    Ok(())
}

fn parse_list<const N: usize>(text: &str, what: &str) -> Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().with_context(|| format!("{what}: {t:?} is not a number")))
        .collect::<Result<_>>()?;
    if v.len() != N || v.iter().any(|x| !x.is_finite()) {
        bail!("{what}: expected {N} finite numbers, got {text:?}");
    }
    Ok(std::array::from_fn(|i| v[i]))
}

fn parse_frames(text: &str) -> Result<std::ops::Range<usize>> {
    let (a, b) = text.split_once("..").with_context(|| format!("--frames {text:?}: expected A..B"))?;
    let a: usize = if a.is_empty() { 0 } else { a.parse().with_context(|| format!("--frames: bad start {a:?}"))? };
    let b: usize =
        if b.is_empty() { usize::MAX } else { b.parse().with_context(|| format!("--frames: bad end {b:?}"))? };
    if b <= a {
        bail!("--frames {text:?} is empty");
    }
    Ok(a..b)
}

fn localize(args: &LocalizeArgs) -> Result<()> {
    use drlisa::localize::{self, InitialPose, LocalizeConfig, MapContext};
    let mut cfg: LocalizeConfig = match &args.config {
        Some(p) => {
            serde_json::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("{}: not a localization configuration", p.display()))?
        }
        None => LocalizeConfig::default(),
    };
    cfg.method = match args.method {
        Method::Drlisa => localize::Method::Drlisa,
        Method::Rltr => localize::Method::Rltr,
    };
    if args.config.is_none() {
        cfg.imfil.budget = args.budget;
        cfg.azimuth_stride = args.azimuth_stride;
        cfg.coarse = args.coarse;
        cfg.planar_warp = args.planar_warp;
        cfg.terrain = args.terrain_prior;
        cfg.propagate_prior = args.propagate_prior;
        if args.ray_by_ray {
            cfg.patch_method = drlisa::patch::PatchMethod::RayByRay;
        }
        cfg.prior.lambda = args.lambda;
        cfg.prior.sigma_m = parse_list::<3>(&args.sigma_m, "--sigma-m")?;
        cfg.prior.sigma_deg = parse_list::<3>(&args.sigma_deg, "--sigma-deg")?;
        cfg.gating.enabled = !args.no_gating;
    }
    cfg.validate().map_err(|e| anyhow::anyhow!("invalid settings: {e}"))?;
    let init = match &args.init_pose {
        None => InitialPose::GroundTruth,
        Some(text) => {
            let v = parse_list::<12>(text, "--init-pose")?;
            let m = drlisa::se3::rows4([
                [v[0], v[1], v[2], v[3]],
                [v[4], v[5], v[6], v[7]],
                [v[8], v[9], v[10], v[11]],
                [0.0, 0.0, 0.0, 1.0],
            ]);
            if !drlisa::se3::is_rigid(&m, 1e-6) {
                bail!("--init-pose is not a rigid transform (rotation not orthonormal)");
            }
            InitialPose::Given(m)
        }
    };
    let frames = match &args.frames {
        Some(f) => parse_frames(f)?,
        None => 0..usize::MAX,
    };
    let seq = drlisa::Sequence::open(&args.seq).with_context(|| format!("opening sequence {}", args.seq.display()))?;
    let mut maps = MapContext::open(&args.map)?;
    let model_path = match (&args.model, cfg.method) {
        (Some(p), _) => Some(p.clone()),
        (None, localize::Method::Drlisa) => Some(drlisa::model::shipped_model().map_err(|e| anyhow::anyhow!(e))?),
        (None, localize::Method::Rltr) => None,
    };
    let loaded = match &model_path {
        Some(p) => Some(drlisa::model::load(p, drlisa::runtime::device())?),
        None => None,
    };
    let out_of_plane = match &args.out_of_plane_model {
        Some(p) => Some(drlisa::model::load(p, drlisa::runtime::device())?),
        None => None,
    };
    // The tracker checks the configuration before anything is written: a refused run leaves no files behind.
    let mut tracker = localize::Tracker::new(&seq, loaded.as_ref(), cfg)?;
    if let Some(m) = &out_of_plane {
        tracker = tracker.with_out_of_plane_model(m)?;
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let frames = frames.start.min(seq.radar.len())..frames.end.min(seq.radar.len());
    if frames.is_empty() {
        bail!("{}: no radar frames in the requested range (the sequence has {})", seq.root.display(), seq.radar.len());
    }
    // The per-frame CSV grows as frames finish, so an interrupted run keeps what it did.
    let csv = args.out.join(format!("{}.frames.csv", seq.name));
    let mut csv_file = std::fs::File::create(&csv).with_context(|| format!("writing {}", csv.display()))?;
    use std::io::Write as _;
    writeln!(csv_file, "{}", localize::tracker::FRAMES_CSV_HEADER)?;
    let bar = Bar::without_log();
    let quiet_bar = !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let start = std::time::Instant::now();
    let mut records = Vec::new();
    for (n, k) in frames.clone().enumerate() {
        drlisa::progress::Progress::update(&bar, &format!("frame {k}"), n as u64, frames.len() as u64);
        let r = tracker.step(&mut maps, k, init)?;
        csv_file.write_all(localize::tracker::frames_csv_row(&r).as_bytes())?;
        csv_file.flush()?;
        if quiet_bar {
            let err = r.error.map_or(String::new(), |e| {
                format!(", error x {:+.3} y {:+.3} z {:+.3} m, yaw {:+.3}°", e[0], e[1], e[2], e[5])
            });
            eprintln!("frame {k}: {} ({} evaluations, {:.1} s{err})", r.status.name(), r.evaluations, r.times.frame_s);
        }
        records.push(r);
    }
    bar.finish();
    let wall = start.elapsed().as_secs_f64();
    let results = localize::tracker::result_rows(&records, cfg.covariance);
    let txt = args.out.join(format!("{}.txt", seq.name));
    results.write(&txt)?;
    let mut summary = localize::tracker::Summary::new(&seq.name, &cfg, &records, wall);
    summary.model = model_path.as_ref().map(|p| p.display().to_string());
    summary.out_of_plane_model = args.out_of_plane_model.as_ref().map(|p| p.display().to_string());
    let json = args.out.join(format!("{}.summary.json", seq.name));
    std::fs::write(&json, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", json.display()))?;
    println!("{summary}");
    println!("wrote {}, {} and {}", txt.display(), csv.display(), json.display());
    Ok(())
}

fn view(args: &ViewArgs) -> Result<()> {
    let options = drlisa::viewer::ViewerOptions {
        sources: drlisa::viewer::Sources {
            data: args.data.clone(),
            map: args.map.clone(),
            model: args.model.clone(),
            out_of_plane_model: args.out_of_plane_model.clone(),
        },
        frame: args.frame,
        screenshot: args.screenshot.clone(),
        localize_all: true,
        settings: None,
    };
    drlisa::viewer::run(options).map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = &args.screenshot {
        println!("wrote {}", p.display());
    }
    Ok(())
}
