use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use lidar_mcap::map::MapConfig;
use lidar_mcap::mcap_io::CloudEncoding;
use lidar_mcap::mcap_io::topics::SCAN_POINTS;
use lidar_mcap::model::occupancy::FillSettings;
use lidar_mcap::model::pipeline::OccupancyStage;
use lidar_mcap::model::{
    Agreement, DEFAULT_AGREEMENT_VOXEL, DEFAULT_FILL_DISTANCE, DEFAULT_FREE_SPACE_MARGIN,
    DEFAULT_SURFACE_CELL, RefinerInput, Solver,
};
use lidar_mcap::stages::complete::{
    AccumulateOptions, CompleteOptions, NamedModel, NamedOccupancy, NamedRefiner, run_complete,
};
use lidar_mcap::stages::shard::ScanRange;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SolverArg {
    /// DPM-Solver++(2M) on the reverse SDE (LiDiff's sampler).
    Sde,
    /// Deterministic DPM-Solver++(2M) on the probability-flow ODE.
    Ode,
}

/// Complete every scan of an MCAP file into a dense scene.
///
/// Copies every input record unchanged (schemas, channels, messages with their times and
/// sequence numbers, attachments, metadata) and adds /completion/points per scan (same frame and
/// timestamp as the scan, red/green/blue by height) and a "lidar-mcap.completion" metadata record
/// (model name and sha256, preset, steps, CFG weight, seed; timing with --record-timing).
/// Without --model the model compiled into the binary is used: the distilled lite student
/// (models/lite-student.safetensors), sampled with 8 steps and w = 2 unless told otherwise.
/// The refiner (6 points per input point; the embedded models/lite-refiner-anchored.safetensors
/// or --refiner) then makes /completion/points, and /completion/coarse carries the diffusion
/// output. --no-refine writes the diffusion output on /completion/points and no coarse channel.
///
/// The refiner's input is, by default, the scan's own points (farthest-point sampled to the
/// refiner's coarse_points) plus the diffusion's points at least --fill-distance from every scan
/// point: the sensor's points where it saw, the diffusion where it did not. The refined scene
/// then also holds the scan's own points, as measured (--no-scan-points leaves them out).
/// --refiner-input diffusion refines the diffusion output alone (LiDiff). --no-diffusion runs
/// the refiner on the scan's points only: the baseline the diffusion has to beat.
///
/// ROS 2 logs work the same: scans may be sensor_msgs/msg/PointCloud2 (CDR), and the new
/// channels then are too (--output-encoding to choose). --accumulate also moves every
/// completion into the world frame (ingest's /tf, or a ROS 2 log's tf2 tree from
/// --world-frame) and writes the drive's voxel map of them on /completion/map.
///
/// Example: lidar-mcap complete 00-map.mcap 00-completed.mcap --steps 8 --seed 0
#[derive(Debug, Args)]
pub struct CompleteArgs {
    /// Input MCAP with foxglove.PointCloud or sensor_msgs/msg/PointCloud2 scans.
    pub input: PathBuf,
    /// Output MCAP.
    pub output: PathBuf,
    /// Topic of the scans to complete.
    #[arg(long, default_value = SCAN_POINTS)]
    pub topic: String,
    /// A teacher or student checkpoint (X.safetensors with its X.json sidecar).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The baseline without diffusion: the refiner runs on the scan's own points (the crop,
    /// farthest-point sampled to the refiner's coarse_points). No /completion/coarse.
    #[arg(long, conflicts_with_all = ["no_refine", "model", "steps", "cfg", "guidance_interval", "samples", "solver", "refiner_input", "fill_distance", "fill_max_distance", "agreement", "occupancy", "no_occupancy", "occupancy_threshold", "occupancy_clearance", "occupancy_prune_threshold", "occupancy_prune_distance"])]
    pub no_diffusion: bool,
    /// What the refiner is given: the scan's points plus the diffusion's where the scan has
    /// none (anchored), or the diffusion's scene alone (diffusion, as LiDiff).
    #[arg(long, value_enum, default_value_t = RefinerInputArg::Anchored)]
    pub refiner_input: RefinerInputArg,
    /// Anchored input: diffusion points at least this far from every scan point fill it,
    /// metres. Range: > 0 and ≤ 50.
    #[arg(long, default_value_t = DEFAULT_FILL_DISTANCE, value_parser = super::numbers::fill_distance)]
    pub fill_distance: f32,
    /// Anchored input: fill only with diffusion points closer than this to some scan point,
    /// metres (by default every point past --fill-distance fills). Nearer fill is more often
    /// confirmed where the ground truth covers little beyond the scan (docs/model.md, "Filling
    /// near the scan"). Range: above --fill-distance and at most 50.
    #[arg(long, value_parser = super::numbers::fill_distance)]
    pub fill_max_distance: Option<f32>,
    /// Leave the scan's own points out of /completion/points: only the refined points. By
    /// default the refined scene also holds the scan's points (cropped), exactly as measured.
    #[arg(long, conflicts_with = "no_refine")]
    pub no_scan_points: bool,
    /// Remove the refined points that lie in space the scan's beams passed through: a point with
    /// the beams just above and below it (in elevation, in its 0.4° azimuth column; a beam
    /// reaches as far as the nearest of its returns there) both reaching more than this many
    /// metres farther. Occluded points and points between beams
    /// that stopped at them are kept. Range: ≥ 0 and ≤ 50.
    #[arg(long, default_value_t = DEFAULT_FREE_SPACE_MARGIN, value_parser = super::numbers::free_space_margin, conflicts_with = "no_refine")]
    pub free_space_margin: f32,
    /// Independent diffusion samples per scan, their points pooled into the coarse scene (and
    /// so into the refiner's input): each sample puts its points elsewhere around the
    /// surfaces, so more samples cover more of what the sensor missed, at one diffusion's time
    /// each. Default: the model's (its sidecar's `default_samples`, chosen on validation drives:
    /// 2 for the embedded student; 1 when absent). Range: 1..=16.
    #[arg(long, value_parser = super::numbers::whole::<usize>(1, lidar_mcap::model::checkpoint::MAX_SAMPLES as u64))]
    pub samples: Option<usize>,
    /// Anchored input: bin the diffusion's fill into voxels of --agreement-voxel metres, keep a
    /// voxel only where its 3 × 3 × 3 block holds points of at least N distinct --samples, and
    /// give the refiner one point per kept voxel. A surface that is there is drawn by most
    /// samples, a stray by one: the fill's own precision rises. 1 keeps every fill voxel,
    /// once. Off by default (docs/agreement.md).
    /// Range: 1 to the samples pooled.
    #[arg(long, value_name = "N", value_parser = super::numbers::whole::<usize>(1, lidar_mcap::model::checkpoint::MAX_SAMPLES as u64), conflicts_with = "no_refine")]
    pub agreement: Option<usize>,
    /// The voxel of --agreement, metres (the refiner's own 0.1 m by default). Range: 0.01..=1.
    #[arg(long, default_value_t = DEFAULT_AGREEMENT_VOXEL, value_parser = super::numbers::agreement_voxel, requires = "agreement")]
    pub agreement_voxel: f32,
    /// Keep every refined point, including those in the scan's free space.
    #[arg(long, conflicts_with_all = ["no_refine", "free_space_margin"])]
    pub keep_free_space: bool,
    /// Move each refined point onto the plane of the completion around it (the points of the
    /// 3 × 3 × 3 cells of this many metres around it, the scan's included), where those points
    /// lie on a plane and the point is within 1.5 cells of it: the refiner's few-centimetre
    /// scatter across the surfaces goes, vegetation and edges stay. The scan's own points are
    /// not moved. Range: > 0 and ≤ 1.
    #[arg(long, default_value_t = DEFAULT_SURFACE_CELL, value_parser = super::numbers::surface_cell, conflicts_with = "no_refine")]
    pub surface_cell: f32,
    /// Leave the refined points where the refiner put them (no surface projection).
    #[arg(long, conflicts_with_all = ["no_refine", "surface_cell"])]
    pub no_surface_projection: bool,
    /// An occupancy network (from `train-occupancy`). Default: the embedded one
    /// (models/lite-occupancy.safetensors). After the refiner, it adds points where the scene
    /// holds surfaces beyond the diffusion's reach: four per 0.4 m cell and 0.4 m slice whose
    /// probability passes --occupancy-threshold, where the completion has no point within
    /// --occupancy-clearance, after removing the completed points it is sure are in empty
    /// space (--occupancy-prune-threshold; docs/occupancy.md).
    #[arg(long, conflicts_with = "no_refine")]
    pub occupancy: Option<PathBuf>,
    /// Leave the occupancy stage out: the refined scene as the refiner, carving and projection
    /// leave it.
    #[arg(long, conflicts_with_all = ["no_refine", "occupancy", "occupancy_threshold", "occupancy_clearance", "occupancy_prune_threshold", "occupancy_prune_distance"])]
    pub no_occupancy: bool,
    /// Fill a slice of a cell whose probability is above this. Default: the network's sidecar
    /// (0.6 for the embedded one, chosen on the validation drives). Range: (0, 1).
    #[arg(long, value_parser = super::numbers::open_unit, conflicts_with = "no_refine")]
    pub occupancy_threshold: Option<f32>,
    /// Drop an occupancy point when the completion has a point within this many metres.
    /// Default: the network's sidecar (0.5 m for the embedded one). Range: 0..=10.
    #[arg(long, value_parser = super::numbers::non_negative_up_to(10.0), conflicts_with = "no_refine")]
    pub occupancy_clearance: Option<f32>,
    /// Before the fill, remove a completed point in a crop slice whose probability is below
    /// this and that lies farther than --occupancy-prune-distance from the scan: where the
    /// network is sure the scene is empty. 0 removes none. Default: the network's sidecar
    /// (0.005 for the embedded one, chosen on the validation drives). Range: [0, 1), and
    /// below the fill's threshold.
    #[arg(long, value_parser = super::numbers::unit_below_one, conflicts_with = "no_refine")]
    pub occupancy_prune_threshold: Option<f32>,
    /// The distance from the scan within which --occupancy-prune-threshold removes nothing.
    /// Default: the network's sidecar (0.2 m for the embedded one). Range: 0..=10.
    #[arg(long, value_parser = super::numbers::non_negative_up_to(10.0), conflicts_with = "no_refine")]
    pub occupancy_prune_distance: Option<f32>,
    /// A refiner checkpoint (from `train-refiner`). Default: the embedded refiner.
    #[arg(long, conflicts_with = "no_refine")]
    pub refiner: Option<PathBuf>,
    /// Write the diffusion model's output on /completion/points, unrefined (all --samples of it,
    /// pooled: 2 × 25,000 points for the embedded student; --samples 1 for one sample).
    #[arg(long)]
    pub no_refine: bool,
    /// Sampling steps: 1, 2, 4 or 8 for a student (the paper's schedules); any count for a teacher.
    /// Default: the model's sidecar `default_steps` (4 for the embedded student, chosen with its 2
    /// samples on validation drives), else 8 for a student and 50 for a teacher. Range: 1..=100000 (and at most the model's
    /// diffusion steps, 1000 for every preset: checked when the model is loaded).
    #[arg(long, value_parser = super::numbers::whole::<usize>(1, lidar_mcap::model::config::MAX_DIFFUSION_STEPS as u64))]
    pub steps: Option<usize>,
    /// Classifier-free guidance weight w in ε_u + w·(ε_c − ε_u), at the steps inside
    /// --guidance-interval (the embedded student's: t ≤ 375, so none of its 1 or 2 steps); 1
    /// disables guidance.
    /// Default: 4 for a teacher (best of 2-5 on held-out scans), 2 for a student (best of 1-4 on
    /// validation scans), 1 for a guidance-free student (its sidecar records the teacher_cfg it
    /// was distilled with). Range: 0..=20.
    // Past a few the guided noise leaves the scene: at w = 20 the lite student's CD is 10× that
    // at 2, at 100 it is 39 m, and at 1e30 it writes points 1e29 m away.
    #[arg(long, value_parser = super::numbers::non_negative_up_to(20.0))]
    pub cfg: Option<f32>,
    /// The timesteps --cfg applies at, LO..=HI (both included) or `all`; the other steps run one
    /// conditioned forward (w = 1), so each step outside it costs half. Default: the model's
    /// (its sidecar's `guidance_interval`, chosen on validation drives; `all` when absent).
    /// Range: 0 ≤ LO ≤ HI.
    #[arg(long, value_name = "LO..=HI")]
    pub guidance_interval: Option<lidar_mcap::model::GuidanceInterval>,
    /// Seed of the sampler; a scan's seed is this plus its index (wrapping). Range: any u64.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = SolverArg::Sde)]
    pub solver: SolverArg,
    /// Complete only the first N scans (the others are still copied), e.g. for a quick look.
    /// Range: ≥ 1.
    #[arg(long, value_parser = super::numbers::whole::<usize>(1, u64::MAX))]
    pub limit: Option<usize>,
    /// Complete only the scans with index A ≤ i < B on --topic (file order; `A..` to the end).
    /// A scan's seed is --seed plus its index, so any split gives the unsharded run's messages.
    #[arg(long, value_name = "A..B")]
    pub scans: Option<ScanRange>,
    /// Write only the channels this stage adds, their schemas and the completion record, plus a
    /// lidar-mcap.shard record (the input's summary hash and the scan range): a shard for
    /// `lidar-mcap merge`. No copy of the input.
    #[arg(long, conflicts_with = "accumulate")]
    pub new_channels_only: bool,
    /// Record seconds per scan in the lidar-mcap.completion metadata (what `eval --plot-runs`
    /// reads). Off by default so that the same input and seed give byte-identical files.
    #[arg(long)]
    pub record_timing: bool,
    /// Encoding of the new cloud channels. Default: the scans' own (ros2 for a ROS 2 log).
    #[arg(long, value_enum)]
    pub output_encoding: Option<EncodingArg>,
    /// Also accumulate every completion, in the world frame, into one voxel map (the one `map`
    /// builds) written on /completion/map at the end. Memory grows with the map, not the drive.
    #[arg(long)]
    pub accumulate: bool,
    /// Voxel size of /completion/map, metres. Range: ≥ 0.001.
    #[arg(long, default_value_t = 0.1, requires = "accumulate", value_parser = super::numbers::voxel)]
    pub map_voxel_size: f32,
    /// Keep a voxel of /completion/map when at least this share of the completions whose range
    /// covers it put a point in it (0 keeps every voxel any completion reached). Range: 0..=1.
    #[arg(long, default_value_t = lidar_mcap::stages::accumulate::DEFAULT_MIN_FRACTION, requires = "accumulate", value_parser = super::numbers::share)]
    pub map_min_fraction: f32,
    #[command(flatten)]
    pub world: super::map::WorldFrameArg,
}

