use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use lidar_mcap::map::{MapConfig, VoxelMode};
use lidar_mcap::mcap_io::McapOptions;
use lidar_mcap::mcap_io::topics::SCAN_POINTS;
use lidar_mcap::stages::map::{MapProgress, MapStageOptions, run_map};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum VoxelModeArg {
    /// Keep the first point of each voxel (LiDiff / MinkowskiEngine).
    First,
    /// Keep the centroid of each voxel (Open3D voxel_down_sample).
    Centroid,
}

/// Build the static ground-truth map and per-scan ground truth (LiDiff's recipe).
///
/// Pass 1 aggregates every scan into a voxel map in the world frame: labels masked to 16 bits and
/// kept where 1 < label < 252 (drops unlabeled, outlier and moving classes), points within
/// --min-range of the sensor dropped, one point per --voxel-size voxel. Without labels (KITTI-360)
/// all points are kept; --min-scans K then drops voxels seen in fewer than K scans (moving things).
/// Pass 2 copies every input record and adds, per scan, /ground_truth/points (frame "velodyne",
/// same timestamp): map points within --radius of the sensor, z > --min-z, in the 10 m cells the
/// scan occupies; then /map/points (frame "world") and a "lidar-mcap.map" metadata record.
///
/// A ROS 2 log works too: sensor_msgs/msg/PointCloud2 scans (--topic) placed by the tf2 tree
/// on /tf and /tf_static, from --world-frame down to each cloud's frame_id; /map/points is then
/// in that frame.
///
/// Example: lidar-mcap map 00.mcap 00-map.mcap --radius 50 --leave-one-out
#[derive(Debug, Args)]
pub struct MapArgs {
    /// Input MCAP written by `lidar-mcap ingest`, or a ROS 2 log (PointCloud2 and tf2).
    pub input: PathBuf,
    /// Output MCAP (the input's records plus the map channels).
    pub output: PathBuf,
    /// Topic of the input scans.
    #[arg(long, default_value = SCAN_POINTS)]
    pub topic: String,
    /// Map voxel edge in metres. Range: ≥ 0.001 (below 10 with --leave-one-out).
    #[arg(long, default_value_t = 0.1, value_parser = super::numbers::voxel)]
    pub voxel_size: f32,
    #[arg(long, value_enum, default_value_t = VoxelModeArg::First)]
    pub voxel_mode: VoxelModeArg,
    /// Points closer than this to the sensor (the ego vehicle) are not mapped. Range: ≥ 0.
    #[arg(long, default_value_t = 3.5, value_parser = super::numbers::non_negative)]
    pub min_range: f32,
    /// Scans without labels: keep voxels observed in at least this many scans (≥ 1). Where any
    /// scan has labels, labels decide and this is unused (a warning says so). Range: ≥ 1.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub min_scans: u32,
    /// Ground-truth radius around the sensor, metres (3-D distance). Range: > 0 and ≤ 1000.
    // The crop visits the (2r / 10 m)² map tiles around the sensor for every scan: 40 000 at
    // 1 km, billions at the 100 km a scan may span; no LiDAR sees past a few hundred metres.
    #[arg(long, default_value_t = 50.0, value_parser = super::numbers::positive_up_to(1000.0))]
    pub radius: f32,
    /// Ground truth keeps z > this (sensor frame). Range: any finite number.
    #[arg(long, default_value_t = -4.0, allow_hyphen_values = true, value_parser = super::numbers::finite)]
    pub min_z: f32,
    /// Ground truth keeps z < this (LiDiff's evaluation band uses 4.4). Range: any finite
    /// number above --min-z.
    #[arg(long, allow_hyphen_values = true, value_parser = super::numbers::finite)]
    pub max_z: Option<f32>,
    /// Shorthand for --max-z 4.4.
    #[arg(long, conflicts_with = "max_z")]
    pub eval_band: bool,
    /// Ground truth keeps only map points in the (x, y) cells of this size that the scan occupies.
    /// Range: ≥ 0.001.
    #[arg(long, default_value_t = 10.0, value_parser = super::numbers::voxel)]
    pub cell_size: f32,
    /// Do not restrict ground truth to the cells the scan occupies.
    #[arg(long)]
    pub all_cells: bool,
    /// Honest ground truth: scan k's ground truth is cut (with scan k's cells) from the map of
    /// every *other* scan, so a completion is not scored against its own input points. A voxel
    /// keeps the first point of another scan (first mode) or the centroid of the other scans'
    /// points (centroid mode); --min-scans counts the other scans only. /map/points is the
    /// plain map of all scans.
    #[arg(long)]
    pub leave_one_out: bool,
    /// Split /map/points into messages of at most this many points. Range: 1..=113025455
    /// (one message's points must fit a protobuf bytes field, < 2 GiB, at 19 bytes a point).
    #[arg(long, default_value_t = 2_000_000, value_parser = max_map_message_points)]
    pub max_map_message_points: usize,
    #[command(flatten)]
    pub world: WorldFrameArg,
}

