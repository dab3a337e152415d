use super::output::outln;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use lidar_mcap::mcap_io::records::{CompletionRecord, MetadataRecord};

use lidar_mcap::mcap_io::topics::{COMPLETION_POINTS, GROUND_TRUTH_POINTS};
use lidar_mcap::metrics::{MetricsConfig, RunPoint, evaluate_scan, plot_runs};
use lidar_mcap::stages::eval::{EvalOptions, run_eval};
use lidar_mcap::stages::shard::ScanRange;

#[derive(Debug, Args)]
pub struct MetricArgs {
    /// EMD: points per cloud (seeded random subsample; clouds with fewer are used whole).
    #[arg(long, default_value_t = lidar_mcap::metrics::DEFAULT_EMD_POINTS)]
    pub emd_points: usize,
    #[arg(long, default_value_t = 0)]
    pub emd_seed: u64,
    /// EMD by the auction algorithm (within 0.1 mm of exact) instead of the exact assignment.
    #[arg(long)]
    pub emd_approximate: bool,
}

impl MetricArgs {
    fn config(&self) -> MetricsConfig {
        MetricsConfig {
            emd_points: self.emd_points,
            emd_seed: self.emd_seed,
            emd_approximate: self.emd_approximate,
            ..Default::default()
        }
    }
}

/// Evaluate completions: CD, JSD (BEV and 3-D), EMD, IoU, precision/recall/F-score.
///
/// Pairs --prediction and --ground-truth clouds by timestamp. Per-scan metrics and the sequence
/// summary (means over scans; IoU from TP/FP/FN summed over the sequence) go to stdout as a table
/// or, with --json, as {"summary": {...}, "frames": [{"timestamp_ns", "cd", ...}], "skipped": [...]}.
/// Scans whose prediction or ground truth is missing or empty are skipped and listed, never
/// counted as zero. `--prediction /velodyne/points` evaluates the raw scan: the do-nothing
/// baseline every completion must beat. With several inputs (e.g. one per step count) each is
/// summarised and --plot-runs draws CD against seconds per scan (from lidar-mcap.completion).
///
/// Example: lidar-mcap eval completed.mcap --json --plot cd.png
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// MCAP files with predictions and ground truth.
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    #[arg(long, default_value = COMPLETION_POINTS)]
    pub prediction: String,
    #[arg(long, default_value = GROUND_TRUTH_POINTS)]
    pub ground_truth: String,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Per-scan metrics as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// PNG: per-scan CD over time and the nearest-neighbour distance histogram.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// PNG comparing the inputs: CD against seconds per scan.
    #[arg(long)]
    pub plot_runs: Option<PathBuf>,
    /// Copy the (single) input with a per-scan /eval/metrics JSON channel added.
    #[arg(long)]
    pub write: Option<PathBuf>,
    /// Evaluate only the first N scans that have both clouds (e.g. after `complete --limit N`).
    #[arg(long, visible_alias = "max-frames")]
    pub max_scans: Option<usize>,
    /// Evaluate only the pairs with index A ≤ i < B (in file order), e.g. one shard's share of
    /// a sequence: `--scans 0..100`. Pairs outside it are neither evaluated nor reported.
    #[arg(long, value_name = "A..B")]
    pub scans: Option<ScanRange>,
    #[command(flatten)]
    pub metric: MetricArgs,
}

