//! The arguments every training command shares (`train`, `distill`, `train-refiner`): one
//! spelling for each, defaults chosen per command.

use std::path::PathBuf;

use clap::Args;

use lidar_mcap::mcap_io::topics::{GROUND_TRUTH_POINTS, SCAN_POINTS};
use lidar_mcap::model::training::Schedule;
use lidar_mcap::model::{Artifacts, RunConfig, RunOptions};

/// Inputs, topics, output, run length and logs of a training command.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub inputs: InputArgs,
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Output weights (.safetensors); the sidecar X.json and the training state go beside it.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Total optimiser steps (batch 1; a resumed run continues up to this count).
    /// Default: train 4000, distill 200, train-refiner 2000. Range: ≥ 1.
    #[arg(long, value_parser = super::numbers::whole::<usize>(1, u64::MAX))]
    pub steps: Option<usize>,
    /// Peak learning rate. Default: train 1e-4 (Adam), distill 3e-5 (SGD, the paper's),
    /// train-refiner 1e-3 (Adam). Range: > 0.
    #[arg(long, visible_alias = "lr", value_parser = super::numbers::positive_f64)]
    pub learning_rate: Option<f64>,
    /// Linear warm-up steps before the cosine decay (train, train-refiner).
    /// Default: train 100, train-refiner 50. Range: ≥ 0; at most a tenth of --steps is used
    /// (a warning says so).
    #[arg(long, alias = "warmup")]
    pub warmup_steps: Option<usize>,
    /// Seed of initialisation, data order, noise and augmentations. Range: any u64.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Save a checkpoint every this many steps (0: only at the end).
    /// Default: train 250, distill 50, train-refiner 100. Range: ≥ 0.
    #[arg(long)]
    pub checkpoint_every: Option<usize>,
    /// Continue from this checkpoint of an earlier run (same configuration).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Loss log (CSV). Default: beside the output (X.loss.csv; distill X.distill.csv).
    #[arg(long)]
    pub loss_csv: Option<PathBuf>,
    /// Loss plot (PNG). Default: beside the output (X.loss.png; distill X.distill.png).
    #[arg(long)]
    pub loss_plot: Option<PathBuf>,
}

impl RunArgs {
    /// The run configuration over the command's `defaults`, and the artifacts with the logs
    /// named `X.<log>.csv` / `X.<log>.png` unless given.
    pub fn resolve(&self, defaults: RunConfig, log: &str) -> RunOptions {
        let mut run = defaults;
        run.steps = self.steps.unwrap_or(run.steps);
        run.learning_rate = self.learning_rate.unwrap_or(run.learning_rate);
        run.warmup_steps = self.warmup_steps.unwrap_or(run.warmup_steps);
        run.checkpoint_every = self.checkpoint_every.unwrap_or(run.checkpoint_every);
        run.seed = self.seed;
        if let Some(warmup) = self.warmup_steps {
            match run.schedule {
                Schedule::Constant => eprintln!(
                    "warning: --warmup-steps {warmup} is unused: this run's learning rate is constant"
                ),
                Schedule::WarmupCosine if warmup > run.steps / 10 => eprintln!(
                    "warning: --warmup-steps {warmup} is more than a tenth of --steps {}: {} warm-up steps are used",
                    run.steps,
                    run.steps / 10
                ),
                Schedule::WarmupCosine => {}
            }
        }
        let artifacts = Artifacts {
            output: self.output.clone(),
            resume: self.resume.clone(),
            loss_csv: self.loss_csv.clone(),
            loss_plot: self.loss_plot.clone(),
        }
        .with_default_logs(log);
        RunOptions { run, artifacts }
    }
}

/// Training inputs: MCAP files given as positional arguments, or (the older spelling of
/// `train`) after a hidden `--data`.
#[derive(Debug, Args)]
pub struct InputArgs {
    /// MCAP files with the training data.
    #[arg(num_args = 0..)]
    pub inputs: Vec<PathBuf>,
    #[arg(long = "data", num_args = 1.., hide = true)]
    pub data: Vec<PathBuf>,
}

impl InputArgs {
    pub fn files(&self) -> anyhow::Result<Vec<PathBuf>> {
        let files: Vec<PathBuf> = self.inputs.iter().chain(&self.data).cloned().collect();
        anyhow::ensure!(!files.is_empty(), "no input MCAP files given");
        Ok(files)
    }
}

/// The topics a training command reads its scans and ground truth from.
#[derive(Debug, Args)]
pub struct TopicArgs {
    /// Topic of the input scans.
    #[arg(long, default_value = SCAN_POINTS)]
    pub scan_topic: String,
    /// Topic of the ground truth.
    #[arg(long, default_value = GROUND_TRUTH_POINTS)]
    pub ground_truth_topic: String,
}

/// Reads the scan / ground-truth pairs of every file with `read`, under a progress bar; an
/// error names the file and what was read (`what`: "training pairs"), and a file whose scans had
/// no ground truth to pair with says how many (they are not used).
pub fn read_pairs_of(
    files: &[PathBuf],
    what: &str,
    mut read: impl FnMut(&std::path::Path) -> lidar_mcap::Result<lidar_mcap::mcap_io::pairing::Unpaired>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let load = super::progress::bar(files.len(), "loading", "files");
    for path in files {
        let unpaired =
            read(path).with_context(|| format!("reading {what} from {}", path.display()))?;
        if !unpaired.first_only.is_empty() {
            eprintln!(
                "{}: {} scans have no ground truth and are not used",
                path.display(),
                unpaired.first_only.len()
            );
        }
        load.inc(1);
    }
    load.finish_and_clear();
    Ok(())
}