/// What the refiner is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RefinerInputArg {
    /// The scan's own points, and the diffusion's points where the scan has none.
    Anchored,
    /// The diffusion model's scene alone (LiDiff).
    Diffusion,
}

/// The encodings a cloud channel can take.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum EncodingArg {
    /// foxglove.PointCloud (protobuf), what `ingest` writes.
    Protobuf,
    /// sensor_msgs/msg/PointCloud2 (CDR), for ROS 2 tools (`ros2 bag play`, RViz).
    Ros2,
}

pub fn run(a: CompleteArgs) -> anyhow::Result<()> {
    if let Some(limit) = a.fill_max_distance
        && limit <= a.fill_distance
    {
        clap::Error::raw(
            clap::error::ErrorKind::ValueValidation,
            format!(
                "--fill-max-distance {limit} must be above --fill-distance {}: nothing would fill\n",
                a.fill_distance
            ),
        )
        .exit();
    }
    if let (Some(n), Some(samples)) = (a.agreement, a.samples)
        && n > samples
    {
        clap::Error::raw(
            clap::error::ErrorKind::ValueValidation,
            format!("--agreement {n} asks more samples to agree than --samples {samples} pools\n"),
        )
        .exit();
    }
    if a.agreement.is_some() && a.refiner_input != RefinerInputArg::Anchored {
        clap::Error::raw(
            clap::error::ErrorKind::ArgumentConflict,
            "--agreement composes the anchored input's fill: it cannot go with --refiner-input diffusion\n",
        )
        .exit();
    }
    let model = match (&a.model, a.no_diffusion) {
        (_, true) => None,
        (Some(path), false) => Some(NamedModel::load(path).with_context(|| format!("loading model {}", path.display()))?),
        (None, false) => Some(NamedModel::embedded()?.ok_or_else(|| {
            anyhow::anyhow!("this binary was built without an embedded model (models/lite-*.safetensors); pass --model")
        })?),
    };
    let refiner = match (&a.refiner, a.no_refine) {
        (_, true) => None,
        (Some(path), false) => Some(
            NamedRefiner::load(path)
                .with_context(|| format!("loading refiner {}", path.display()))?,
        ),
        (None, false) => {
            let embedded = NamedRefiner::embedded()?;
            if embedded.is_none() {
                anyhow::ensure!(
                    !a.no_diffusion,
                    "--no-diffusion needs a refiner, and this binary has none embedded: pass --refiner"
                );
                anyhow::ensure!(
                    a.agreement.is_none(),
                    "--agreement composes the refiner's input, and this binary has no refiner embedded: pass --refiner"
                );
                eprintln!(
                    "note: this binary has no embedded refiner (models/lite-refiner-anchored or lite-refiner); \
                     writing the coarse completion (pass --refiner to refine)"
                );
            }
            embedded
        }
    };
    let occupancy = match (
        &a.occupancy,
        a.no_occupancy || !OccupancyStage::runs_with(!a.no_diffusion, refiner.is_some()),
    ) {
        (_, true) => None,
        (Some(path), false) => Some(
            NamedOccupancy::load(path)
                .with_context(|| format!("loading occupancy network {}", path.display()))?,
        ),
        (None, false) => NamedOccupancy::embedded()?,
    };
    let fill = occupancy.as_ref().map(|o| {
        let default = o.model.sidecar().fill;
        FillSettings {
            threshold: a.occupancy_threshold.unwrap_or(default.threshold),
            clearance: a.occupancy_clearance.unwrap_or(default.clearance),
            prune_threshold: a
                .occupancy_prune_threshold
                .unwrap_or(default.prune_threshold),
            prune_distance: a.occupancy_prune_distance.unwrap_or(default.prune_distance),
        }
    });
    warn_if_unguided(model.as_ref(), &a);
    let options = CompleteOptions {
        topic: a.topic,
        steps: a.steps,
        cfg_weight: a.cfg,
        guidance_interval: a.guidance_interval,
        seed: a.seed,
        solver: match a.solver {
            SolverArg::Sde => Solver::DpmSolverPp2MSde,
            SolverArg::Ode => Solver::DpmSolverPp2M,
        },
        limit: a.limit,
        scans: a.scans,
        new_channels_only: a.new_channels_only,
        record_timing: a.record_timing,
        output_encoding: a.output_encoding.map(|e| match e {
            EncodingArg::Protobuf => CloudEncoding::Protobuf,
            EncodingArg::Ros2 => CloudEncoding::Ros2,
        }),
        accumulate: a.accumulate.then(|| AccumulateOptions {
            config: MapConfig {
                voxel_size: a.map_voxel_size,
                ..MapConfig::default()
            },
            min_fraction: a.map_min_fraction,
            ..Default::default()
        }),
        world_frame: a.world.world_frame,
        refiner_input: match (a.no_diffusion, a.refiner_input) {
            (true, _) => RefinerInput::Scan,
            (false, RefinerInputArg::Diffusion) => RefinerInput::Diffusion,
            (false, RefinerInputArg::Anchored) => RefinerInput::Anchored {
                fill_distance: a.fill_distance,
                fill_max_distance: a.fill_max_distance,
                agreement: a.agreement.map(|min_samples| Agreement {
                    min_samples,
                    voxel: a.agreement_voxel,
                }),
            },
        },
        keep_scan: !a.no_scan_points,
        free_space_margin: (!a.keep_free_space).then_some(a.free_space_margin),
        samples: a.samples,
        surface_cell: (!a.no_surface_projection).then_some(a.surface_cell),
        ..Default::default()
    };
    note_if_trained_on_another_input(refiner.as_ref(), options.refiner_input);
    let pb = super::progress::bar(0, "complete", "scans");
    let summary = run_complete(
        &a.input,
        &a.output,
        model.as_ref(),
        refiner.as_ref(),
        occupancy.as_ref().zip(fill),
        &options,
        &mut |p| {
            pb.set_length(p.total.max(p.done) as u64);
            pb.set_position(p.done as u64);
            pb.set_message(format!("{:.2} s/scan", p.seconds));
        },
    )
    .with_context(|| {
        format!(
            "complete {} → {} failed; no output written",
            a.input.display(),
            a.output.display()
        )
    })?;
    pb.finish_and_clear();
    eprintln!(
        "completed {} scans with {}{}: {:.2} s/scan median, {:.1} s total; wrote {} ({:.2} MB)",
        summary.scans,
        match &model {
            Some(m) => format!(
                "{} ({} steps, {} sample{}, cfg {} at {} of the steps)",
                m.name,
                summary.steps,
                summary.samples,
                if summary.samples == 1 { "" } else { "s" },
                summary.cfg_weight,
                summary.guided_steps
            ),
            None => "no diffusion (the scan's own points)".into(),
        },
        refiner
            .as_ref()
            .map(|r| format!(" + refiner {}", r.name))
            .unwrap_or_default(),
        summary.seconds_per_scan_median,
        summary.seconds,
        a.output.display(),
        summary.output_bytes as f64 / 1e6
    );
    if let Some(points) = summary.map_points {
        eprintln!("/completion/map: {points} points");
    }
    if summary.dropped_non_finite_points > 0 {
        eprintln!(
            "dropped {} points with a non-finite coordinate (is_dense: false clouds)",
            summary.dropped_non_finite_points
        );
    }
    Ok(())
}

