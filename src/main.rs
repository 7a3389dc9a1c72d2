//! The `drlisa` command line (SPEC §9): a file per command under `cli/`. The command set and flags are a stable
//! contract: scripts depend on it.

mod cli;

use anyhow::Result;
use clap::{Parser, Subcommand};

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
    View(cli::view::ViewArgs),
    /// Generate the built-in demo data on first use (cached) and summarize it.
    Demo,
    /// Generate a procedural world and Boreas-layout teach/repeat sequences.
    Simulate(cli::simulate::SimulateArgs),
    /// Build teach submaps (OBJ meshes + map.json) from a sequence's lidar scans.
    Map(cli::map::MapArgs),
    /// Train the lidar-to-radar forward model.
    Train(cli::train::TrainArgs),
    /// Radar odometry of a sequence from its scans (and gyro): pyboreas and drlisa odometry files.
    Odometry(cli::odometry::OdometryCommandArgs),
    /// Localize every radar frame of a repeat sequence against a teach map.
    Localize(Box<cli::localize::LocalizeArgs>),
    /// Print the localization error table (as pyboreas eval_local computes it).
    Eval(cli::eval::EvalArgs),
    /// Export a figure from core data, headless.
    Export(cli::export::ExportArgs),
    /// Benchmark a frame's localization: timings, ratios against baselines measured in the same run.
    Bench(cli::bench::BenchArgs),
    /// Summarize a sequence: frames per sensor, time span, distance travelled, radar width and resolution.
    Info(cli::info::InfoArgs),
    /// Research diagnostics: cost basins, their summary over drives, forward-model quality.
    #[command(subcommand)]
    Lab(cli::lab::LabCommand),
}

fn main() {
    use clap::{CommandFactory, FromArgMatches};
    drlisa::runtime::tune_allocator();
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
        None => cli::view::run(&cli::view::ViewArgs::default()),
        Some(Command::View(args)) => cli::view::run(&args),
        Some(Command::Demo) => cli::demo::run(),
        Some(Command::Simulate(args)) => cli::simulate::run(&args),
        Some(Command::Map(args)) => cli::map::run(&args),
        Some(Command::Train(args)) => cli::train::run(&args),
        Some(Command::Odometry(args)) => cli::odometry::run(&args),
        Some(Command::Localize(args)) => cli::localize::run(&args),
        Some(Command::Eval(args)) => cli::eval::run(&args),
        Some(Command::Export(args)) => cli::export::run(&args),
        Some(Command::Bench(args)) => cli::bench::run(&args),
        Some(Command::Info(args)) => cli::info::run(&args),
        Some(Command::Lab(command)) => cli::lab::run(&command),
    }
}
