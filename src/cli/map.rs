//! `drlisa map`: teach submaps (OBJ meshes and map.json) from a sequence's lidar scans.

use super::Bar;
use anyhow::Result;
use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PoseSource {
    /// Ground-truth applanix poses.
    Gt,
    /// Odometry poses.
    Odometry,
}

#[derive(Args, Debug)]
pub struct MapArgs {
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

pub fn run(args: &MapArgs) -> Result<()> {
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
