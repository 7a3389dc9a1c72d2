//! `drlisa localize`: every radar frame of a repeat sequence against a teach map, or of every repeat of a data
//! root (`--data`, [`super::localize_data`]).
//!
//! The configuration is a preset (`--preset best|paper`), or a `--config` file laid over it, with the tuning
//! flags laid over that; `--print-config` prints the result as the JSON `--config` reads. A run resumes after
//! the last frame it finished ([`drlisa::localize::run`]).

use super::{Bar, parse_frames, parse_list};
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use drlisa::localize::run::{self, FileId, RunFiles, RunKey, RunWriter, Start};
use drlisa::localize::terrain::TerrainPrior;
use drlisa::localize::{
    self, CoarseStage, InitialPose, LocalizeConfig, MapContext, MotionCheck, PlanarWarpStage, Preset,
};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Method {
    /// Direct radar-lidar alignment (this paper).
    Drlisa,
    /// RLT&R-style baseline: CFAR points + ICP in SE(2).
    Rltr,
}

/// A stage of the configuration switched off (`off`), on with its defaults (`on`, or the flag alone), or on
/// with the given settings.
#[derive(Clone, Copy, Debug)]
enum Toggle<T> {
    Off,
    On(Option<T>),
}

impl<T: std::str::FromStr<Err = String>> std::str::FromStr for Toggle<T> {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "off" => Ok(Toggle::Off),
            "on" => Ok(Toggle::On(None)),
            _ => s.parse().map(|t| Toggle::On(Some(t))),
        }
    }
}

impl<T: Default> Toggle<T> {
    fn apply(self, slot: &mut Option<T>) {
        *slot = match self {
            Toggle::Off => None,
            Toggle::On(t) => Some(t.unwrap_or_default()),
        };
    }
}

#[derive(Args, Debug)]
pub struct LocalizeArgs {
    /// Teach map folder.
    #[arg(long, required_unless_present = "print_config")]
    pub(super) map: Option<PathBuf>,
    /// Repeat sequence folder.
    #[arg(long, required_unless_present_any = ["print_config", "data"], conflicts_with = "data")]
    seq: Option<PathBuf>,
    /// Output folder: per sequence <sequence>.txt (pyboreas localization file), <sequence>.frames.csv
    /// (per-frame record), <sequence>.records.jsonl (full records, what a restarted run resumes from) and
    /// <sequence>.summary.json (configuration and totals; written last).
    #[arg(long, required_unless_present = "print_config")]
    pub(super) out: Option<PathBuf>,
    /// Recompute a sequence whose results (finished or partial) are in --out, instead of skipping or resuming it.
    #[arg(long)]
    pub(super) force: bool,
    /// Forward-model file (.safetensors with its .json sidecar) [default: the shipped model]; the rltr method does
    /// not use one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Radar odometry for the prior between frames, in drlisa's odometry format (a <sequence>.csv of `drlisa
    /// odometry`, or a simulated sequence's synthetic_odometry.csv). Without it, the radar odometry is computed
    /// from the scans into OUT/odometry/ first, or reused from there when it was computed with the same settings.
    #[arg(long, value_name = "FILE.csv")]
    pub(super) odometry: Option<PathBuf>,
    #[command(flatten)]
    odometry_settings: super::odometry::OdometryArgs,
    /// Radar frames to localize, as A..B (half-open) [default: all].
    #[arg(long, value_name = "A..B")]
    pub(super) frames: Option<String>,
    /// Initial radar pose T_world_radar as 12 numbers (3×4 row-major, map world frame) instead of ground truth.
    #[arg(long, value_name = "12 NUMBERS", allow_hyphen_values = true)]
    init_pose: Option<String>,

    /// The configuration to start from: best (the most accurate measured; docs/results.md) or paper (the
    /// paper's 6-D solve on all 400 azimuths). The tuning flags' defaults are the configuration's: --print-config
    /// shows them.
    #[arg(long, value_name = "best|paper", default_value_t = Preset::default(), help_heading = "Configuration")]
    preset: Preset,
    /// A JSON configuration laid over the preset (the output of --print-config, or a <sequence>.summary.json's
    /// "config"; fields it leaves out keep the preset's, an unknown field is an error). The flags below are
    /// laid over the result.
    #[arg(long, value_name = "FILE.json", help_heading = "Configuration")]
    config: Option<PathBuf>,
    /// Print the effective configuration as the JSON --config reads, and exit.
    #[arg(long, help_heading = "Configuration")]
    print_config: bool,

    #[command(flatten, next_help_heading = "Tuning (laid over the configuration)")]
    tuning: TuningArgs,

    #[command(flatten, next_help_heading = "A whole data root")]
    pub(super) data: super::localize_data::DataArgs,
}

