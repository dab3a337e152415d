use super::output::outln;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use lidar_mcap::mcap_io::records::{CompletionRecord, find_record};

use lidar_mcap::mcap_io::topics::{COMPLETION_POINTS, GROUND_TRUTH_POINTS, SCAN_POINTS};
use lidar_mcap::metrics::{
    DEFAULT_KNOWN_MARGIN, DEFAULT_UNSEEN_DISTANCE, MetricsConfig, RunPoint, SequenceMetrics,
    evaluate_scan, plot_runs,
};
use lidar_mcap::stages::eval::{
    EvalOptions, ScanTopicUse, cloud_stamps, read_known_space, run_eval_with_scans,
};
use lidar_mcap::stages::shard::ScanRange;
use std::collections::BTreeSet;

#[derive(Debug, Args)]
pub struct MetricArgs {
    /// EMD: points per cloud (seeded random subsample; clouds with fewer are used whole).
    /// Range: 1..=16384.
    // The exact assignment holds an N × N f64 matrix and takes O(N³): 2 GiB and ~7 minutes a
    // scan at 16384 (0.1 s at the default 1024, 8× per doubling).
    #[arg(long, default_value_t = lidar_mcap::metrics::DEFAULT_EMD_POINTS, value_parser = super::numbers::whole::<usize>(1, 16_384))]
    pub emd_points: usize,
    /// Seed of the EMD subsample. Range: any u64.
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
/// Unseen-region metrics (unseen_share, unseen_recall_0.2, unseen_recall_0.5,
/// unseen_precision_0.2) score only the ground truth farther than --unseen-distance from every
/// point of the scan on --scan-topic (paired by timestamp): the part completion exists for.
/// Summary values are means over the scans that have them (null where none does).
///
/// Known-space metrics (--known-space: known_share, known_cd, known_precision, known_fscore)
/// score only the predicted points that a beam of the scans which built the ground truth
/// reached (passed through, or stopped within --known-margin of): elsewhere that ground truth
/// cannot say whether a surface is there. They need a file written by `map` (or completed from
/// one): its scans and /tf poses, and its lidar-mcap.map record (with leave_one_out, scan k's
/// own beams are not counted). Each scan's range image takes 0.7 MB.
///
/// Several --prediction topics are scored on the scans that all of them have, as one table (a
/// row per prediction); --json adds "summaries" and "frames_by_prediction" keyed by topic.
///
/// Example: lidar-mcap eval completed.mcap --prediction /velodyne/points --prediction
/// /completion/coarse --prediction /completion/points
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// MCAP files with predictions and ground truth.
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// Topic of the predictions; repeat it (or give a comma list) to compare several on the
    /// same scans.
    #[arg(long, default_value = COMPLETION_POINTS, value_delimiter = ',', action = clap::ArgAction::Append)]
    pub prediction: Vec<String>,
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
    /// Range: ≥ 1.
    #[arg(long, visible_alias = "max-frames", value_parser = super::numbers::whole::<usize>(1, u64::MAX))]
    pub max_scans: Option<usize>,
    /// Evaluate only the pairs with index A ≤ i < B (in file order), e.g. one shard's share of
    /// a sequence: `--scans 0..100`. Pairs outside it are neither evaluated nor reported.
    #[arg(long, value_name = "A..B")]
    pub scans: Option<ScanRange>,
    /// The sensor's scans, for the unseen-region metrics. A file without this topic (a shard)
    /// is evaluated without them, with a note; that is an error only when the flag is given.
    #[arg(long)]
    pub scan_topic: Option<String>,
    /// A ground-truth point farther than this from every scan point is unseen, metres.
    /// Range: > 0 and ≤ 50.
    #[arg(long, default_value_t = DEFAULT_UNSEEN_DISTANCE, value_parser = super::numbers::unseen_distance)]
    pub unseen_distance: f64,
    /// Add the known-space metrics (known_share, known_cd, known_precision, known_fscore): CD,
    /// precision and F-score over only the predicted points that a beam of the scans which built
    /// the ground truth reached. Needs a file written by `map` or completed from one (its scans,
    /// /tf poses and lidar-mcap.map record; with leave_one_out, a scan's own beams do not
    /// count). Takes 0.7 MB per scan of the file.
    #[arg(long)]
    pub known_space: bool,
    /// A beam that stopped this much short of a predicted point still reached it, metres.
    /// Range: > 0 and ≤ 5.
    #[arg(long, default_value_t = DEFAULT_KNOWN_MARGIN, requires = "known_space", value_parser = super::numbers::positive_up_to(5.0))]
    pub known_margin: f32,
    #[command(flatten)]
    pub metric: MetricArgs,
}

