//! `ingest`: a dataset sequence → MCAP with one `foxglove.PointCloud` and one
//! `foxglove.FrameTransform` per scan, streaming one scan at a time.

use std::path::Path;
use std::time::Instant;

use foxglove::messages::{FrameTransform, PointCloud};
use mcap::records::MessageHeader;
use rayon::prelude::*;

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
///
/// Scans are read and encoded on `options.compression_threads` threads, a few scans ahead of
/// the writer, while zstd compresses each chunk on as many workers: on two cores the writer
/// then waits on the compressor alone. Messages are written in scan order, so the output is the
/// same bytes whatever the thread count.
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
    let threads = options.compression_threads.max(1) as usize;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| crate::Error::invalid(format!("ingest threads: {e}")))?;
    let mut points = 0u64;
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel(2 * threads);
        scope.spawn(move || {
            let positions: Vec<usize> = (0..total).collect();
            for window in positions.chunks(threads) {
                let batch: Vec<Result<EncodedScan>> = pool.install(|| {
                    window
                        .par_iter()
                        .map(|&p| EncodedScan::read(sequence, p))
                        .collect()
                });
                for scan in batch {
                    // The writer stopped (an error): nothing more is wanted.
                    if tx.send(scan).is_err() {
                        return;
                    }
                }
            }
        });
        for (position, scan) in rx.into_iter().enumerate() {
            let scan = scan?;
            points += scan.points as u64;
            let header = |channel_id| MessageHeader {
                channel_id,
                sequence: position as u32,
                log_time: scan.timestamp_nanos,
                publish_time: scan.timestamp_nanos,
            };
            out.write_raw(&header(points_channel), &scan.cloud)?;
            out.write_raw(&header(tf_channel), &scan.transform)?;
            on_scan(position + 1, total);
        }
        Ok(())
    })?;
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

/// One scan's two messages, encoded.
struct EncodedScan {
    cloud: Vec<u8>,
    transform: Vec<u8>,
    timestamp_nanos: u64,
    points: usize,
}

