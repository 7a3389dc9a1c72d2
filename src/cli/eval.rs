//! `drlisa eval`: the localization error table, as pyboreas' eval_local computes it.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct EvalArgs {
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

pub fn run(args: &EvalArgs) -> Result<()> {
    let report = drlisa::eval::evaluate(&args.pred, &args.gt, &args.reference)?;
    println!("{report}");
    Ok(())
}