/// The run label and median seconds per scan that `complete --record-timing` recorded.
fn seconds_per_scan(path: &Path) -> Option<(String, f64)> {
    let metadata = lidar_mcap::mcap_io::summary::read_metadata(path).ok()?;
    let record: CompletionRecord = find_record(&metadata, path).ok()??;
    let label = match (record.role, record.steps) {
        (Some(role), Some(steps)) => format!("{role} {steps} steps"),
        _ => format!(
            "refiner on the scan ({})",
            record.refiner.unwrap_or_default()
        ),
    };
    Some((label, record.seconds_per_scan_median?.0))
}

/// One prediction topic's metrics on one input.
struct Scored {
    topic: String,
    metrics: SequenceMetrics,
}

/// Evaluates every prediction of `a` on `input`, on the scans all of them have (and the ground
/// truth has; `--max-scans` takes the first of those); the first with `write`.
fn score_input(a: &EvalArgs, input: &Path, options: &EvalOptions) -> anyhow::Result<Vec<Scored>> {
    let single = a.prediction.len() == 1;
    let common = if single {
        None
    } else {
        let mut topics: Vec<&str> = a.prediction.iter().map(String::as_str).collect();
        topics.push(&a.ground_truth);
        let stamps =
            cloud_stamps(input, &topics).with_context(|| format!("reading {}", input.display()))?;
        let (truth, predictions) = stamps.split_last().expect("the ground truth's stamps");
        let mut common: BTreeSet<u64> = truth.clone();
        for p in predictions {
            common = common.intersection(p).copied().collect();
        }
        // Scans some prediction has and another lacks (scans none has, as after `complete
        // --limit`, are simply not completed).
        let some: BTreeSet<u64> = predictions
            .iter()
            .flat_map(|p| p.intersection(truth).copied())
            .collect();
        if some.len() > common.len() {
            let counts: Vec<String> = a
                .prediction
                .iter()
                .zip(predictions)
                .map(|(t, p)| format!("{t} {}", p.intersection(truth).count()))
                .collect();
            eprintln!(
                "note: {}: scans with ground truth per prediction: {}; the {} scans every one has are scored",
                input.display(),
                counts.join(", "),
                common.len()
            );
        }
        if let Some(n) = options.max_scans {
            common = common.into_iter().take(n).collect();
        }
        Some(common)
    };
    let mut scored = Vec::new();
    for (i, topic) in a.prediction.iter().enumerate() {
        let options = EvalOptions {
            prediction_topic: topic.clone(),
            max_scans: if single { options.max_scans } else { None },
            only_stamps: common.clone(),
            ..options.clone()
        };
        let pb = super::progress::bar(0, "eval", "scans");
        let write = if i == 0 { a.write.as_deref() } else { None };
        let (metrics, scan_use) =
            run_eval_with_scans(input, &options, write, &mut |n| pb.set_position(n as u64))
                .with_context(|| format!("evaluating {} on {}", topic, input.display()))?;
        pb.finish_and_clear();
        if let ScanTopicUse::Absent(t) = &scan_use
            && i == 0
        {
            eprintln!(
                "note: {}: no {t} topic in its summary, so the unseen-region metrics are left out (name it with --scan-topic to use it)",
                input.display()
            );
        }
        scored.push(Scored {
            topic: topic.clone(),
            metrics,
        });
    }
    Ok(scored)
}

