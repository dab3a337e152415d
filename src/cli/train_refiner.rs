use anyhow::Context;
use clap::Args;

use lidar_mcap::mcap_io::records::{CompletionRecord, find_record};
use lidar_mcap::mcap_io::topics::COMPLETION_METADATA;
use lidar_mcap::mcap_io::topics::COMPLETION_POINTS;
use lidar_mcap::model::pipeline::Agreement;
use lidar_mcap::model::{
    DEFAULT_AGREEMENT_VOXEL, DEFAULT_FILL_DISTANCE, Preset, RefinerConfig, RefinerInput,
    RefinerTrainOptions, RunConfig, train_refiner_from,
};
use lidar_mcap::runs::load_refiner_examples;

use super::run_args::RunArgs;

/// Train the refiner (LiDiff's 6× upsampling network) on coarse completions and ground truth.
///
/// Reads every coarse completion (/completion/points of a `complete --no-refine` output, or
/// /completion/coarse of a refined one) with the /velodyne/points scan and /ground_truth/points
/// cloud of the same timestamp, i.e. `complete` outputs of `map` outputs, so the data is made by
/// the existing stages. The loss is the Chamfer distance between the refined scene (6 bounded
/// offsets per coarse point) and the ground truth; Adam with warm-up and cosine decay, z-rotation,
/// flip and scale augmentations. Checkpoints, --resume, the loss CSV and plot work as in `train`.
///
/// Example: lidar-mcap train-refiner sim-1-completed.mcap sim-2-completed.mcap -o refiner.safetensors --steps 2000
#[derive(Debug, Args)]
pub struct TrainRefinerArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Refiner preset: tiny (tests), lite (beside the lite diffusion model), lidiff.
    #[arg(long, default_value = "lite")]
    pub preset: Preset,
    /// Largest offset of a refined point from its coarse point, per axis, metres (tanh bound).
    /// Range: > 0 and ≤ 50 (beyond the 50 m crop an offset leaves the scene).
    #[arg(long, value_parser = super::numbers::positive_up_to(50.0))]
    pub offset_bound: Option<f32>,
    /// Train LiDiff's plain refiner, which sees only the coarse completion (no scan offsets).
    #[arg(long)]
    pub no_scan_context: bool,
    /// Topic of the coarse completions. Default: /completion/coarse where a file has it, else
    /// /completion/points.
    #[arg(long)]
    pub coarse_topic: Option<String>,
    /// What the refiner is trained to refine, as `complete` gives it: the scan's own points
    /// plus the coarse points at least --fill-distance from the scan (anchored, `complete`'s
    /// default), the coarse completion alone (diffusion, `--refiner-input diffusion`; how
    /// models/lite-refiner was trained), or the scan's points only (scan, `--no-diffusion`).
    #[arg(long, value_enum, default_value_t = TrainInputArg::Anchored)]
    pub refiner_input: TrainInputArg,
    /// Anchored input: coarse points at least this far from every scan point fill it, metres.
    /// Range: > 0 and ≤ 50.
    #[arg(long, default_value_t = DEFAULT_FILL_DISTANCE, value_parser = super::numbers::fill_distance)]
    pub fill_distance: f32,
    /// Anchored input: keep the fill as `complete --agreement N` does (the voxels whose
    /// 3 × 3 × 3 block holds points of at least N distinct samples, one centroid each), so the
    /// refiner is trained on what that flag gives it. Each file's completion record says how
    /// many samples its coarse completions pool. Range: 1 to those samples.
    #[arg(long, value_name = "N", value_parser = super::numbers::whole::<usize>(1, lidar_mcap::model::checkpoint::MAX_SAMPLES as u64))]
    pub agreement: Option<usize>,
    /// The voxel of --agreement, metres. Range: 0.01..=1.
    #[arg(long, default_value_t = DEFAULT_AGREEMENT_VOXEL, value_parser = super::numbers::agreement_voxel, requires = "agreement")]
    pub agreement_voxel: f32,
    /// Start from this refiner's weights (same network), with a fresh optimiser and schedule:
    /// fine-tuning. Unlike --resume, the run's step count starts at 0.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<std::path::PathBuf>,
}

/// The refiner inputs a refiner can be trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainInputArg {
    Anchored,
    Diffusion,
    Scan,
}

