//! `eval`: pairs prediction and ground-truth clouds by timestamp and computes the completion
//! metrics per scan and over the sequence. Optionally copies the input with a per-scan
//! `/eval/metrics` JSON channel added, so Foxglove's plot panel can show them.

use std::path::Path;

use crate::error::{Error, Result};
use crate::mcap_io::McapOptions;
use crate::mcap_io::pairing::TopicPairer;
use crate::mcap_io::records::EvalRecord;
use crate::mcap_io::topics::EVAL_METRICS;
use crate::metrics::{MetricsConfig, SequenceMetrics, evaluate_scan};
use crate::stages::StageInput;
use crate::stages::shard::ScanRange;

/// JSON Schema of the `/eval/metrics` messages.
pub const METRICS_JSON_SCHEMA: &str = include_str!("../../schemas/lidar-mcap.FrameMetrics.json");

/// Options of the stage.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub prediction_topic: String,
    pub ground_truth_topic: String,
    pub metrics: MetricsConfig,
    /// Evaluate only the first N pairs (in file order); later pairs are ignored.
    pub max_scans: Option<usize>,
    /// Evaluate only the scans whose ground truth has these indices on its topic (file order:
    /// the scan index for `map`'s output; `--scans A..B`).
    pub scans: Option<ScanRange>,
}

impl EvalOptions {
    /// Whether `--max-scans` scans have been evaluated or skipped: later pairs are not asked for.
    fn reached_max_scans(&self, metrics: &SequenceMetrics) -> bool {
        self.max_scans
            .is_some_and(|n| metrics.scans().len() + metrics.skipped().len() >= n)
    }
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            prediction_topic: crate::mcap_io::topics::COMPLETION_POINTS.to_string(),
            ground_truth_topic: crate::mcap_io::topics::GROUND_TRUTH_POINTS.to_string(),
            metrics: MetricsConfig::default(),
            max_scans: None,
            scans: None,
        }
    }
}

/// Evaluates `input`; with `write`, also writes a copy with `/eval/metrics` added.
/// Frames where either cloud is empty, or that have no partner on the other topic, are skipped
/// with the reason recorded (never counted as zero); a NaN point is an error.
pub fn run_eval(
    input: &Path,
    options: &EvalOptions,
    write: Option<&Path>,
    on_scan: &mut dyn FnMut(usize),
) -> Result<SequenceMetrics> {
    if options.prediction_topic == options.ground_truth_topic {
        return Err(Error::invalid(format!(
            "--prediction and --ground-truth are both {}: compare two different topics",
            options.prediction_topic
        )));
    }
    let mut metrics = SequenceMetrics::new();
    let mut pairer = TopicPairer::new(&options.prediction_topic, &options.ground_truth_topic);
    let input = StageInput::open(input)?;
    let mut out = match write {
        Some(path) => Some(input.output(path, &McapOptions::default(), &[EVAL_METRICS])?),
        None => None,
    };
    let channel = match out.as_mut() {
        Some(o) => Some(o.add_json_channel(
            EVAL_METRICS,
            "lidar-mcap.FrameMetrics",
            METRICS_JSON_SCHEMA,
        )?),
        None => None,
    };
    let range = options.scans.unwrap_or(ScanRange::ALL);
    let mut done = 0usize;
    // Pairs whose ground truth is in the range, evaluated or skipped.
    let mut paired_in_range = 0;
    input.stream(|event| {
        if let Some(o) = out.as_mut() {
            o.copy(&event)?;
        }
        let Some(pair) = pairer.offer(&event)? else {
            return Ok(());
        };
        let this = pair.second_index as usize;
        if !range.contains(this) || options.reached_max_scans(&metrics) {
            return Ok(());
        }
        paired_in_range += 1;
        let stamp = pair.timestamp_nanos;
        if pair.first.is_empty() || pair.second.is_empty() {
            let which = if pair.first.is_empty() {
                &options.prediction_topic
            } else {
                &options.ground_truth_topic
            };
            metrics.skip(stamp, format!("{which} is empty"));
            return Ok(());
        }
        let frame = evaluate_scan(&pair.first.points, &pair.second.points, &options.metrics)
            .map_err(|e| Error::invalid(format!("frame at {stamp} ns: {e}")))?;
        if let (Some(o), Some(ch)) = (out.as_mut(), channel) {
            let mut json = frame.to_json();
            json.insert("timestamp_ns".into(), serde_json::json!(stamp));
            let bytes = serde_json::to_vec(&json).map_err(|e| Error::invalid(e.to_string()))?;
            o.write_raw(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: this as u32,
                    log_time: stamp,
                    publish_time: stamp,
                },
                &bytes,
            )?;
        }
        metrics.add(stamp, frame);
        done += 1;
        on_scan(done);
        Ok(())
    })?;
    // Ground truth is indexed 0.. on its topic, so the range holds this many of them.
    let ground_truth_in_range = range.len_of(pairer.seen_second() as usize);
    let unpaired = pairer.finish()?;
    // With `--scans`, a prediction without ground truth has no index to select it by.
    let unpaired_first: &[u64] = if options.scans.is_some() {
        &[]
    } else {
        &unpaired.first_only
    };
    for &stamp in unpaired_first {
        metrics.skip(
            stamp,
            format!(
                "no {} message with this timestamp",
                options.ground_truth_topic
            ),
        );
    }
    // Ground truth without a prediction is a scan that was not completed (`complete --limit`),
    // not a failed one; past `--max-scans` it was never asked for.
    if !options.reached_max_scans(&metrics) {
        metrics.count_without_prediction(if options.scans.is_some() {
            ground_truth_in_range - paired_in_range
        } else {
            unpaired.second_only.len()
        });
    }
    if let Some(mut o) = out {
        let summary = metrics.summary()?;
        o.write_record(&EvalRecord {
            prediction_topic: options.prediction_topic.clone(),
            ground_truth_topic: options.ground_truth_topic.clone(),
            emd_points: options.metrics.emd_points,
            metrics: summary
                .to_json()
                .into_iter()
                .map(|(k, v)| (k, v.to_string()))
                .collect(),
        })?;
        o.finish()?;
    }
    Ok(metrics)
}
