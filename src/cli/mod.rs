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
pub mod numbers;
pub mod output;
mod plot_log;
mod progress;
mod run_args;
mod simulate;
mod train;
mod train_occupancy;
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
    // The commands whose arguments are a struct take their help from its doc comment (a line
    // for the command list, then the long help and an example for `COMMAND --help`): a doc
    // comment on the variant would replace both with its one line.
    /// Convert a dataset sequence (SemanticKITTI or KITTI-360 layout) to MCAP.
    #[command(subcommand)]
    Ingest(ingest::IngestCommand),
    /// Summarise an MCAP file from its summary section: channels, counts, time range, metadata.
    ///
    /// Example: lidar-mcap info 00.mcap --json
    Info(info::InfoArgs),
    Map(map::MapArgs),
    Simulate(simulate::SimulateArgs),
    Bench(bench::BenchArgs),
    Train(train::TrainArgs),
    TrainRefiner(train_refiner::TrainRefinerArgs),
    TrainOccupancy(train_occupancy::TrainOccupancyArgs),
    Complete(complete::CompleteArgs),
    Merge(merge::MergeArgs),
    Distill(distill::DistillArgs),
    PlotLog(plot_log::PlotLogArgs),
    Eval(eval::EvalArgs),
    Metrics(eval::MetricsArgs),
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
        Command::TrainOccupancy(args) => train_occupancy::run(args),
        Command::Complete(args) => complete::run(args),
        Command::Merge(args) => merge::run(args),
        Command::Distill(args) => distill::run(args),
        Command::PlotLog(args) => plot_log::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Metrics(args) => eval::run_metrics(args),
        Command::View(args) => view::run(args),
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::{CommandFactory, Parser};
    use std::any::TypeId;

    /// Whether clap parses the argument into a number.
    fn is_numeric(arg: &clap::Arg) -> bool {
        let id = arg.get_value_parser().type_id();
        [
            TypeId::of::<u8>(),
            TypeId::of::<u16>(),
            TypeId::of::<u32>(),
            TypeId::of::<u64>(),
            TypeId::of::<usize>(),
            TypeId::of::<i32>(),
            TypeId::of::<i64>(),
            TypeId::of::<f32>(),
            TypeId::of::<f64>(),
        ]
        .iter()
        .any(|t| id == *t)
    }

    /// `(command path, flag)` of every numeric argument whose help (`-h`) or long help
    /// (`--help`) does not state its range, over `cmd` and all its subcommands; `counted`
    /// gets the numeric arguments seen.
    fn unranged(cmd: &clap::Command, path: &str, counted: &mut usize, out: &mut Vec<String>) {
        let path = format!("{path} {}", cmd.get_name());
        for arg in cmd.get_arguments() {
            if !arg.get_action().takes_values() || !is_numeric(arg) {
                continue;
            }
            *counted += 1;
            let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
            let long = arg.get_long_help().map(|h| h.to_string());
            if !help.contains("Range: ") || long.is_some_and(|l| !l.contains("Range: ")) {
                out.push(format!("{path} --{}", arg.get_id()));
            }
        }
        for sub in cmd.get_subcommands() {
            unranged(sub, &path, counted, out);
        }
    }

    #[test]
    fn every_numeric_flag_states_its_range_in_help() {
        let mut cmd = Cli::command();
        // Propagates global arguments (bench --runs) into the subcommands.
        cmd.build();
        let (mut counted, mut missing) = (0, Vec::new());
        unranged(&cmd, "", &mut counted, &mut missing);
        assert!(
            missing.is_empty(),
            "numeric flags without \"Range: \" in their help: {missing:?}"
        );
        // The walk does see the numeric flags (about 50 of them, with repeats per subcommand).
        assert!(counted >= 45, "only {counted} numeric flags found");
    }

    /// The value parsers refuse out-of-range values as usage errors naming the flag, and take
    /// the edges of each range.
    #[test]
    fn out_of_range_values_are_usage_errors() {
        let refused: &[(&str, &str)] = &[
            (
                "ingest semantickitti r -o o --zstd-level 23",
                "--zstd-level",
            ),
            ("ingest kitti360 r -o o --threads 0", "--threads"),
            (
                "ingest semantickitti r -o o --chunk-size 1023",
                "--chunk-size",
            ),
            ("map i o --min-scans 0", "--min-scans"),
            ("map i o --radius 1001", "--radius"),
            ("map i o --voxel-size 0.0001", "--voxel-size"),
            ("map i o --cell-size 0", "--cell-size"),
            (
                "map i o --max-map-message-points 0",
                "--max-map-message-points",
            ),
            ("simulate d --frames 0", "--frames"),
            ("simulate d --frames 100001", "--frames"),
            ("simulate d --azimuth-steps 0", "--azimuth-steps"),
            (
                "simulate d --dense-truth-spacing 0.001",
                "--dense-truth-spacing",
            ),
            ("bench --runs 0 simulate", "--runs"),
            ("bench simulate --runs 1001", "--runs"),
            ("train i -o o --steps 0", "--steps"),
            ("train i -o o --lr 0", "--learning-rate"),
            ("train-refiner i -o o --offset-bound 51", "--offset-bound"),
            ("train-refiner i -o o --fill-distance 0", "--fill-distance"),
            ("complete i o --steps 0", "--steps"),
            ("complete i o --steps 100001", "--steps"),
            ("complete i o --cfg 21", "--cfg"),
            ("complete i o --samples 0", "--samples"),
            ("complete i o --samples 17", "--samples"),
            ("complete i o --free-space-margin 51", "--free-space-margin"),
            ("complete i o --free-space-margin=-1", "--free-space-margin"),
            (
                "complete i o --guidance-interval 9..=3",
                "--guidance-interval",
            ),
            ("complete i o --limit 0", "--limit"),
            (
                "complete i o --accumulate --map-voxel-size 0.0001",
                "--map-voxel-size",
            ),
            (
                "complete i o --accumulate --map-min-fraction 1.5",
                "--map-min-fraction",
            ),
            (
                "distill i --teacher t -o s --curvature-k 2",
                "--curvature-k",
            ),
            (
                "distill i --teacher t -o s --max-keypoints 0",
                "--max-keypoints",
            ),
            (
                "distill i --teacher t -o s --trace-every 0",
                "--trace-every",
            ),
            (
                "distill i --teacher t -o s --teacher-cfg 25",
                "--teacher-cfg",
            ),
            ("distill i --teacher t -o s --steps 0", "--steps"),
            (
                "distill i --teacher t -o s --guided-regression --guidance-interval 375..=0",
                "--guidance-interval",
            ),
            ("eval i --max-scans 0", "--max-scans"),
            ("eval i --emd-points 0", "--emd-points"),
            ("eval i --emd-points 16385", "--emd-points"),
            ("eval i --unseen-distance 51", "--unseen-distance"),
            ("metrics p g --emd-points 0", "--emd-points"),
        ];
        for (line, flag) in refused {
            let argv = std::iter::once("lidar-mcap").chain(line.split(' '));
            match Cli::try_parse_from(argv) {
                Ok(_) => panic!("`{line}` was accepted"),
                Err(e) => {
                    assert_eq!(
                        e.kind(),
                        clap::error::ErrorKind::ValueValidation,
                        "{line}: {e}"
                    );
                    assert_eq!(e.exit_code(), 2, "{line}");
                    assert!(e.to_string().contains(flag), "{line}: {e}");
                }
            }
        }
        let taken = [
            "ingest semantickitti r -o o --zstd-level 22 --epoch-nanos 18446744073709551615",
            "map i o --min-scans 1 --radius 1000 --voxel-size 0.001 --max-map-message-points 113025455",
            "simulate d --frames 100000 --azimuth-steps 100000 --seed 18446744073709551615",
            "bench --runs 1000 simulate",
            "train i -o o --steps 1 --warmup-steps 0 --checkpoint-every 0",
            "complete i o --steps 100000 --cfg 20 --limit 1",
            "complete i o --samples 16 --free-space-margin 0 --guidance-interval 0..=0",
            "complete i o --samples 1 --free-space-margin 50 --guidance-interval all",
            "distill i --teacher t -o s --curvature-k 3 --max-keypoints 100000 --trace-every 1",
            "distill i --teacher t -o s --guided-regression --guidance-interval 0..=375",
            "eval i --max-scans 1 --emd-points 16384 --unseen-distance 50",
        ];
        for line in taken {
            let argv = std::iter::once("lidar-mcap").chain(line.split(' '));
            if let Err(e) = Cli::try_parse_from(argv) {
                panic!("`{line}` was refused: {e}");
            }
        }
        // distill's guidance interval is a setting of guided regression only.
        let argv = "lidar-mcap distill i --teacher t -o s --guidance-interval 0..=375".split(' ');
        let e = Cli::try_parse_from(argv).unwrap_err();
        assert_eq!(
            e.kind(),
            clap::error::ErrorKind::MissingRequiredArgument,
            "{e}"
        );
        assert!(e.to_string().contains("--guided-regression"), "{e}");
    }
}