/// The run label and median seconds per scan that `complete --record-timing` recorded.
fn seconds_per_scan(path: &Path) -> Option<(String, f64)> {
    let meta = lidar_mcap::mcap_io::summary::read_metadata(path).ok()?;
    let m = meta
        .into_iter()
        .find(|m| m.name == CompletionRecord::NAME)?;
    let record = CompletionRecord::from_metadata(&m.metadata).ok()?;
    let label = format!("{} {} steps", record.role, record.steps);
    Some((label, record.seconds_per_scan_median?.0))
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.inputs.len() == 1 || (a.write.is_none() && a.csv.is_none() && a.plot.is_none()),
        "--write, --csv and --plot take a single input"
    );
    let options = EvalOptions {
        prediction_topic: a.prediction.clone(),
        ground_truth_topic: a.ground_truth.clone(),
        metrics: a.metric.config(),
        max_scans: a.max_scans,
        scans: a.scans,
    };
    let mut json_out = Vec::new();
    let mut runs = Vec::new();
    for input in &a.inputs {
        let pb = super::progress::bar(0, "eval", "scans");
        let metrics = run_eval(input, &options, a.write.as_deref(), &mut |n| {
            pb.set_position(n as u64)
        })
        .with_context(|| format!("evaluating {}", input.display()))?;
        pb.finish_and_clear();
        let summary = metrics
            .summary()
            .with_context(|| format!("{}: nothing to evaluate", input.display()))?;
        if let Some(csv) = &a.csv {
            let mut text = Vec::new();
            metrics.write_csv(&mut text, csv)?;
            lidar_mcap::atomic::write_file(csv, &text)?;
        }
        if let Some(plot) = &a.plot {
            metrics.plot(plot)?;
        }
        if let Some((label, secs)) = seconds_per_scan(input) {
            runs.push(RunPoint {
                series: label.split(' ').next().unwrap_or("run").to_string(),
                label,
                seconds_per_scan: secs,
                cd: summary.cd,
            });
        }
        if a.json {
            let mut v = metrics.to_json()?;
            if a.inputs.len() > 1 {
                v["file"] = serde_json::json!(input.display().to_string());
            }
            json_out.push(v);
        } else {
            outln!(
                "{} ({} vs {}):",
                input.display(),
                a.prediction,
                a.ground_truth
            );
            outln!("| metric | value |\n| --- | ---: |");
            for (k, v) in summary.to_json() {
                outln!("| {k} | {v} |");
            }
            for s in metrics.skipped() {
                outln!("skipped {} ns: {}", s.timestamp_nanos, s.reason);
            }
            if summary.no_prediction > 0 {
                outln!(
                    "{} {} scans have no {} (not completed, e.g. after `complete --limit`); not evaluated",
                    summary.no_prediction,
                    a.ground_truth,
                    a.prediction
                );
            }
        }
    }
    if a.json {
        let v = if json_out.len() == 1 {
            json_out.remove(0)
        } else {
            serde_json::Value::Array(json_out)
        };
        outln!("{}", serde_json::to_string_pretty(&v)?);
    }
    if let Some(path) = &a.plot_runs {
        anyhow::ensure!(
            !runs.is_empty(),
            "--plot-runs needs inputs written by `lidar-mcap complete`"
        );
        plot_runs(path, &runs)?;
    }
    Ok(())
}

/// Metrics between two KITTI .bin clouds (float32 x, y, z, intensity).
///
/// Example: lidar-mcap metrics prediction.bin ground_truth.bin --json
#[derive(Debug, Args)]
pub struct MetricsArgs {
    /// Prediction cloud (.bin).
    pub prediction: PathBuf,
    /// Ground-truth cloud (.bin).
    pub ground_truth: PathBuf,
    /// Print JSON (the default output is a table).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub metric: MetricArgs,
}

pub fn run_metrics(a: MetricsArgs) -> anyhow::Result<()> {
    let pred = lidar_mcap::dataset::read_scan_bin(&a.prediction)?.points;
    let gt = lidar_mcap::dataset::read_scan_bin(&a.ground_truth)?.points;
    let frame = evaluate_scan(&pred, &gt, &a.metric.config()).with_context(|| {
        format!(
            "comparing {} (prediction) with {} (ground truth)",
            a.prediction.display(),
            a.ground_truth.display()
        )
    })?;
    if a.json {
        outln!("{}", serde_json::Value::Object(frame.to_json()));
    } else {
        outln!("| metric | value |\n| --- | ---: |");
        for (k, v) in frame.to_json() {
            outln!("| {k} | {v} |");
        }
    }
    Ok(())
}