pub fn run(a: TrainRefinerArgs) -> anyhow::Result<()> {
    let mut config = RefinerConfig::preset(a.preset);
    if let Some(bound) = a.offset_bound {
        config.offset_bound = bound;
    }
    config.scan_context = !a.no_scan_context;
    config.validate()?;
    let files = a.run.inputs.files()?;
    let agreement = a.agreement.map(|min_samples| Agreement {
        min_samples,
        voxel: a.agreement_voxel,
    });
    if agreement.is_some() && a.refiner_input != TrainInputArg::Anchored {
        clap::Error::raw(
            clap::error::ErrorKind::ArgumentConflict,
            "--agreement composes the anchored input's fill: it cannot go with --refiner-input diffusion or scan\n",
        )
        .exit();
    }
    let input = match a.refiner_input {
        TrainInputArg::Diffusion => RefinerInput::Diffusion,
        TrainInputArg::Anchored => RefinerInput::Anchored {
            fill_distance: a.fill_distance,
            fill_max_distance: None,
            agreement,
        },
        TrainInputArg::Scan => RefinerInput::Scan,
    };
    let mut examples = Vec::new();
    let load = super::progress::bar(files.len(), "loading", "files");
    for path in &files {
        let coarse_topic = match &a.coarse_topic {
            Some(topic) => topic.clone(),
            None => coarse_topic_of(path),
        };
        let samples = match agreement {
            Some(_) => samples_of(path)?,
            None => 1,
        };
        let left = load_refiner_examples(
            path,
            &coarse_topic,
            &a.run.topics.scan_topic,
            &a.run.topics.ground_truth_topic,
            &config,
            input,
            samples,
            &mut examples,
        )
        .with_context(|| format!("reading refiner examples from {}", path.display()))?;
        if left > 0 {
            eprintln!(
                "{}: {left} completions have no scan or ground truth and are not used",
                path.display()
            );
        }
        load.inc(1);
    }
    load.finish_and_clear();
    let options: RefinerTrainOptions = a.run.resolve(RunConfig::refiner(2000), "loss");
    let mut bar = super::progress::TrainingBar::announce(
        "train-refiner",
        &format!("refiner preset {}", config.preset),
        &format!("{} completions", examples.len()),
        files.len(),
        options.run.steps,
        25,
    );
    let summary = train_refiner_from(
        &config,
        &examples,
        &options,
        a.init.as_deref(),
        Some(&input.flags()),
        &mut |row| {
            let detail = format!(
                "(→gt {:.4}, gt→ {:.4}) lr {:.1e} {:.2} s/step",
                row.to_ground_truth, row.from_ground_truth, row.learning_rate, row.seconds
            );
            bar.update(row.step, "CD", row.chamfer, &detail);
        },
    )?;
    bar.finish();
    eprintln!(
        "trained refiner steps {}..{}: CD {:.4} → {:.4} m, {:.2} s/step, {:.0} s in total; wrote {}",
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

/// How many diffusion samples the coarse completions of a `complete` output pool, from its
/// completion record: `--agreement` splits them by sample.
fn samples_of(path: &std::path::Path) -> anyhow::Result<usize> {
    let metadata = lidar_mcap::mcap_io::summary::read_metadata(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let record: CompletionRecord = find_record(&metadata, path)?.with_context(|| {
        format!(
            "{}: --agreement needs the {COMPLETION_METADATA} record of a `complete` output \
             (it says how many samples each completion pools)",
            path.display()
        )
    })?;
    record.samples.with_context(|| {
        format!(
            "{}: its completions were not made by the diffusion (no samples in its \
             {COMPLETION_METADATA} record)",
            path.display()
        )
    })
}

/// The coarse completions of a `complete` output: /completion/coarse when it was refined.
fn coarse_topic_of(path: &std::path::Path) -> String {
    use lidar_mcap::mcap_io::topics::COMPLETION_COARSE_POINTS;
    let refined = lidar_mcap::mcap_io::summary::summarize(path)
        .map(|s| {
            s.channels
                .iter()
                .any(|c| c.topic == COMPLETION_COARSE_POINTS)
        })
        .unwrap_or(false);
    if refined {
        COMPLETION_COARSE_POINTS
    } else {
        COMPLETION_POINTS
    }
    .to_string()
}
