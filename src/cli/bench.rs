//! `drlisa bench`: timings and accuracy, each against a baseline measured in the same run.

use super::Bar;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct BenchArgs {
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

pub fn run(args: &BenchArgs) -> Result<()> {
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
