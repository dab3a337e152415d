use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use lidar_mcap::model::{ModelConfig, TrainOptions, train};
use lidar_mcap::stages::pairs::load_training_pairs;

/// Train the diffusion teacher (LiDiff-style sparse-voxel UNet) on scans and their ground truth.
///
/// Reads every /velodyne/points scan and the /ground_truth/points cloud with the same timestamp
/// (written by `lidar-mcap map`) from each --data file, then trains with LiDiff's recipe: local
/// noise offsets x_t = x0 + sqrt(1-ᾱ_t)·ε, MSE + 5·[(mean ε̂)² + (std ε̂ − 1)²], the condition
/// dropped 10% of the time, z-rotation/flip/scale/jitter augmentations, Adam with warm-up and
/// cosine decay. Checkpoints (X.safetensors + X.json sidecar + optimiser state) are written every
/// --checkpoint-every steps and at the end; --resume continues a run exactly where it stopped.
///
/// Example: lidar-mcap train --data sim-1-map.mcap sim-2-map.mcap -o teacher.safetensors --preset lite --steps 4000
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// MCAP files with scans and ground truth (outputs of `lidar-mcap map`).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output weights (.safetensors); the sidecar X.json is written next to it.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Model preset: tiny (tests), lite (CPU default), lidiff (paper scale).
    #[arg(long, default_value = "lite")]
    pub preset: String,
    /// Total optimiser steps (batch 1).
    #[arg(long, default_value_t = 4000)]
    pub steps: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Warm-up steps.
    #[arg(long, default_value_t = 100)]
    pub warmup: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 250)]
    pub checkpoint_every: usize,
    /// Continue from this checkpoint (its config must match --preset).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Loss log (CSV). Default: next to the output, X.loss.csv.
    #[arg(long)]
    pub loss_csv: Option<PathBuf>,
    /// Loss plot (PNG). Default: next to the output, X.loss.png.
    #[arg(long)]
    pub loss_plot: Option<PathBuf>,
    /// Topic of the input scans.
    #[arg(long, default_value = "/velodyne/points")]
    pub scan_topic: String,
    /// Topic of the ground truth.
    #[arg(long, default_value = "/ground_truth/points")]
    pub ground_truth_topic: String,
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let config = ModelConfig::preset(&a.preset)?;
    let mut pairs = Vec::new();
    let load = super::progress::bar(a.data.len(), "loading", "files");
    for path in &a.data {
        let unpaired = load_training_pairs(
            path,
            &a.scan_topic,
            &a.ground_truth_topic,
            &config,
            &mut pairs,
        )
        .with_context(|| format!("reading training pairs from {}", path.display()))?;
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
    anyhow::ensure!(
        !pairs.is_empty(),
        "no scan / ground-truth pairs in the --data files"
    );
    let with_ext = |ext: &str| a.output.with_extension(ext);
    let options = TrainOptions {
        steps: a.steps,
        learning_rate: a.lr,
        warmup_steps: a.warmup,
        seed: a.seed,
        checkpoint_every: a.checkpoint_every,
        output: a.output.clone(),
        resume: a.resume.clone(),
        loss_csv: Some(a.loss_csv.clone().unwrap_or_else(|| with_ext("loss.csv"))),
        loss_plot: Some(a.loss_plot.clone().unwrap_or_else(|| with_ext("loss.png"))),
    };
    eprintln!(
        "training preset {} on {} pairs from {} files for {} steps",
        config.preset,
        pairs.len(),
        a.data.len(),
        a.steps
    );
    let pb = super::progress::bar(a.steps, "train", "steps");
    let mut smoothed = None::<f64>;
    let summary = train(&config, &pairs, &options, &mut |p| {
        let s = smoothed.map_or(p.loss, |s| 0.98 * s + 0.02 * p.loss);
        smoothed = Some(s);
        pb.set_position(p.step as u64);
        // Logs (nohup, CI) get a line every 50 steps since the bar is hidden there.
        if pb.is_hidden() && (p.step % 50 == 0 || p.step == p.total) {
            eprintln!(
                "step {}/{}: loss {:.4} (avg {s:.4}) lr {:.1e} {:.2} s/step",
                p.step, p.total, p.loss, p.learning_rate, p.seconds_per_step
            );
        }
        pb.set_message(format!(
            "loss {:.4} (avg {s:.4}) lr {:.1e} {:.2} s/step",
            p.loss, p.learning_rate, p.seconds_per_step
        ));
    })?;
    pb.finish_and_clear();
    eprintln!(
        "trained steps {}..{}: loss {:.4} → {:.4}, {:.2} s/step, {:.0} s in total; wrote {}",
        summary.first_step,
        summary.final_step,
        summary.initial_loss,
        summary.final_loss,
        summary.seconds_per_step,
        summary.seconds,
        summary.checkpoint.display()
    );
    Ok(())
}
