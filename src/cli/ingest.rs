use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use lidar_mcap::dataset::{
    FrameRange, Kitti360Sequence, ReadOptions, SemanticKittiSequence, Sequence,
};
use lidar_mcap::mcap_io::McapOptions;
use lidar_mcap::mcap_io::write::default_threads;
use lidar_mcap::stages::ingest::ingest;

#[derive(Debug, Subcommand)]
pub enum IngestCommand {
    /// SemanticKITTI / KITTI odometry: ROOT/sequences/NN/{velodyne,labels,calib.txt,poses.txt,times.txt}.
    ///
    /// Writes /velodyne/points (foxglove.PointCloud, frame "velodyne", fields x,y,z,intensity,
    /// label,instance,red,green,blue) and /tf (world → velodyne) per scan, and a
    /// "lidar-mcap.dataset" metadata record. Timestamps are times.txt seconds after
    /// 2011-10-03T00:00:00Z (see --epoch-nanos), so the same input gives byte-identical output.
    ///
    /// Example: lidar-mcap ingest semantickitti ../shared/data/semantickitti-real --sequence 00
    /// --frames 0..6 --allow-missing-labels -o 00.mcap
    #[command(name = "semantickitti")]
    SemanticKitti(SemanticKittiArgs),
    /// KITTI-360: ROOT/data_3d_raw/2013_05_28_drive_SSSS_sync/velodyne_points, data_poses, calibration.
    ///
    /// Frames without a pose in data_poses/.../poses.txt are skipped and reported. Timestamps are
    /// the UTC times of timestamps.txt.
    ///
    /// Example: lidar-mcap ingest kitti360 fixtures/kitti360 --sequence 0000 -o 0000.mcap
    #[command(name = "kitti360")]
    Kitti360(Kitti360Args),
}

#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Dataset root folder.
    pub root: PathBuf,
    /// Output MCAP file.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Frames to read: A..B (B excluded), A..=B, A.. or ..B. Default: all.
    #[arg(long)]
    pub frames: Option<FrameRange>,
    /// zstd compression level of the MCAP chunks. Range: 1..=22.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=22))]
    pub zstd_level: u32,
    /// Uncompressed bytes per MCAP chunk. With the level, this fixes the output's bytes.
    /// Range: 1024..=1073741824 (1 KiB to 1 GiB).
    #[arg(long, default_value_t = 4 * 1024 * 1024, value_parser = clap::value_parser!(u64).range(1024..=1 << 30))]
    pub chunk_size: u64,
    /// Threads reading and encoding scans, and zstd workers compressing chunks. Any count gives
    /// the same output bytes. Default: every core. Range: 1..=256.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub threads: Option<u32>,
}

#[derive(Debug, Args)]
pub struct SemanticKittiArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Sequence number, as the folder under ROOT/sequences is named.
    #[arg(long, default_value = "00")]
    pub sequence: String,
    /// Ingest a sequence where only some scans have .label files (the others get no label field).
    #[arg(long)]
    pub allow_missing_labels: bool,
    /// Nanoseconds added to times.txt (default 1317600000000000000 = 2011-10-03T00:00:00Z).
    /// Range: any u64 (a time that then passes u64 nanoseconds is an error naming its line).
    #[arg(long)]
    pub epoch_nanos: Option<u64>,
}

#[derive(Debug, Args)]
pub struct Kitti360Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Sequence number as in 2013_05_28_drive_SSSS_sync.
    #[arg(long, default_value = "0000")]
    pub sequence: String,
}

pub fn run(cmd: IngestCommand) -> anyhow::Result<()> {
    let (sequence, common): (Box<dyn Sequence>, CommonArgs) = match cmd {
        IngestCommand::SemanticKitti(a) => {
            let options = ReadOptions {
                frames: a.common.frames.unwrap_or_default(),
                allow_missing_labels: a.allow_missing_labels,
                epoch_nanos: a.epoch_nanos,
            };
            let seq = SemanticKittiSequence::open(&a.common.root, &a.sequence, &options)?;
            (Box::new(seq), a.common)
        }
        IngestCommand::Kitti360(a) => {
            let options = ReadOptions {
                frames: a.common.frames.unwrap_or_default(),
                ..Default::default()
            };
            let seq = Kitti360Sequence::open(&a.common.root, &a.sequence, &options)?;
            (Box::new(seq), a.common)
        }
    };
    let pb = super::progress::bar(sequence.frames().len(), "ingest", "scans");
    let options = McapOptions {
        zstd_level: common.zstd_level,
        chunk_size: common.chunk_size,
        compression_threads: common.threads.unwrap_or(default_threads() as u32),
    };
    let summary = ingest(
        sequence.as_ref(),
        &common.output,
        &options,
        &mut |done, _| pb.set_position(done as u64),
    )
    .with_context(|| {
        format!(
            "ingest into {} failed; no output written",
            common.output.display()
        )
    })?;
    pb.finish_and_clear();
    eprintln!(
        "ingested {} scans ({} points, {:.2} MB of scans) in {:.2} s: {:.0} MB/s; wrote {} ({:.2} MB)",
        summary.scans,
        summary.points,
        summary.input_bytes as f64 / 1e6,
        summary.seconds,
        summary.megabytes_per_second(),
        common.output.display(),
        summary.output_bytes as f64 / 1e6
    );
    let (no_pose, other): (Vec<_>, Vec<_>) = summary
        .skipped
        .iter()
        .partition(|(_, why)| why.starts_with("no pose"));
    if !no_pose.is_empty() {
        let frames: Vec<String> = no_pose.iter().map(|(f, _)| f.to_string()).collect();
        eprintln!(
            "skipped {} frames without a pose: {}",
            no_pose.len(),
            frames.join(", ")
        );
    }
    for (frame, why) in other {
        eprintln!(
            "warning: skipped frame {frame}: {why} (listed in the lidar-mcap.dataset record)"
        );
    }
    Ok(())
}
