use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use lidar_mcap::model::{DistillConfig, Distiller, KeypointMode, ModelConfig, RunOptions};
use lidar_mcap::runs::{TraceOptions, run_distill};

use super::run_args::RunArgs;

/// Distil a teacher into a few-step student (ScoreLiDAR: variational score distillation plus
/// the structural loss).
///
/// Student and auxiliary model start as copies of the teacher; the condition encoder and the
/// teacher are frozen. Each iteration (batch 1, one scan, cycling over the inputs): the student
/// samples x̂0 in one step from t = 999; the auxiliary model takes a denoising step on the detached
/// x̂0; the student takes an SGD step on the KL term — its gradient on x̂0 is ε_teacher − ε_auxiliary
/// at a uniform t, through a surrogate whose gradient is exactly that (the public code's has none)
/// — plus λ_scene · (mean squared distance of student points to their nearest ground-truth point)
/// and λ_point · MSE of the pairwise-distance matrices of key points (1/10 random ground truth,
/// top 1/3 by curvature over K = 180 neighbours, matched to their nearest student points).
///
/// Example: lidar-mcap distill --teacher models/lite-teacher.safetensors sim-1-map.mcap -o student.safetensors --steps 200 --learning-rate 3e-3 --trace trace.mcap
#[derive(Debug, Args)]
pub struct DistillArgs {
    /// The teacher checkpoint.
    #[arg(long)]
    pub teacher: PathBuf,
    /// Output, iterations, SGD learning rate (default the paper's 3e-5; the shipped lite student
    /// used 3e-3: progress went with lr × iterations, so 3e-5 needs about 100× the iterations at
    /// this scale), seed, checkpoints, resume, logs.
    #[command(flatten)]
    pub run: RunArgs,
    /// Guidance weight W of the teacher score the student learns, ε_u + W·(ε_c − ε_u). With
    /// W ≠ 1 the student samples with w = 1 (one forward per step), and its sidecar records W.
    /// Range: 0..=20 (as `complete --cfg`).
    #[arg(long, default_value_t = 1.0, value_parser = super::numbers::non_negative_up_to(20.0))]
    pub teacher_cfg: f32,
    /// Guidance distillation instead of score distillation: the student's conditional
    /// prediction regresses onto the frozen --teacher's guided one at W = --teacher-cfg, at
    /// noisy ground truth of the 8 sampling timesteps. --teacher may then be a student (a
    /// guided student becomes a guidance-free one); no auxiliary model, no structural loss.
    #[arg(long)]
    pub guided_regression: bool,
    /// With --guided-regression, the timesteps W applies at, LO..=HI or `all` (as `complete
    /// --guidance-interval`); at the others the student keeps the frozen model's conditional
    /// prediction, so it learns the frozen model sampled with that interval. Default: all.
    #[arg(long, value_name = "LO..=HI", requires = "guided_regression")]
    pub guidance_interval: Option<lidar_mcap::model::GuidanceInterval>,
    /// Start the student from this checkpoint (same configuration as the teacher) instead of
    /// the teacher, e.g. a guidance-free student from the unguided one.
    #[arg(long)]
    pub student_init: Option<PathBuf>,
    /// λ_scene. Range: ≥ 0.
    #[arg(long, default_value_t = 0.5, value_parser = super::numbers::non_negative)]
    pub scene_weight: f32,
    /// λ_point. Range: ≥ 0.
    #[arg(long, default_value_t = 0.01, value_parser = super::numbers::non_negative)]
    pub point_weight: f32,
    /// λ_coverage of the coverage term (not in the paper): every ground-truth point pulls its
    /// nearest student point (the scene-wise term's reverse direction, Huber beyond 1 m), so
    /// the student learns to reach what the scan missed. 0: off. Range: ≥ 0.
    #[arg(long, default_value_t = 0.0, value_parser = super::numbers::non_negative)]
    pub coverage_weight: f32,
    /// Ablation: the KL term alone.
    #[arg(long)]
    pub no_structural: bool,
    /// Ablation: without the scene-wise term.
    #[arg(long)]
    pub no_scene_wise: bool,
    /// Ablation: without the point-wise term.
    #[arg(long)]
    pub no_point_wise: bool,
    /// Key-point selection: random, farthest or curvature.
    #[arg(long, default_value = "curvature")]
    pub keypoints: KeypointMode,
    /// Fraction of ground-truth points drawn as key-point candidates. Range: > 0 and ≤ 1.
    #[arg(long, default_value_t = 0.1, value_parser = super::numbers::fraction)]
    pub keypoint_fraction: f32,
    /// Fraction of candidates kept by curvature. Range: > 0 and ≤ 1.
    #[arg(long, default_value_t = 1.0 / 3.0, value_parser = super::numbers::fraction)]
    pub curvature_keep: f32,
    /// Neighbours of the curvature covariance. Range: 3..=10000.
    // A covariance needs 3 points; each candidate's search costs K log K, and K beyond 10 000
    // (the paper's 180) is no longer local on a 25 000-point lite scene.
    #[arg(long, default_value_t = 180, value_parser = super::numbers::whole::<usize>(3, 10_000))]
    pub curvature_k: usize,
    /// Most key points (default scene_points / 30 of the preset). Range: 1..=100000.
    // 0 would silently turn the point-wise term off (--no-point-wise says that); the term takes
    // O(n²) time: 10^10 pairs at the bound, 17 times lidiff's 6000 key points.
    #[arg(long, value_parser = super::numbers::whole::<usize>(1, 100_000))]
    pub max_keypoints: Option<usize>,
    /// Write a trace MCAP: inputs, /distill/student_points every --trace-every iterations, /distill/losses.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Iterations between two /distill/student_points messages of --trace (the last one is
    /// always written). Range: ≥ 1.
    #[arg(long, default_value_t = 10, value_parser = super::numbers::whole::<usize>(1, u64::MAX))]
    pub trace_every: usize,
}

