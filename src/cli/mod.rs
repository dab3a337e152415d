//! The command line: clap types and one file per subcommand. Only this module and `main.rs` know
//! clap; each subcommand turns its flags into library options and calls the library.

mod bench;
mod complete;
mod distill;
mod eval;
mod info;
mod ingest;
mod map;
mod plot_log;
mod progress;
mod run_args;
mod simulate;
mod train;
mod train_refiner;
mod view;

use clap::{Parser, Subcommand};

/// LiDAR driving datasets → MCAP, ground-truth maps, and few-step diffusion scene completion.
///
/// Every output is written to a temp file beside the destination and renamed on success, so a
/// failed run leaves nothing half-written. Results go to stdout, progress and diagnostics to stderr.
#[derive(Debug, Parser)]
#[command(
    name = "lidar-mcap",
    version,
    about,
    long_about,
    propagate_version = true
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Convert a dataset sequence (SemanticKITTI or KITTI-360 layout) to MCAP.
    #[command(subcommand)]
    Ingest(ingest::IngestCommand),
    /// Summarise an MCAP file from its summary section: channels, counts, time range, metadata.
    ///
    /// Example: lidar-mcap info 00.mcap --json
    Info(info::InfoArgs),
    /// Build the static ground-truth map and per-scan ground truth from an ingested MCAP.
    Map(map::MapArgs),
    /// Simulate a LiDAR drive in the SemanticKITTI or KITTI-360 layout (parry3d ray casting).
    Simulate(simulate::SimulateArgs),
    /// Benchmarks with same-run baselines (ingest, map, eval, simulate, model).
    Bench(bench::BenchArgs),
    /// Train the diffusion teacher on scans + ground truth from `map` outputs.
    Train(train::TrainArgs),
    /// Train the refiner (6× upsampling) on coarse completions + ground truth from `complete` outputs.
    TrainRefiner(train_refiner::TrainRefinerArgs),
    /// Complete every scan of an MCAP into a dense scene (/completion/points).
    Complete(complete::CompleteArgs),
    /// Distil a teacher into a few-step student (ScoreLiDAR), with an optional MCAP trace.
    Distill(distill::DistillArgs),
    /// Redraw the loss plot of a training log (train, distill, train-refiner).
    PlotLog(plot_log::PlotLogArgs),
    /// Evaluate completions against ground truth: CD, JSD, EMD, IoU, precision/recall/F-score.
    Eval(eval::EvalArgs),
    /// Metrics between two KITTI .bin clouds (prediction, ground truth).
    Metrics(eval::MetricsArgs),
    /// Open an MCAP in rerun with the lidar-mcap blueprint (target frame `world`).
    View(view::ViewArgs),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Ingest(cmd) => ingest::run(cmd),
        Command::Info(args) => info::run(args),
        Command::Map(args) => map::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Train(args) => train::run(args),
        Command::TrainRefiner(args) => train_refiner::run(args),
        Command::Complete(args) => complete::run(args),
        Command::Distill(args) => distill::run(args),
        Command::PlotLog(args) => plot_log::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Metrics(args) => eval::run_metrics(args),
        Command::View(args) => view::run(args),
    }
}