/// The flags laid over the preset and the --config file; each defaults to the configuration's value.
#[derive(Args, Debug)]
struct TuningArgs {
    /// Localization method [default: the configuration's].
    #[arg(long, value_enum)]
    method: Option<Method>,
    /// IMFIL evaluation budget per frame of the 6-D solve [default: the configuration's].
    #[arg(long, value_name = "N")]
    budget: Option<usize>,
    /// Use every n-th azimuth in the cost [default: the configuration's].
    #[arg(long, value_name = "N")]
    azimuth_stride: Option<usize>,
    /// Predict every --azimuth-stride azimuth once at the prior and solve x, y, yaw on that prediction warped
    /// (milliseconds an evaluation), then z, roll, pitch on the model at every STRIDE-th azimuth with at most
    /// BUDGET evaluations (0 keeps the prior's, e.g. with --terrain-prior); ROUNDS > 1 re-predicts at the
    /// estimate and repeats. `on` takes the stage's defaults, `off` the 6-D solve [default: the configuration's].
    #[arg(
        long,
        value_name = "STRIDE[:BUDGET[:ROUNDS]]|on|off",
        num_args = 0..=1,
        default_missing_value = "on"
    )]
    planar_warp: Option<Toggle<PlanarWarpStage>>,
    /// Run IMFIL's coarse scales first on every STRIDE-th azimuth, up to scale LAST_SCALE with at most BUDGET
    /// evaluations (out of --budget), then the finer scales on --azimuth-stride's; `on` takes the stage's defaults. An
    /// alternative to --planar-warp [default: the configuration's].
    #[arg(
        long,
        value_name = "STRIDE[:LAST_SCALE[:BUDGET]]|on|off",
        num_args = 0..=1,
        default_missing_value = "on"
    )]
    coarse: Option<Toggle<CoarseStage>>,
    /// With --planar-warp: solve z, roll, pitch with this forward model, on the scan prepared as it was trained
    /// (e.g. assets/models/fast-unfiltered-low-heave.safetensors, trained on the unfiltered waveform, where the
    /// ground clutter tells z, roll and pitch); x, y, yaw and the gating stay --model's.
    #[arg(long, value_name = "MODEL.safetensors")]
    out_of_plane_model: Option<PathBuf>,
    /// Fuse the teach map's ground under the odometry prior into its z, roll and pitch, with σ SIGMA_Z_M and
    /// SIGMA_TILT_DEG; `on` (or the flag alone) takes the terrain prior's defaults. An extension of the paper, whose
    /// SE(2)-odometry prior carries them over from the last estimate [default: the configuration's].
    #[arg(
        long,
        value_name = "SIGMA_Z_M[:SIGMA_TILT_DEG]|on|off",
        num_args = 0..=1,
        default_missing_value = "on"
    )]
    terrain_prior: Option<Toggle<TerrainPrior>>,
    /// Grow each frame's prior σ from the last estimate's (σ² of the estimate plus the odometry's σ², capped at
    /// half the box) instead of the fixed σ. An extension of the paper [default: the configuration's].
    #[arg(
        long,
        value_name = "BOOL",
        num_args = 0..=1,
        default_missing_value = "true"
    )]
    propagate_prior: Option<bool>,
    /// Where the odometry's step to a frame parts from the localizer's constant-velocity step by more than
    /// THRESHOLD_M, align from both and keep the lower cost; `on` (or the flag alone) takes the default
    /// threshold. An extension of the paper [default: the configuration's].
    #[arg(long, value_name = "THRESHOLD_M|on|off", num_args = 0..=1, default_missing_value = "on")]
    motion_check: Option<Toggle<MotionCheck>>,
    /// Motion-compensate each scan with its yaw rate changing through the sweep as the odometry's neighbouring
    /// frames say, instead of a constant velocity. An extension of the paper [default: the configuration's].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    yaw_acceleration: Option<bool>,
    /// Patches by tracing every pixel's ray on its own (the plain reference) instead of rasterizing them.
    #[arg(long)]
    ray_by_ray: bool,
    /// Prior weight λ in tracking [default: the configuration's].
    #[arg(long, value_name = "L")]
    lambda: Option<f64>,
    /// Prior σ of x, y, z in metres, comma-separated [default: the configuration's].
    #[arg(long, value_name = "X,Y,Z")]
    sigma_m: Option<String>,
    /// Prior σ of roll, pitch, yaw in degrees, comma-separated [default: the configuration's].
    #[arg(long, value_name = "R,P,Y")]
    sigma_deg: Option<String>,
    /// Turn pose gating (jump and coverage checks, recovery mode) off [default: the configuration's].
    #[arg(long)]
    no_gating: bool,
}

