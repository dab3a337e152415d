use clap::Args;

use lidar_mcap::model::{ModelConfig, Preset, RunConfig, TrainOptions, TrainingPair, train_from};
use lidar_mcap::runs::load_training_pairs;

use super::run_args::RunArgs;

/// Train the diffusion teacher (LiDiff-style sparse-voxel UNet) on scans and their ground truth.
///
/// Reads every /velodyne/points scan and the /ground_truth/points cloud with the same timestamp
/// (written by `lidar-mcap map`) from each input file, then trains with LiDiff's recipe: local
/// noise offsets x_t = x0 + sqrt(1-ᾱ_t)·ε, MSE + 5·[(mean ε̂)² + (std ε̂ − 1)²], the condition
/// dropped 10% of the time, z-rotation/flip/scale/jitter augmentations, Adam with warm-up and
/// cosine decay. Checkpoints (X.safetensors + X.json sidecar + optimiser state) are written every
/// --checkpoint-every steps and at the end; --resume continues a run exactly where it stopped.
///
/// Example: lidar-mcap train sim-1-map.mcap sim-2-map.mcap -o teacher.safetensors --preset lite --steps 4000
#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Model preset: tiny (tests), lite (CPU default), lidiff (paper scale).
    #[arg(long, default_value = "lite")]
    pub preset: Preset,
    /// Start from this model's weights (same preset and configuration), with a fresh optimiser
    /// and schedule: fine-tuning on new data. Unlike --resume, the run's step count starts at 0.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<std::path::PathBuf>,
    /// Condition the denoiser on this many farthest-point samples of the scan instead of the
    /// preset's scan_points (2,500 for lite); the scene still starts from scan_points of them.
    /// Works with --init (the weights do not depend on it). Range: more than the preset's
    /// scan_points, at most 4,000,000.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=4_000_000))]
    pub condition_points: Option<u64>,
}

/// Scan / ground-truth pairs of every file, cropped to `config`'s model, with a progress bar.
pub fn load_pairs(
    files: &[std::path::PathBuf],
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &ModelConfig,
) -> anyhow::Result<Vec<TrainingPair>> {
    let mut pairs = Vec::new();
    super::run_args::read_pairs_of(files, "training pairs", |path| {
        load_training_pairs(path, scan_topic, ground_truth_topic, config, &mut pairs)
    })?;
    anyhow::ensure!(
        !pairs.is_empty(),
        "no {scan_topic} / {ground_truth_topic} pairs in the inputs"
    );
    Ok(pairs)
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let config = ModelConfig {
        condition_points: a.condition_points.map(|n| n as usize),
        ..ModelConfig::preset(a.preset)
    };
    config.validate()?;
    let files = a.run.inputs.files()?;
    let pairs = load_pairs(
        &files,
        &a.run.topics.scan_topic,
        &a.run.topics.ground_truth_topic,
        &config,
    )?;
    let options: TrainOptions = a.run.resolve(RunConfig::teacher(4000), "loss");
    let mut bar = super::progress::TrainingBar::announce(
        "train",
        &format!("preset {}", config.preset),
        &format!("{} pairs", pairs.len()),
        files.len(),
        options.run.steps,
        50,
    );
    let summary = train_from(&config, &pairs, &options, a.init.as_deref(), &mut |p| {
        let detail = format!(
            "lr {:.1e} {:.2} s/step",
            p.learning_rate, p.seconds_per_step
        );
        bar.update(p.step, "loss", p.loss, &detail);
    })?;
    bar.finish();
    eprintln!(
        "trained steps {}..{}: loss {:.4} → {:.4}, {:.2} s/step, {:.0} s in total; wrote {}",
        summary.first_step,
        summary.final_step,
        summary.initial_loss,
        summary.final_loss,
        summary.seconds_per_step,
        summary.seconds,
        options.artifacts.output.display()
    );
    Ok(())
}
