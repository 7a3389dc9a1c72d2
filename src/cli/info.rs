//! `drlisa info`: a sequence's frames per sensor, time span, distance and radar geometry.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Sequence folder (Boreas layout).
    #[arg(long)]
    seq: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &InfoArgs) -> Result<()> {
    let seq = drlisa::Sequence::open(&args.seq).with_context(|| format!("opening sequence {}", args.seq.display()))?;
    let summary = seq.summary()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!("{summary}");
    }
    Ok(())
}
