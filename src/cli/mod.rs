//! The command line: clap types and one file per subcommand. Only this module and `main.rs` know
//! clap; each subcommand turns its flags into library options and calls the library.

mod bench;
#[cfg(test)]
mod cli_doc;
mod complete;
mod distill;
mod eval;
mod info;
mod ingest;
mod map;
mod merge;
pub mod output;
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
    /// Merge an input and the shards `complete --scans A..B --new-channels-only` made of it
    /// into the file the unsharded run writes.
    Merge(merge::MergeArgs),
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
        Command::Merge(args) => merge::run(args),
        Command::Distill(args) => distill::run(args),
        Command::PlotLog(args) => plot_log::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Metrics(args) => eval::run_metrics(args),
        Command::View(args) => view::run(args),
    }
}

/// clap value parsers for float flags: every float option is checked when it is parsed, and
/// the error (exit status 2) names the flag, so `--radius inf` cannot hang a stage.
pub mod numbers {
    fn parse<T: std::str::FromStr + Copy + Into<f64>>(s: &str) -> Result<T, String> {
        let v: T = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a number"))?;
        if !v.into().is_finite() {
            return Err(format!("{s:?} is not finite"));
        }
        Ok(v)
    }

    /// Any finite number.
    pub fn finite(s: &str) -> Result<f32, String> {
        parse(s)
    }

    /// A finite number for which `ok` holds, else "`s` must be `what`".
    fn checked<T: std::str::FromStr + Copy + Into<f64>>(
        s: &str,
        ok: impl Fn(T) -> bool,
        what: &str,
    ) -> Result<T, String> {
        let v: T = parse(s)?;
        if ok(v) {
            Ok(v)
        } else {
            Err(format!("{s} must be {what}"))
        }
    }

    /// A finite number above 0.
    pub fn positive(s: &str) -> Result<f32, String> {
        checked(s, |v: f32| v > 0.0, "above 0")
    }

    /// A finite number of at least 0.
    pub fn non_negative(s: &str) -> Result<f32, String> {
        checked(s, |v: f32| v >= 0.0, "at least 0")
    }

    /// A fraction in (0, 1].
    pub fn fraction(s: &str) -> Result<f32, String> {
        checked(s, |v: f32| v > 0.0 && v <= 1.0, "above 0 and at most 1")
    }

    /// A share in [0, 1].
    pub fn share(s: &str) -> Result<f32, String> {
        checked(s, |v: f32| (0.0..=1.0).contains(&v), "between 0 and 1")
    }

    /// A finite `f64` above 0 (learning rates).
    pub fn positive_f64(s: &str) -> Result<f64, String> {
        checked(s, |v: f64| v > 0.0, "above 0")
    }

    /// `eval --unseen-distance`: in (0, 50] metres (beyond the 50 m crop nothing is unseen).
    pub fn unseen_distance(s: &str) -> Result<f64, String> {
        checked(s, |v: f64| v > 0.0 && v <= 50.0, "above 0 and at most 50")
    }

    /// `complete --fill-distance`: in (0, 50] metres.
    pub fn fill_distance(s: &str) -> Result<f32, String> {
        checked(s, |v: f32| v > 0.0 && v <= 50.0, "above 0 and at most 50")
    }

    /// A lattice spacing in metres: at least 1 cm, so that a typo cannot ask for billions of
    /// points.
    pub fn spacing(s: &str) -> Result<f32, String> {
        let v = positive(s)?;
        if v >= 0.01 {
            Ok(v)
        } else {
            Err(format!("{s} m is below the 0.01 m minimum"))
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn refuse_non_finite_and_out_of_range_values() {
            for bad in ["inf", "-inf", "NaN", "x", ""] {
                assert!(finite(bad).is_err(), "{bad}");
            }
            assert_eq!(finite("-4").unwrap(), -4.0);
            assert!(positive("0").is_err() && positive("1e-3").is_ok());
            assert!(non_negative("-0.1").is_err() && non_negative("0").is_ok());
            assert!(fraction("0").is_err() && fraction("1").is_ok() && fraction("1.5").is_err());
            assert!(positive_f64("1e400").is_err());
            assert!(spacing("0.001").is_err() && spacing("0.05").is_ok());
        }
    }
}
