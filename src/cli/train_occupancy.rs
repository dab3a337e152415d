use clap::Args;

use lidar_mcap::model::RunConfig;
use lidar_mcap::model::occupancy::{FillSettings, OccupancyConfig};
use lidar_mcap::model::training::occupancy::{OccupancyExamples, train_occupancy};
use lidar_mcap::runs::load_occupancy_examples;

use super::run_args::RunArgs;

/// Train the occupancy stage: where the scene holds surfaces beyond the diffusion's reach.
///
/// Reads every /velodyne/points scan and the /ground_truth/points cloud with the same timestamp
/// (written by `lidar-mcap map`), samples --cells-per-scan cells of each scan's crop on a
/// bird's-eye grid (0.4 m cells, 20 slices of 0.4 m from z = -4 m), and trains a small network
/// to give each slice of a cell the probability that the ground truth holds a point there and
/// those points' height, from the scan's columns, their surroundings at five scales and how far
/// each cell lies behind the first return in its direction. `complete` adds points where the
/// probability passes --threshold (written into the sidecar as the default). Checkpoints,
/// --resume, the loss CSV and plot work as in `train`.
///
/// Example: lidar-mcap train-occupancy sim-1-map.mcap sim-2-map.mcap -o occupancy.safetensors --steps 16000
#[derive(Debug, Args)]
pub struct TrainOccupancyArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Cells sampled from each scan's crop. Range: 1..=1000000.
    #[arg(long, default_value_t = 3000, value_parser = super::numbers::whole::<usize>(1, 1_000_000))]
    pub cells_per_scan: usize,
    /// Cells per optimiser step. Range: 1..=65536.
    #[arg(long, default_value_t = 1024, value_parser = super::numbers::whole::<usize>(1, 65_536))]
    pub batch: usize,
    /// Width of the two hidden layers. Range: 1..=4096.
    #[arg(long, default_value_t = 128, value_parser = super::numbers::whole::<usize>(1, 4096))]
    pub hidden: usize,
    /// The fill threshold written into the sidecar, `complete`'s default: a slice whose
    /// probability is above it is filled. Range: (0, 1).
    #[arg(long, default_value_t = 0.6, value_parser = super::numbers::open_unit)]
    pub threshold: f32,
    /// The fill clearance written into the sidecar: a filled point is dropped when the
    /// completion has a point within this many metres. Range: 0..=10.
    #[arg(long, default_value_t = 0.5, value_parser = super::numbers::non_negative_up_to(10.0))]
    pub clearance: f32,
    /// The prune written into the sidecar: `complete` removes a completed point in a crop
    /// slice whose probability is below this, farther than --prune-distance from the scan.
    /// 0 removes none. Range: [0, --threshold).
    #[arg(long, default_value_t = 0.005, value_parser = super::numbers::unit_below_one)]
    pub prune_threshold: f32,
    /// The prune's distance from the scan, metres. Range: 0..=10.
    #[arg(long, default_value_t = 0.2, value_parser = super::numbers::non_negative_up_to(10.0))]
    pub prune_distance: f32,
}

pub fn run(a: TrainOccupancyArgs) -> anyhow::Result<()> {
    let config = OccupancyConfig {
        hidden: a.hidden,
        ..OccupancyConfig::default()
    };
    let fill = FillSettings {
        threshold: a.threshold,
        clearance: a.clearance,
        prune_threshold: a.prune_threshold,
        prune_distance: a.prune_distance,
    };
    fill.validate()?;
    let files = a.run.inputs.files()?;
    let (scan_topic, ground_truth_topic) =
        (&a.run.topics.scan_topic, &a.run.topics.ground_truth_topic);
    let mut examples = OccupancyExamples::default();
    super::run_args::read_pairs_of(&files, "occupancy examples", |path| {
        load_occupancy_examples(
            path,
            scan_topic,
            ground_truth_topic,
            &config,
            a.cells_per_scan,
            a.run.seed,
            &mut examples,
        )
    })?;
    let scans = examples.scans;
    anyhow::ensure!(
        scans > 0,
        "no {scan_topic} / {ground_truth_topic} pairs in the inputs"
    );
    let cells = examples.occupied.len() / config.slices;
    let options = a.run.resolve(RunConfig::occupancy(16_000), "loss");
    let mut bar = super::progress::TrainingBar::announce(
        "train-occupancy",
        "occupancy network",
        &format!("{cells} cells of {scans} scans"),
        files.len(),
        options.run.steps,
        25,
    );
    let summary = train_occupancy(&config, &examples, a.batch, fill, &options, &mut |row| {
        let detail = format!(
            "(cross-entropy {:.4}, height {:.4}) lr {:.1e} {:.3} s/step",
            row.cross_entropy, row.height, row.learning_rate, row.seconds
        );
        bar.update(row.step, "loss", row.loss, &detail);
    })?;
    bar.finish();
    eprintln!(
        "trained occupancy network steps {}..{}: loss {:.4} → {:.4}, {:.3} s/step, {:.0} s in total; wrote {}",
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