impl LocalizeArgs {
    /// The preset, the --config file over it, the flags over that; checked.
    fn config(&self) -> Result<LocalizeConfig> {
        let flags = &self.tuning;
        let mut cfg = LocalizeConfig::preset(self.preset);
        if let Some(p) = &self.config {
            cfg = cfg.overlay_file(p).map_err(anyhow::Error::msg)?;
        }
        if let Some(m) = flags.method {
            cfg.method = match m {
                Method::Drlisa => localize::Method::Drlisa,
                Method::Rltr => localize::Method::Rltr,
            };
        }
        if let Some(b) = flags.budget {
            cfg.imfil.budget = b;
        }
        if let Some(s) = flags.azimuth_stride {
            cfg.azimuth_stride = s;
        }
        if let Some(t) = flags.planar_warp {
            t.apply(&mut cfg.planar_warp);
            // The two staged solves are alternatives: asking for one drops the other (the preset's, say).
            if cfg.planar_warp.is_some() && flags.coarse.is_none() {
                cfg.coarse = None;
            }
        }
        if let Some(t) = flags.coarse {
            t.apply(&mut cfg.coarse);
            if cfg.coarse.is_some() && flags.planar_warp.is_none() {
                cfg.planar_warp = None;
            }
        }
        if let Some(t) = flags.terrain_prior {
            t.apply(&mut cfg.terrain);
        }
        if let Some(p) = flags.propagate_prior {
            cfg.propagate_prior = p;
        }
        if let Some(t) = flags.motion_check {
            t.apply(&mut cfg.motion_check);
        }
        if let Some(y) = flags.yaw_acceleration {
            cfg.yaw_acceleration = y;
        }
        if flags.ray_by_ray {
            cfg.patch_method = drlisa::patch::PatchMethod::RayByRay;
        }
        if let Some(l) = flags.lambda {
            cfg.prior.lambda = l;
        }
        if let Some(s) = &flags.sigma_m {
            cfg.prior.sigma_m = parse_list::<3>(s, "--sigma-m")?;
        }
        if let Some(s) = &flags.sigma_deg {
            cfg.prior.sigma_deg = parse_list::<3>(s, "--sigma-deg")?;
        }
        if flags.no_gating {
            cfg.gating.enabled = false;
        }
        cfg.validate().map_err(|e| anyhow::anyhow!("invalid settings: {e}"))?;
        Ok(cfg)
    }
}

/// The forward models of a run, loaded once for all its sequences.
pub(super) struct Models {
    path: Option<PathBuf>,
    loaded: Option<drlisa::model::LoadedModel>,
    out_of_plane: Option<drlisa::model::LoadedModel>,
    /// The files they were read from, for the run key.
    ids: Vec<FileId>,
    out_of_plane_ids: Vec<FileId>,
}

impl Models {
    pub(super) fn load(args: &LocalizeArgs, cfg: &LocalizeConfig) -> Result<Models> {
        let path = match (&args.model, cfg.method) {
            (Some(p), _) => Some(p.clone()),
            (None, localize::Method::Drlisa) => Some(drlisa::model::shipped_model().map_err(|e| anyhow::anyhow!(e))?),
            (None, localize::Method::Rltr) => None,
        };
        let ids_of = |p: &Path| -> Result<Vec<FileId>> {
            let sidecar = p.with_extension("json");
            let mut ids = vec![FileId::of(p)?];
            if sidecar.exists() {
                ids.push(FileId::of(&sidecar)?);
            }
            Ok(ids)
        };
        let device = drlisa::runtime::device();
        let oop = &args.tuning.out_of_plane_model;
        Ok(Models {
            loaded: path.as_ref().map(|p| drlisa::model::load(p, device)).transpose()?,
            out_of_plane: oop.as_ref().map(|p| drlisa::model::load(p, device)).transpose()?,
            ids: path.as_deref().map(ids_of).transpose()?.unwrap_or_default(),
            out_of_plane_ids: oop.as_deref().map(ids_of).transpose()?.unwrap_or_default(),
            path,
        })
    }
}

/// The first frame's pose, from --init-pose.
pub(super) fn initial_pose(args: &LocalizeArgs) -> Result<InitialPose> {
    let Some(text) = &args.init_pose else { return Ok(InitialPose::GroundTruth) };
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
    Ok(InitialPose::Given(m))
}

pub fn run(args: &LocalizeArgs) -> Result<()> {
    let cfg = args.config()?;
    if args.print_config {
        println!("{}", serde_json::to_string_pretty(&cfg)?);
        return Ok(());
    }
    if args.data.root.is_some() {
        return super::localize_data::run(args, &cfg);
    }
    let (Some(seq_dir), Some(out)) = (&args.seq, &args.out) else {
        bail!("--map, --seq and --out are required to localize");
    };
    let models = Models::load(args, &cfg)?;
    localize_one(args, &cfg, &models, seq_dir, out, false).map(|_| ())
}

/// What became of one sequence.
pub(super) enum Outcome {
    Done,
    /// Finished earlier with the same key.
    Skipped,
}

