//! `drlisa view`: the interactive debugging viewer (the default command).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug, Default)]
#[cfg_attr(not(feature = "viewer"), allow(dead_code))]
pub struct ViewArgs {
    /// Boreas dataset root (or one sequence folder) to open [default: the built-in demo data].
    #[arg(long)]
    data: Option<PathBuf>,
    /// The sequence of a --data root to open, by folder name [default: its first repeat]; the Sequence menu
    /// switches between them.
    #[arg(long, value_name = "NAME", requires = "data")]
    seq: Option<String>,
    /// A `drlisa localize` output folder: the sequence's estimates and errors are read from it instead of being
    /// computed.
    #[arg(long, value_name = "DIR")]
    results: Option<PathBuf>,
    /// A second `drlisa localize` output folder (another configuration, or rltr) whose errors and trajectory of
    /// the sequence are drawn beside the shown ones.
    #[arg(long, value_name = "DIR")]
    compare: Option<PathBuf>,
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

#[cfg(not(feature = "viewer"))]
pub fn run(_: &ViewArgs) -> Result<()> {
    anyhow::bail!(
        "this drlisa was built without the viewer (`--no-default-features`): build it with `--features viewer`"
    )
}

#[cfg(feature = "viewer")]
pub fn run(args: &ViewArgs) -> Result<()> {
    let options = drlisa::viewer::ViewerOptions {
        sources: drlisa::viewer::Sources {
            data: args.data.clone(),
            sequence: args.seq.clone(),
            results: args.results.clone(),
            compare: args.compare.clone(),
            map: args.map.clone(),
            model: args.model.clone(),
            out_of_plane_model: args.out_of_plane_model.clone(),
        },
        frame: args.frame,
        screenshot: args.screenshot.clone(),
        localize_all: true,
        settings: None,
        ..Default::default()
    };
    drlisa::viewer::run(options).map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = &args.screenshot {
        println!("wrote {}", p.display());
    }
    Ok(())
}