/// A metric value with 4 decimals (integers as they are, `null` as "–").
fn cell(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) if n.is_f64() => {
            format!("{:.4}", n.as_f64().unwrap_or(f64::NAN))
        }
        serde_json::Value::Null => "–".into(),
        other => other.to_string(),
    }
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.inputs.len() == 1 || (a.write.is_none() && a.csv.is_none() && a.plot.is_none()),
        "--write, --csv and --plot take a single input"
    );
    for (i, p) in a.prediction.iter().enumerate() {
        anyhow::ensure!(
            !a.prediction[..i].contains(p),
            "--prediction {p} is given twice"
        );
    }
    let options = EvalOptions {
        prediction_topic: a.prediction[0].clone(),
        ground_truth_topic: a.ground_truth.clone(),
        metrics: MetricsConfig {
            unseen_distance: a.unseen_distance,
            ..a.metric.config()
        },
        max_scans: a.max_scans,
        scans: a.scans,
        scan_topic: Some(a.scan_topic.clone().unwrap_or_else(|| SCAN_POINTS.into())),
        require_scan_topic: a.scan_topic.is_some(),
        only_stamps: None,
        known_space: None,
    };
    let mut json_out = Vec::new();
    let mut runs = Vec::new();
    for input in &a.inputs {
        let known_space = if a.known_space {
            let topic = options.scan_topic.as_deref().unwrap_or(SCAN_POINTS);
            let space = read_known_space(input, topic, a.known_margin).with_context(|| {
                format!("--known-space: reading the scans of {}", input.display())
            })?;
            Some(std::sync::Arc::new(space))
        } else {
            None
        };
        let options = EvalOptions {
            known_space,
            ..options.clone()
        };
        let scored = score_input(&a, input, &options)?;
        let mut summaries = Vec::new();
        for s in &scored {
            let summary = s.metrics.summary().with_context(|| {
                format!("{} ({}): nothing to evaluate", input.display(), s.topic)
            })?;
            summaries.push(summary);
        }
        let first = &scored[0].metrics;
        if let Some(csv) = &a.csv {
            let mut text = Vec::new();
            for (i, s) in scored.iter().enumerate() {
                s.metrics.write_csv_rows(&mut text, csv, &s.topic, i == 0)?;
            }
            lidar_mcap::atomic::write_file(csv, &text)?;
        }
        if let Some(plot) = &a.plot {
            first.plot(plot)?;
        }
        if let Some((label, secs)) = seconds_per_scan(input) {
            runs.push(RunPoint {
                series: label.split(' ').next().unwrap_or("run").to_string(),
                label,
                seconds_per_scan: secs,
                cd: summaries[0].cd,
            });
        }
        if a.json {
            let mut v = first.to_json()?;
            let mut by_topic = serde_json::Map::new();
            let mut frames_by = serde_json::Map::new();
            for s in &scored {
                let j = s.metrics.to_json()?;
                by_topic.insert(s.topic.clone(), j["summary"].clone());
                frames_by.insert(s.topic.clone(), j["frames"].clone());
            }
            v["summaries"] = serde_json::Value::Object(by_topic);
            v["frames_by_prediction"] = serde_json::Value::Object(frames_by);
            if a.inputs.len() > 1 {
                v["file"] = serde_json::json!(input.display().to_string());
            }
            json_out.push(v);
            continue;
        }
        if scored.len() == 1 {
            outln!(
                "{} ({} vs {}):",
                input.display(),
                a.prediction[0],
                a.ground_truth
            );
            outln!("| metric | value |\n| --- | ---: |");
            for (k, v) in summaries[0].to_json() {
                outln!("| {k} | {v} |");
            }
        } else {
            // Metric order (CD first), then the unseen and known-space metrics, as the per-scan
            // columns.
            let first = &summaries[0];
            let keys: Vec<String> = first
                .scores
                .columns()
                .into_iter()
                .chain(first.unseen.iter().flat_map(|u| u.columns()))
                .chain(first.known.iter().flat_map(|k| k.columns()))
                .map(|(k, _)| k)
                .collect();
            outln!(
                "{} (vs {}, on the {} scans every prediction has):",
                input.display(),
                a.ground_truth,
                summaries[0].scans
            );
            outln!("| prediction | {} |", keys.join(" | "));
            outln!("| --- |{}", " ---: |".repeat(keys.len()));
            for (s, summary) in scored.iter().zip(&summaries) {
                let json = summary.to_json();
                let cells: Vec<String> = keys
                    .iter()
                    .map(|k| json.get(k).map_or("–".into(), cell))
                    .collect();
                outln!("| {} | {} |", s.topic, cells.join(" | "));
            }
        }
        for s in first.skipped() {
            outln!("skipped {} ns: {}", s.timestamp_nanos, s.reason);
        }
        if summaries[0].no_prediction > 0 {
            outln!(
                "{} {} scans have no {} (not completed, e.g. after `complete --limit`); not evaluated",
                summaries[0].no_prediction,
                a.ground_truth,
                a.prediction[0]
            );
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
