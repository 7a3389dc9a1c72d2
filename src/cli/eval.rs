//! `drlisa eval`: the localization error table, as pyboreas' eval_local computes it; with `--odometry`, the
//! odometry drift table of pyboreas' eval_odom for a radar result.

use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Folder with result files (<sequence>.txt).
    #[arg(long)]
    pred: PathBuf,
    /// Dataset root holding the sequences with ground truth.
    #[arg(long)]
    gt: PathBuf,
    /// Teach (reference) sequence name under --gt (localization results).
    #[arg(long = "ref", required_unless_present = "odometry")]
    reference: Option<String>,
    /// Evaluate radar odometry results (`drlisa odometry`'s <sequence>.txt): KITTI-style drift over 100–800 m.
    #[arg(long, conflicts_with = "reference")]
    odometry: bool,
    /// Print the table as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    if args.odometry {
        let report = drlisa::eval::odometry::evaluate(&args.pred, &args.gt)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!("{report}");
        }
        return Ok(());
    }
    let Some(reference) = &args.reference else { bail!("--ref is required to evaluate localization results") };
    let report = drlisa::eval::evaluate(&args.pred, &args.gt, reference)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}
