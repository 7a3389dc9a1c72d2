//! `drlisa simulate`: a procedural world and its teach and repeat drives in the Boreas layout.

use super::Bar;
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Route {
    Suburbs,
    Industrial,
    Regional,
    Farm,
}

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// World type to generate.
    #[arg(long, value_enum)]
    route: Route,
    /// Seed of the world, trajectories and sensor noise (the output is a deterministic function of it).
    #[arg(long)]
    seed: u64,
    /// Radar frames per sequence.
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().frames, help_heading = "Drive")]
    frames: usize,
    /// Follow this Boreas applanix pose CSV (e.g. a real drive's applanix/radar_poses.csv): the road is laid
    /// along its path and driven with its speed profile; the world around it is generated for --route.
    #[arg(long, value_name = "POSES.csv", help_heading = "Drive")]
    trajectory: Option<PathBuf>,
    /// Seconds into the --trajectory recording where the simulated drive starts.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0, requires = "trajectory", help_heading = "Drive")]
    trajectory_start: f64,
    /// Output root; writes sim-<route>-s<seed>-{teach,repeat1,...,world}/ under it.
    #[arg(long)]
    out: PathBuf,
    /// Repeat sequences to generate.
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().repeats, help_heading = "Drive")]
    repeats: usize,
    /// Range bins per radar azimuth (0.04381 m each; Boreas-RT rows have up to 6848).
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().radar.bins, help_heading = "Sensors")]
    radar_bins: usize,
    /// Lidar firings per revolution (128 beams each).
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().lidar.columns, help_heading = "Sensors")]
    lidar_columns: usize,
    /// Lidar scans per second.
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().lidar.rate_hz, help_heading = "Sensors")]
    lidar_hz: f64,
    /// Also write lidar scans for the repeat sequences (teach always has them).
    #[arg(long, help_heading = "Sensors")]
    repeat_lidar: bool,
    /// Farm: leave out the pole line and fence lines (a fence post every ≈ 75 m and little else in range).
    #[arg(long, help_heading = "World")]
    no_roadside: bool,
    /// Moving vehicles in each repeat drive (seen by the radar, never in the map; their own random stream, so the
    /// world and the drive do not change with it).
    #[arg(long, default_value_t = drlisa::sim::SimConfig::default().traffic, help_heading = "Drive")]
    traffic: usize,
    /// Suspension roll and pitch amplitude, degrees (the vehicle's attitude beside the terrain's; more gives
    /// training drives more out-of-plane variety).
    #[arg(long, default_value_t = drlisa::sim::DriveConfig::default().suspension_deg, help_heading = "Drive")]
    suspension_deg: f64,
    /// Suspension heave amplitude, m.
    #[arg(long, default_value_t = drlisa::sim::DriveConfig::default().heave_m, help_heading = "Drive")]
    heave_m: f64,
    /// How the radar integrates its beam: one jittered sub-ray per beam cell (Monte-Carlo ground clutter),
    /// or a deterministic elevation grid whose cells spread their power over the range between their edges'
    /// hits (continuous ground clutter; speckle the only noise).
    #[arg(long, value_enum, default_value_t = BeamQuadrature::Jittered, help_heading = "Sensors")]
    beam_quadrature: BeamQuadrature,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum BeamQuadrature {
    /// 9 × 22 jittered sub-rays an azimuth, each deposited at its hit's range.
    Jittered,
    /// Per jittered azimuth column, a 0.25° elevation grid refined at edges, cells spread over range.
    RangeSpread,
}

pub fn run(args: &SimulateArgs) -> Result<()> {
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
