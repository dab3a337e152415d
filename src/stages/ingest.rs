//! `ingest`: a dataset sequence → MCAP with one `foxglove.PointCloud` and one
//! `foxglove.FrameTransform` per scan, streaming one scan at a time.

use std::path::Path;
use std::time::Instant;

use foxglove::messages::{FrameTransform, PointCloud};

use crate::dataset::Sequence;
use crate::error::Result;
use crate::geometry::Pose;
use crate::mcap_io::records::{CommaList, DatasetRecord};
use crate::mcap_io::topics::{LIDAR_FRAME, SCAN_POINTS, TRANSFORMS, WORLD_FRAME};
use crate::mcap_io::transform::encode_transform;
use crate::mcap_io::{Coloring, McapOptions, McapOutput, encode_cloud};

/// What an ingest did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IngestSummary {
    pub scans: usize,
    pub points: u64,
    pub input_bytes: u64,
    pub output_bytes: u64,
    pub seconds: f64,
    /// Frames in the requested range that were skipped, with the reason.
    pub skipped: Vec<(usize, String)>,
}

impl IngestSummary {
    /// Input throughput in MB/s (10⁶ bytes) of scan files.
    pub fn megabytes_per_second(&self) -> f64 {
        self.input_bytes as f64 / 1e6 / self.seconds.max(1e-9)
    }
}

/// Writes `sequence` to `output` (atomically). `on_scan(done, total)` is called after each scan.
pub fn ingest(
    sequence: &dyn Sequence,
    output: &Path,
    options: &McapOptions,
    on_scan: &mut dyn FnMut(usize, usize),
) -> Result<IngestSummary> {
    let start = Instant::now();
    crate::atomic::refuse_overwriting_inputs(output, sequence.input_files())?;
    let mut out = McapOutput::create(output, options)?;
    let points_channel = out.add_foxglove_channel::<PointCloud>(SCAN_POINTS)?;
    let tf_channel = out.add_foxglove_channel::<FrameTransform>(TRANSFORMS)?;
    let total = sequence.frames().len();
    let mut points = 0u64;
    for position in 0..total {
        let scan = sequence.read(position)?;
        points += scan.cloud.len() as u64;
        let cloud = encode_cloud(
            &scan.cloud,
            LIDAR_FRAME,
            scan.timestamp_nanos,
            Coloring::Auto,
        );
        out.write_proto(
            points_channel,
            position as u32,
            scan.timestamp_nanos,
            &cloud,
        )?;
        let tf = encode_transform(
            WORLD_FRAME,
            LIDAR_FRAME,
            &scan.world_from_lidar,
            scan.timestamp_nanos,
        );
        out.write_proto(tf_channel, position as u32, scan.timestamp_nanos, &tf)?;
        on_scan(position + 1, total);
    }
    out.write_record(&dataset_record(sequence))?;
    let output_bytes = out.finish()?;
    Ok(IngestSummary {
        scans: total,
        points,
        input_bytes: sequence.input_bytes(),
        output_bytes,
        seconds: start.elapsed().as_secs_f64(),
        skipped: sequence.skipped().to_vec(),
    })
}

fn matrix_text(pose: &Pose) -> String {
    pose.to_row_major_3x4()
        .iter()
        .map(|v| format!("{v:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The `lidar-mcap.dataset` metadata record.
pub fn dataset_record(sequence: &dyn Sequence) -> DatasetRecord {
    let frames = sequence.frames();
    DatasetRecord {
        dataset: sequence.kind().to_string(),
        sequence: sequence.sequence().to_string(),
        frame_range: format!(
            "{}..{}",
            frames.first().copied().unwrap_or(0),
            frames.last().map(|f| f + 1).unwrap_or(0)
        ),
        scan_count: frames.len(),
        labels: sequence.has_labels(),
        skipped_frames: CommaList(sequence.skipped().iter().map(|(f, _)| *f).collect()),
        calibration: sequence
            .calibration()
            .into_iter()
            .map(|(name, pose)| (name, matrix_text(&pose)))
            .collect(),
    }
}

/// Benchmark: ingest throughput next to the raw read speed of the same scan files, same run.
/// Every output goes to a temp folder that is removed afterwards.
pub fn benchmark(
    sequence: &dyn Sequence,
    scan_files: &[std::path::PathBuf],
    runs: usize,
) -> Result<Vec<crate::bench::BenchRow>> {
    use crate::bench::{BenchRow, median, time_runs};
    let dir = tempfile::tempdir().map_err(|e| crate::Error::io(std::env::temp_dir(), e))?;
    let out = dir.path().join("bench.mcap");
    let bytes = sequence.input_bytes() as f64 / 1e6;
    let read_all = || -> Result<u64> {
        let mut n = 0u64;
        for f in scan_files {
            n += crate::input::read(f, crate::input::MAX_SCAN_BYTES, "scan")?.len() as u64;
        }
        Ok(n)
    };
    read_all()?; // warm the page cache
    let mut ingest_secs = Vec::new();
    let mut out_bytes = 0;
    for _ in 0..runs {
        let s = ingest(sequence, &out, &McapOptions::default(), &mut |_, _| {})?;
        ingest_secs.push(s.seconds);
        out_bytes = s.output_bytes;
    }
    let (read_secs, _) = time_runs(runs.max(3), read_all);
    let ingest_mbps: Vec<f64> = ingest_secs.iter().map(|s| bytes / s).collect();
    let read_mbps: Vec<f64> = read_secs.iter().map(|s| bytes / s).collect();
    let ratio = median(&ingest_mbps) / median(&read_mbps);
    Ok(vec![
        BenchRow::new(
            format!(
                "ingest {} scans ({bytes:.2} MB) → MCAP",
                sequence.frames().len()
            ),
            "MB/s",
            ingest_mbps,
            format!(
                "{:.3} s median; output {:.2} MB (zstd 1); {:.4}× the raw read speed; peak RSS {:.0} MiB",
                median(&ingest_secs),
                out_bytes as f64 / 1e6,
                ratio,
                crate::bench::peak_rss_mib().unwrap_or(f64::NAN)
            ),
        ),
        BenchRow::new(
            "raw read of the same .bin files (page cache)",
            "MB/s",
            read_mbps,
            "baseline, same run",
        ),
    ])
}
