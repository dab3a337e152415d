use super::output::outln;
use std::path::PathBuf;

use clap::{Args, Subcommand};

use lidar_mcap::bench::BenchRow;
use lidar_mcap::dataset::{ReadOptions, SemanticKittiSequence, Sequence};
use lidar_mcap::model::Loadable;

/// Benchmarks with same-run baselines (ingest, map, eval, simulate, model).
///
/// Each prints a table: medians of several runs, each next to a baseline measured in the same run
/// (the machines are noisy; compare ratios, not absolute times).
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchCommand,
    /// Runs per measurement. Range: 1..=1000.
    // 0 runs has no median; every run repeats the whole measurement (minutes for `model`),
    // and a median needs nowhere near 1000.
    #[arg(long, default_value_t = 5, global = true, value_parser = super::numbers::whole::<usize>(1, 1000))]
    pub runs: usize,
    /// Print JSON rows instead of a table.
    #[arg(long, global = true)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Ingest throughput (MB/s of .bin input) vs the raw read speed of the same files.
    ///
    /// Example: lidar-mcap bench ingest ../shared/data/semantickitti-real --sequence 00
    Ingest {
        /// SemanticKITTI root.
        root: PathBuf,
        #[arg(long, default_value = "00")]
        sequence: String,
    },
    /// Simulator: seconds per full-resolution sweep (1 and 2 threads) and scans/s including writing.
    ///
    /// Example: lidar-mcap bench simulate
    Simulate,
    /// Metrics: Chamfer distance (ours vs a kiddo k-d tree, same run), JSD, IoU, EMD on two clouds.
    ///
    /// Example: lidar-mcap bench eval ../shared/data/semantickitti-real/sequences/00/velodyne/00000{0,1}.bin
    Eval {
        /// First cloud (.bin).
        a: PathBuf,
        /// Second cloud (.bin).
        b: PathBuf,
    },
    /// Model: per-scan work outside the network, denoiser forwards (lite 25k / 100k beside
    /// burn's path, lidiff 25k / 180k), refiner, training step, sparse-conv GFLOP/s vs burn's
    /// path and a 2048^3 SGEMM, seconds per scan for student@8, student@1 and teacher@50, peak RSS.
    ///
    /// Example: lidar-mcap bench model --teacher models/lite-teacher.safetensors
    Model {
        /// Student for the per-scan rows (default: the model compiled into the binary).
        #[arg(long)]
        student: Option<PathBuf>,
        /// Teacher for the teacher@50 row (skipped when the file does not exist).
        #[arg(long, default_value = "models/lite-teacher.safetensors")]
        teacher: PathBuf,
        /// Only these groups of rows, comma-separated (default all): outside (FPS, condition
        /// encoder), forward (lite 25k/100k), step (one sampler step's hierarchy, condition
        /// lookup and forwards, and a scan's preparation), lidiff (minutes), refiner, training,
        /// conv, per-scan. E.g. `--only conv,forward`.
        #[arg(long, value_delimiter = ',', value_parser = lidar_mcap::model::benchmark::Section::parse)]
        only: Vec<lidar_mcap::model::benchmark::Section>,
    },
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let rows = match args.which {
        BenchCommand::Ingest { root, sequence } => {
            let options = ReadOptions {
                allow_missing_labels: true,
                ..Default::default()
            };
            let seq = SemanticKittiSequence::open(&root, &sequence, &options)?;
            let files: Vec<PathBuf> = seq
                .frames()
                .iter()
                .map(|f| seq.directory().join("velodyne").join(format!("{f:06}.bin")))
                .collect();
            lidar_mcap::stages::ingest::benchmark(&seq, &files, args.runs)?
        }
        BenchCommand::Simulate => lidar_mcap::sim::benchmark(args.runs)?,
        BenchCommand::Eval { a, b } => {
            let a = lidar_mcap::dataset::read_scan_bin(&a)?.points;
            let b = lidar_mcap::dataset::read_scan_bin(&b)?.points;
            lidar_mcap::metrics::benchmark(&a, &b, args.runs)?
        }
        BenchCommand::Model {
            student,
            teacher,
            only,
        } => {
            let sections = only;
            let wants_models = sections.is_empty()
                || sections.contains(&lidar_mcap::model::benchmark::Section::PerScan);
            let models = if wants_models {
                per_scan_models(student, &teacher)?
            } else {
                lidar_mcap::model::benchmark::PerScanModels::default()
            };
            lidar_mcap::model::benchmark(args.runs, &models, &sections)?
        }
    };
    print_rows(&rows, args.json)
}

/// The student (given, else the embedded default) and the teacher (when the file exists) of
/// the per-scan rows.
fn per_scan_models(
    student: Option<PathBuf>,
    teacher: &std::path::Path,
) -> anyhow::Result<lidar_mcap::model::benchmark::PerScanModels> {
    let student = match student {
        Some(path) => Some(lidar_mcap::model::CompletionModel::load(&path)?),
        None => {
            lidar_mcap::stages::complete::Named::<lidar_mcap::model::CompletionModel>::embedded()?
                .map(|named| named.model)
        }
    };
    let teacher = if teacher.is_file() {
        Some(lidar_mcap::model::CompletionModel::load(teacher)?)
    } else {
        eprintln!(
            "no teacher at {}: teacher@50 row skipped",
            teacher.display()
        );
        None
    };
    Ok(lidar_mcap::model::benchmark::PerScanModels { student, teacher })
}

pub fn print_rows(rows: &[BenchRow], json: bool) -> anyhow::Result<()> {
    if json {
        outln!("{}", serde_json::to_string_pretty(rows)?);
        return Ok(());
    }
    outln!("| benchmark | median | unit | runs | notes |");
    outln!("| --- | ---: | --- | --- | --- |");
    for r in rows {
        let runs: Vec<String> = r.runs.iter().map(|v| format!("{v:.4}")).collect();
        outln!(
            "| {} | {:.4} | {} | {} | {} |",
            r.name,
            r.median,
            r.unit,
            runs.join(", "),
            r.note
        );
    }
    Ok(())
}