pub fn run(a: DistillArgs) -> anyhow::Result<()> {
    let teacher_config: ModelConfig = lidar_mcap::model::checkpoint::read_sidecar(&a.teacher)
        .with_context(|| format!("reading teacher {}", a.teacher.display()))?
        .config;
    let pairs = super::train::load_pairs(
        &a.run.inputs.files()?,
        &a.run.topics.scan_topic,
        &a.run.topics.ground_truth_topic,
        &teacher_config,
    )?;
    let defaults = DistillConfig::new(200, PathBuf::new());
    let RunOptions { run, artifacts } = a.run.resolve(defaults.run.clone(), "distill");
    let steps = run.steps;
    let output = artifacts.output.clone();
    let mut config = DistillConfig {
        run,
        artifacts,
        ..defaults
    };
    config.teacher_cfg = a.teacher_cfg;
    config.student_init = a.student_init;
    config.guided_regression = a.guided_regression;
    config.guidance_interval = a.guidance_interval;
    config.scene_weight = a.scene_weight;
    config.point_weight = a.point_weight;
    config.coverage_weight = a.coverage_weight;
    config.structural = !a.no_structural;
    config.scene_wise = !a.no_scene_wise;
    config.point_wise = !a.no_point_wise;
    config.keypoints = a.keypoints;
    config.keypoint_fraction = a.keypoint_fraction;
    config.curvature_keep = a.curvature_keep;
    config.curvature_k = a.curvature_k;
    config.max_keypoints = a.max_keypoints;
    let mut distiller = Distiller::new(&a.teacher, config)?;
    eprintln!(
        "distilling {} on {} scans for {} iterations",
        a.teacher.display(),
        pairs.len(),
        steps
    );
    let pb = super::progress::bar(steps, "distill", "iterations");
    pb.set_position(distiller.completed_steps() as u64);
    let trace = a.trace.as_deref().map(|path| TraceOptions {
        path,
        every: a.trace_every,
    });
    run_distill(&mut distiller, &pairs, trace, &mut |losses| {
        super::progress::report(&pb, losses.step, steps, 10, &losses.to_string());
    })?;
    pb.finish_and_clear();
    eprintln!("wrote student {}", output.display());
    Ok(())
}