/// The most points one map message can hold: a protobuf bytes field is under 2 GiB, and a
/// labelled map point takes 19 bytes (x, y, z, label, instance, red, green, blue).
const MAX_MAP_MESSAGE_POINTS: usize = (i32::MAX as usize) / 19;

fn max_map_message_points(s: &str) -> Result<usize, String> {
    let n: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number"))?;
    if (1..=MAX_MAP_MESSAGE_POINTS).contains(&n) {
        Ok(n)
    } else {
        Err(format!("{n} is not in 1..={MAX_MAP_MESSAGE_POINTS}"))
    }
}

/// The fixed frame of a ROS 2 log, shared by the stages that place scans.
#[derive(Debug, Clone, Args)]
pub struct WorldFrameArg {
    /// The fixed frame of a ROS 2 log's tf2 tree (/tf, /tf_static) that scans are placed in.
    /// Default: world, falling back to map, then odom. (Files from `ingest` have only world.)
    #[arg(long)]
    pub world_frame: Option<String>,
}

pub fn run(a: MapArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.voxel_size > 0.0, "--voxel-size must be positive");
    anyhow::ensure!(a.radius > 0.0, "--radius must be positive");
    let options = MapStageOptions {
        config: MapConfig {
            voxel_size: a.voxel_size,
            voxel_mode: match a.voxel_mode {
                VoxelModeArg::First => VoxelMode::First,
                VoxelModeArg::Centroid => VoxelMode::Centroid,
            },
            min_range: a.min_range,
            min_scans_per_voxel: a.min_scans,
            radius: a.radius,
            min_z: a.min_z,
            max_z: if a.eval_band { Some(4.4) } else { a.max_z },
            cell_size: (!a.all_cells).then_some(a.cell_size),
            leave_one_out: a.leave_one_out,
        },
        topic: a.topic,
        world_frame: a.world.world_frame,
        max_points_per_map_message: a.max_map_message_points,
        mcap: McapOptions::default(),
    };
    let build = super::progress::bar(0, "map pass 1/2 (build)", "scans");
    let mut crop = None;
    let summary = run_map(&a.input, &a.output, &options, &mut |p| match p {
        MapProgress::Build { scans, total } => {
            build.set_length(total as u64);
            build.set_position(scans as u64)
        }
        MapProgress::Crop { scans, total } => {
            if crop.is_none() {
                build.finish_and_clear();
            }
            crop.get_or_insert_with(|| {
                super::progress::bar(total, "map pass 2/2 (ground truth)", "scans")
            })
            .set_position(scans as u64)
        }
    })
    .with_context(|| {
        format!(
            "map {} → {} failed; no output written",
            a.input.display(),
            a.output.display()
        )
    })?;
    build.finish_and_clear();
    if let Some(c) = crop {
        c.finish_and_clear();
    }
    eprintln!(
        "mapped {} scans: {} of {} points kept → {} map points; ground truth {:.0} points/scan; build {:.2} s, crops {:.2} s; wrote {} ({:.2} MB)",
        summary.scans,
        summary.points_kept,
        summary.points_in,
        summary.map_points,
        summary.ground_truth_points_mean,
        summary.build_seconds,
        summary.crop_seconds,
        a.output.display(),
        summary.output_bytes as f64 / 1e6
    );
    if summary.labels_decide && a.min_scans > 1 {
        eprintln!(
            "warning: the scans have labels, so labels decide which voxels are static; --min-scans {} is unused (the lidar-mcap.map record says voxel_filter: labels)",
            a.min_scans
        );
    }
    if summary.dropped_non_finite_points > 0 {
        eprintln!(
            "dropped {} points with a non-finite coordinate (is_dense: false clouds)",
            summary.dropped_non_finite_points
        );
    }
    Ok(())
}
