//! `drlisa odometry`: SE(2) radar odometry of a sequence from its scans (and its gyro, where it has one).

use super::Bar;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use drlisa::odometry::{self, OdometryConfig};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum GyroMode {
    /// Use the sequence's gyro (imu/dmu_imu.csv) when it has one.
    #[default]
    Auto,
    /// Radar only: the yaw rate is registered too.
    Off,
}

/// The odometry's settings as `odometry` and `localize` take them.
#[derive(Args, Debug, Clone, Default)]
pub struct OdometryArgs {
    /// Whether to take the yaw from the sequence's gyro.
    #[arg(long, value_enum, default_value_t = GyroMode::Auto, help_heading = "Radar odometry")]
    pub gyro: GyroMode,
    /// Odometry settings as JSON (a partial file overrides the defaults; see docs/odometry.md).
    #[arg(long, value_name = "FILE.json", help_heading = "Radar odometry")]
    pub odometry_config: Option<PathBuf>,
}

impl OdometryArgs {
    pub fn config(&self) -> Result<OdometryConfig> {
        let Some(path) = &self.odometry_config else { return Ok(OdometryConfig::default()) };
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not an odometry configuration", path.display()))
    }
}

#[derive(Args, Debug)]
pub struct OdometryCommandArgs {
    /// Sequence folder (Boreas layout).
    #[arg(long)]
    seq: PathBuf,
    /// Output folder: writes <sequence>.txt (pyboreas), .csv (drlisa odometry), .frames.csv and .json.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    settings: OdometryArgs,
}

pub fn run(args: &OdometryCommandArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq).with_context(|| format!("opening sequence {}", args.seq.display()))?;
    let config = args.settings.config()?;
    compute(&seq, &config, args.settings.gyro, &args.out, true)?;
    Ok(())
}

/// Computes (or reuses) the odometry of `seq` into `dir` and prints what it did.
pub fn compute(
    seq: &drlisa::Sequence,
    config: &OdometryConfig,
    gyro: GyroMode,
    dir: &Path,
    recompute: bool,
) -> Result<odometry::OdometryRun> {
    let use_gyro = gyro == GyroMode::Auto;
    if recompute {
        // An explicit `odometry` run always computes: drop the marker of an earlier one.
        let _ = std::fs::remove_file(dir.join(format!("{}.json", seq.name)));
    }
    let bar = Bar::new();
    let run = odometry::load_or_compute(seq, config, use_gyro, dir, &bar)?;
    bar.finish();
    if run.reused {
        eprintln!("radar odometry: reusing {} (same sequence and settings)", run.csv.display());
        return Ok(run);
    }
    let mut secs: Vec<f64> = run.frames.iter().map(|f| f.seconds).collect();
    secs.sort_by(f64::total_cmp);
    let count = |f: &dyn Fn(&odometry::FrameStatus) -> bool| run.frames.iter().filter(|s| f(s)).count();
    let last = run.odometry.rows.last();
    let gyro_frames = count(&|f| f.gyro);
    println!(
        "radar odometry of {}: {} frames, median {:.3} s a scan, {} with the gyro{}",
        seq.name,
        run.frames.len(),
        secs.get(secs.len() / 2).copied().unwrap_or(0.0),
        gyro_frames,
        run.frames
            .last()
            .filter(|_| gyro_frames > 0)
            .map_or(String::new(), |f| format!(" (bias {:.2e} rad/s)", f.gyro_bias))
    );
    println!(
        "  standstill {}, yaw-rate guard {}, acceleration guard {}, predicted {}, problems {}",
        count(&|f| f.standstill),
        count(&|f| f.yaw_rate_guard),
        count(&|f| f.acceleration_guard),
        count(&|f| f.predicted),
        count(&|f| !f.problem.is_empty())
    );
    if let Some(l) = last {
        println!("  end pose x {:.2} m, y {:.2} m, yaw {:.2}°", l.x, l.y, l.yaw.to_degrees());
    }
    println!("  wrote {}", run.csv.with_extension("txt").display());
    Ok(run)
}