/// Localizes one sequence into `out`, resuming a partial run of the same key, skipping a finished one.
/// `quiet`: no bar (the caller shows one per sequence).
pub(super) fn localize_one(
    args: &LocalizeArgs,
    cfg: &LocalizeConfig,
    models: &Models,
    seq_dir: &Path,
    out: &Path,
    quiet: bool,
) -> Result<Outcome> {
    let Some(map_dir) = &args.map else { bail!("--map is required to localize") };
    let init = initial_pose(args)?;
    let frames = match &args.frames {
        Some(f) => parse_frames(f)?,
        None => 0..usize::MAX,
    };
    let seq = drlisa::Sequence::open(seq_dir).with_context(|| format!("opening sequence {}", seq_dir.display()))?;
    let mut maps = MapContext::open(map_dir)?;
    // The tracker checks the configuration before anything is written: a refused run leaves no files behind.
    let mut tracker = localize::Tracker::with_odometry(&seq, models.loaded.as_ref(), *cfg, Default::default())?;
    if let Some(m) = &models.out_of_plane {
        tracker = tracker.with_out_of_plane_model(m)?;
    }
    let frames = frames.start.min(seq.radar.len())..frames.end.min(seq.radar.len());
    if frames.is_empty() {
        bail!("{}: no radar frames in the requested range (the sequence has {})", seq.root.display(), seq.radar.len());
    }
    let odometry_csv = match &args.odometry {
        Some(path) => path.clone(),
        None => {
            let dir = out.join("odometry");
            eprintln!("radar odometry of {} (no --odometry given): {}", seq.name, dir.display());
            let settings = &args.odometry_settings;
            super::odometry::compute(&seq, &settings.config()?, settings.gyro, &dir, false)?.csv
        }
    };
    // Read back from the file the run's key names, computed just now or not: the values the key's hash covers
    // (the CSV round-trips them exactly).
    tracker.odometry = drlisa::dataset::Odometry::read(&odometry_csv)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let key = RunKey {
        sequence: seq.name.clone(),
        config: serde_json::to_value(cfg)?,
        model: models.ids.clone(),
        out_of_plane_model: models.out_of_plane_ids.clone(),
        odometry: FileId::of(&odometry_csv)?,
        frames: (frames.start, frames.end),
        init: match init {
            InitialPose::GroundTruth => "ground truth".into(),
            InitialPose::Given(_) => args.init_pose.clone().unwrap_or_default(),
        },
    };
    let files = RunFiles::new(out, &seq.name);
    let _lock = run::lock(&files)?;
    let resume = match run::open(&files, &key, args.force)? {
        Start::Finished => {
            eprintln!(
                "{}: {} ({}): skipped; --force recomputes it",
                seq.name,
                super::localize_data::SKIPPED,
                files.summary.display()
            );
            return Ok(Outcome::Skipped);
        }
        Start::From(resume) => resume,
    };
    if let (Some(last), Some(state)) = (resume.records.last(), &resume.tracker) {
        eprintln!("{}: resuming after frame {} ({} frames done)", seq.name, last.frame, resume.records.len());
        tracker.restore(state);
    }
    let mut writer = RunWriter::start(&files, key, &resume)?;
    let mut records = resume.records;
    let todo: Vec<usize> = frames.clone().filter(|&k| records.last().is_none_or(|r| k > r.frame)).collect();
    let bar = Bar::without_log();
    let plain = quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let start = std::time::Instant::now();
    let earlier_s: f64 = records.iter().map(|r| r.times.frame_s).sum();
    for &k in &todo {
        if !quiet {
            let done = records.len() as u64;
            drlisa::progress::Progress::update(&bar, &format!("frame {k}"), done, frames.len() as u64);
        }
        let r = tracker.step(&mut maps, k, init)?;
        writer.push(&r, &tracker.checkpoint())?;
        if plain {
            let err = r.error.map_or(String::new(), |e| {
                format!(", error x {:+.3} y {:+.3} z {:+.3} m, yaw {:+.3}°", e[0], e[1], e[2], e[5])
            });
            eprintln!("frame {k}: {} ({} evaluations, {:.1} s{err})", r.status.name(), r.evaluations, r.times.frame_s);
        }
        records.push(r);
    }
    bar.finish();
    let wall = earlier_s + start.elapsed().as_secs_f64();
    let mut summary = localize::tracker::Summary::new(&seq.name, cfg, &records, wall);
    summary.model = models.path.as_ref().map(|p| p.display().to_string());
    summary.out_of_plane_model = args.tuning.out_of_plane_model.as_ref().map(|p| p.display().to_string());
    writer.finish(&records, cfg.covariance, &summary)?;
    println!("{summary}");
    println!("wrote {}, {} and {}", files.txt.display(), files.frames_csv.display(), files.summary.display());
    Ok(Outcome::Done)
}