impl EncodedScan {
    fn read(sequence: &dyn Sequence, position: usize) -> Result<Self> {
        let scan = sequence.read(position)?;
        let cloud = encode_cloud(
            &scan.cloud,
            LIDAR_FRAME,
            scan.timestamp_nanos,
            Coloring::Auto,
        );
        let tf = encode_transform(
            WORLD_FRAME,
            LIDAR_FRAME,
            &scan.world_from_lidar,
            scan.timestamp_nanos,
        );
        Ok(Self {
            cloud: prost::Message::encode_to_vec(&cloud),
            transform: prost::Message::encode_to_vec(&tf),
            timestamp_nanos: scan.timestamp_nanos,
            points: scan.cloud.len(),
        })
    }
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

/// Benchmark: ingest throughput next to zstd level 1 on the same scan bytes with as many
/// threads (the `zstd` command when installed, and the zstd library `mcap` compresses with),
/// zstd on the bytes ingest actually compresses (its messages: the floor of this format), and
/// the raw read speed of the scan files. Rounds interleave the rows, so drifts in machine speed
/// hit them alike. Every output goes to a temp folder that is removed afterwards.
pub fn benchmark(
    sequence: &dyn Sequence,
    scan_files: &[std::path::PathBuf],
    runs: usize,
) -> Result<Vec<crate::bench::BenchRow>> {
    use crate::bench::{BenchRow, median};
    use std::io::Write;
    let io = |p: &Path, e: std::io::Error| crate::Error::io(p, e);
    let dir = tempfile::tempdir().map_err(|e| io(&std::env::temp_dir(), e))?;
    let out = dir.path().join("bench.mcap");
    let mb = sequence.input_bytes() as f64 / 1e6;
    let options = McapOptions::default();
    let threads = options.compression_threads;
    // The scan files back to back: what `zstd` compresses.
    let concat = dir.path().join("scans.bin");
    {
        let mut f = std::fs::File::create(&concat).map_err(|e| io(&concat, e))?;
        for path in scan_files {
            let bytes = crate::input::read(path, crate::input::MAX_SCAN_BYTES, "scan")?;
            f.write_all(&bytes).map_err(|e| io(&concat, e))?;
        }
    }
    let zstd_cli = std::process::Command::new("zstd")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let timed = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        let t = Instant::now();
        f()?;
        Ok(t.elapsed().as_secs_f64())
    };
    let (mut ingest_s, mut cli_s, mut lib_s, mut floor_s, mut read_s) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut out_bytes = 0;
    let mut ingest_rss = f64::NAN;
    for round in 0..runs {
        let s = ingest(sequence, &out, &options, &mut |_, _| {})?;
        ingest_s.push(s.seconds);
        out_bytes = s.output_bytes;
        if round == 0 {
            ingest_rss = crate::bench::peak_rss_mib().unwrap_or(f64::NAN);
        }
        let zst = dir.path().join("scans.bin.zst");
        if zstd_cli {
            cli_s.push(timed(&mut || {
                let status = std::process::Command::new("zstd")
                    .args(["-q", "-f", "-1", &format!("-T{threads}")])
                    .arg(&concat)
                    .arg("-o")
                    .arg(&zst)
                    .status()
                    .map_err(|e| io(&concat, e))?;
                status
                    .success()
                    .then_some(())
                    .ok_or_else(|| crate::Error::invalid("zstd failed"))
            })?);
        }
        lib_s.push(timed(&mut || {
            let mut src = std::fs::File::open(&concat).map_err(|e| io(&concat, e))?;
            let dst = std::fs::File::create(&zst).map_err(|e| io(&zst, e))?;
            let mut enc = zstd::stream::Encoder::new(dst, 1).map_err(|e| io(&zst, e))?;
            enc.multithread(threads).map_err(|e| io(&zst, e))?;
            std::io::copy(&mut src, &mut enc).map_err(|e| io(&zst, e))?;
            enc.finish().map_err(|e| io(&zst, e))?;
            Ok(())
        })?);
        // The messages ingest writes, encoded outside the clock, compressed on it.
        let dst = std::fs::File::create(&zst).map_err(|e| io(&zst, e))?;
        let mut enc = zstd::stream::Encoder::new(dst, 1).map_err(|e| io(&zst, e))?;
        enc.multithread(threads).map_err(|e| io(&zst, e))?;
        let mut seconds = 0.0;
        for position in 0..sequence.frames().len() {
            let scan = EncodedScan::read(sequence, position)?;
            let t = Instant::now();
            enc.write_all(&scan.cloud).map_err(|e| io(&zst, e))?;
            enc.write_all(&scan.transform).map_err(|e| io(&zst, e))?;
            seconds += t.elapsed().as_secs_f64();
        }
        let t = Instant::now();
        enc.finish().map_err(|e| io(&zst, e))?;
        floor_s.push(seconds + t.elapsed().as_secs_f64());
        read_s.push(timed(&mut || {
            for f in scan_files {
                crate::input::read(f, crate::input::MAX_SCAN_BYTES, "scan")?;
            }
            Ok(())
        })?);
    }
    let speed = |secs: &[f64]| -> Vec<f64> { secs.iter().map(|s| mb / s).collect() };
    let ingest_mbps = speed(&ingest_s);
    let ratio = |secs: &[f64]| median(&ingest_mbps) / median(&speed(secs));
    let mut rows = vec![BenchRow::new(
        format!(
            "ingest {} scans ({mb:.2} MB) → MCAP",
            sequence.frames().len()
        ),
        "MB/s",
        ingest_mbps.clone(),
        format!(
            "{:.3} s median; output {:.2} MB (zstd 1, {threads} threads); {:.2}× zstd -1 -T{threads}, {:.2}× the zstd library, {:.2}× the message floor; peak RSS {ingest_rss:.0} MiB",
            median(&ingest_s),
            out_bytes as f64 / 1e6,
            if cli_s.is_empty() {
                f64::NAN
            } else {
                ratio(&cli_s)
            },
            ratio(&lib_s),
            ratio(&floor_s),
        ),
    )];
    if !cli_s.is_empty() {
        rows.push(BenchRow::new(
            format!("zstd -1 -T{threads} on the same .bin bytes (command, to a file)"),
            "MB/s",
            speed(&cli_s),
            "baseline, same run",
        ));
    }
    rows.push(BenchRow::new(
        format!("zstd level 1, {threads} workers, on the same .bin bytes (library, to a file)"),
        "MB/s",
        speed(&lib_s),
        "baseline, same run: the zstd library the mcap writer uses",
    ));
    rows.push(BenchRow::new(
        format!("zstd level 1, {threads} workers, on ingest's messages (MB/s of .bin)"),
        "MB/s",
        speed(&floor_s),
        "the floor: the bytes ingest compresses (23 bytes per point with label and colour, against 16 in a .bin), compressed alone, to a file",
    ));
    rows.push(BenchRow::new(
        "raw read of the same .bin files (page cache)",
        "MB/s",
        speed(&read_s),
        "baseline, same run",
    ));
    Ok(rows)
}
