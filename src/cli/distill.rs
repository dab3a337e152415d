use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use lidar_mcap::model::{DistillConfig, Distiller, KeypointMode, ModelConfig};
use lidar_mcap::stages::distill::{TraceOptions, run_distill};
use lidar_mcap::stages::pairs::load_training_pairs;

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
    /// MCAP files with scans and ground truth (outputs of `lidar-mcap map`).
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// The teacher checkpoint.
    #[arg(long)]
    pub teacher: PathBuf,
    /// Output student weights (.safetensors; X.json, X.auxiliary.safetensors, X.distill.json beside it).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Iterations.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// SGD learning rate. The default is the paper's 3e-5; the shipped lite student used 3e-3:
    /// progress went with lr × iterations (1e-3 for 150 iterations ≈ 3e-3 for 50), so 3e-5
    /// needs about 100× the iterations at this scale.
    #[arg(long, default_value_t = 3e-5)]
    pub learning_rate: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// λ_scene.
    #[arg(long, default_value_t = 0.5)]
    pub scene_weight: f32,
    /// λ_point.
    #[arg(long, default_value_t = 0.01)]
    pub point_weight: f32,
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
    /// Fraction of ground-truth points drawn as key-point candidates.
    #[arg(long, default_value_t = 0.1)]
    pub keypoint_fraction: f32,
    /// Fraction of candidates kept by curvature.
    #[arg(long, default_value_t = 1.0 / 3.0)]
    pub curvature_keep: f32,
    /// Neighbours of the curvature covariance.
    #[arg(long, default_value_t = 180)]
    pub curvature_k: usize,
    /// Most key points (default scene_points / 30 of the preset).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: usize,
    /// Continue from this student checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Loss log (default X.distill.csv next to the output).
    #[arg(long)]
    pub loss_csv: Option<PathBuf>,
    /// Loss plot (default X.distill.png).
    #[arg(long)]
    pub loss_plot: Option<PathBuf>,
    /// Write a trace MCAP: inputs, /distill/student_points every --trace-every iterations, /distill/losses.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    #[arg(long, default_value_t = 10)]
    pub trace_every: usize,
}

pub fn run(a: DistillArgs) -> anyhow::Result<()> {
    let teacher_config: ModelConfig = lidar_mcap::model::checkpoint::read_sidecar(&a.teacher)
        .with_context(|| format!("reading teacher {}", a.teacher.display()))?
        .config;
    let mut pairs = Vec::new();
    for path in &a.inputs {
        load_training_pairs(
            path,
            "/velodyne/points",
            "/ground_truth/points",
            &teacher_config,
            &mut pairs,
        )
        .with_context(|| format!("reading scans and ground truth from {}", path.display()))?;
    }
    anyhow::ensure!(
        !pairs.is_empty(),
        "no scan / ground-truth pairs in the inputs"
    );
    let mut config = DistillConfig::new(a.steps, a.output.clone());
    config.learning_rate = a.learning_rate;
    config.seed = a.seed;
    config.scene_weight = a.scene_weight;
    config.point_weight = a.point_weight;
    config.structural = !a.no_structural;
    config.scene_wise = !a.no_scene_wise;
    config.point_wise = !a.no_point_wise;
    config.keypoints = a.keypoints;
    config.keypoint_fraction = a.keypoint_fraction;
    config.curvature_keep = a.curvature_keep;
    config.curvature_k = a.curvature_k;
    config.max_keypoints = a.max_keypoints;
    config.checkpoint_every = a.checkpoint_every;
    config.resume = a.resume.clone();
    config.loss_csv = Some(
        a.loss_csv
            .clone()
            .unwrap_or_else(|| a.output.with_extension("distill.csv")),
    );
    config.loss_plot = Some(
        a.loss_plot
            .clone()
            .unwrap_or_else(|| a.output.with_extension("distill.png")),
    );
    let mut distiller = Distiller::new(&a.teacher, config)?;
    eprintln!(
        "distilling {} on {} scans for {} iterations",
        a.teacher.display(),
        pairs.len(),
        a.steps
    );
    let pb = super::progress::bar(a.steps, "distill", "iterations");
    pb.set_position(distiller.completed_steps() as u64);
    let trace = a.trace.as_deref().map(|path| TraceOptions {
        path,
        every: a.trace_every,
    });
    run_distill(&mut distiller, &pairs, trace, &mut |losses| {
        pb.set_position(losses.step as u64);
        pb.set_message(losses.to_string());
        if pb.is_hidden() && (losses.step % 10 == 0 || losses.step == a.steps) {
            eprintln!("iteration {}/{}: {losses}", losses.step, a.steps);
        }
    })?;
    pb.finish_and_clear();
    eprintln!("wrote student {}", a.output.display());
    Ok(())
}