/// A refiner refines best what it was trained on; its sidecar says what that was (refiners
/// that predate the record say nothing).
fn note_if_trained_on_another_input(refiner: Option<&NamedRefiner>, input: RefinerInput) {
    let Some(refiner) = refiner else { return };
    let Some(trained) = refiner.model.sidecar().trained_on.as_deref() else {
        return;
    };
    let given = input.flags();
    if trained != given {
        eprintln!(
            "note: refiner {} was trained on the input of `{trained}`; this run gives it that of `{given}`",
            refiner.name
        );
    }
}

/// A `--cfg` the guidance interval leaves no step for would be silently ignored: say so.
fn warn_if_unguided(model: Option<&NamedModel>, a: &CompleteArgs) {
    let (Some(model), Some(w)) = (model, a.cfg) else {
        return;
    };
    // Invalid steps are the stage's to report, with its context.
    let Ok(sampling) = model.model.sample_options(
        a.steps,
        Some(w),
        a.guidance_interval,
        a.seed,
        Solver::default(),
    ) else {
        return;
    };
    if w != 1.0 && sampling.guided_steps() == 0 {
        eprintln!(
            "note: --cfg {w} applies only at the timesteps in the guidance interval {}, and none of the steps ({}) is in it, so every step samples at w = 1; --guidance-interval all guides every step",
            sampling.guidance_interval,
            sampling
                .timesteps
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
}
