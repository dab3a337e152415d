//! `eval`: pairs prediction and ground-truth clouds by timestamp and computes the completion
//! metrics per scan and over the sequence. Optionally copies the input with a per-scan
//! `/eval/metrics` JSON channel added, so Foxglove's plot panel can show them.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::pairing::{CloudPair, StampJoin, TopicPairer};
use crate::mcap_io::records::{EvalRecord, MapRecord, find_record};
use crate::mcap_io::topics::EVAL_METRICS;
use crate::mcap_io::{InputEvent, McapOptions, McapOutput, decode_message};
use crate::metrics::{KnownSpace, MetricsConfig, Observer, SequenceMetrics, evaluate_scan_known};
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
    /// The sensor's scans, for the unseen-region metrics (paired by timestamp); `None` leaves
    /// them out.
    pub scan_topic: Option<String>,
    /// Whether a file without `scan_topic` is an error (`--scan-topic` given) rather than a
    /// file whose unseen metrics are left out (a shard, say).
    pub require_scan_topic: bool,
    /// Evaluate only the pairs at these stamps (the scans every prediction of a comparison
    /// has); others are neither evaluated nor reported.
    pub only_stamps: Option<BTreeSet<u64>>,
    /// The scans that built the ground truth, for the known-space metrics
    /// ([`read_known_space`]); `None` leaves them out.
    pub known_space: Option<Arc<KnownSpace>>,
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
            scan_topic: Some(crate::mcap_io::topics::SCAN_POINTS.to_string()),
            require_scan_topic: false,
            only_stamps: None,
            known_space: None,
        }
    }
}

/// What one evaluation run did with the scan topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ScanTopicUse {
    /// The unseen metrics were computed against this topic.
    Used(String),
    /// The file has no such topic, so the unseen metrics were left out.
    Absent(String),
    /// No scan topic was asked for.
    NotAsked,
}

/// Where each evaluated scan goes: the sequence, and with `--write` the `/eval/metrics`
/// message.
struct Sink<'o, 'f> {
    metrics: SequenceMetrics,
    out: Option<(McapOutput, u16)>,
    config: &'o MetricsConfig,
    known_space: Option<&'o KnownSpace>,
    done: usize,
    on_scan: &'f mut dyn FnMut(usize),
}

impl Sink<'_, '_> {
    fn evaluate(&mut self, pair: &CloudPair, scan: Option<&Cloud>) -> Result<()> {
        let stamp = pair.timestamp_nanos;
        let at = |e: Error| Error::invalid(format!("frame at {stamp} ns: {e}"));
        let known = self
            .known_space
            .map(|k| k.known(stamp, &pair.first.points))
            .transpose()
            .map_err(at)?;
        let frame = evaluate_scan_known(
            &pair.first.points,
            &pair.second.points,
            scan.map(|s| s.points.as_slice()),
            known.as_deref(),
            self.config,
        )
        .map_err(at)?;
        if let Some((o, ch)) = self.out.as_mut() {
            let mut json = frame.to_json();
            json.insert("timestamp_ns".into(), serde_json::json!(stamp));
            let bytes = serde_json::to_vec(&json).map_err(|e| Error::invalid(e.to_string()))?;
            o.write_raw(
                &mcap::records::MessageHeader {
                    channel_id: *ch,
                    sequence: pair.second_index as u32,
                    log_time: stamp,
                    publish_time: stamp,
                },
                &bytes,
            )?;
        }
        self.metrics.add(stamp, frame);
        self.done += 1;
        (self.on_scan)(self.done);
        Ok(())
    }
}

/// The stamps of the clouds on each of `topics` (the stamp in the cloud, as the pairing uses),
/// in one pass: what several predictions are compared on before any is scored.
pub fn cloud_stamps(input: &Path, topics: &[&str]) -> Result<Vec<BTreeSet<u64>>> {
    let mut stamps = vec![BTreeSet::new(); topics.len()];
    let mut seen = vec![0usize; topics.len()];
    StageInput::open(input)?.stream(|event| {
        if let InputEvent::Message { channel, data, .. } = &event
            && let Some(i) = topics.iter().position(|t| *t == channel.topic)
        {
            let cloud = decode_message(
                channel,
                data,
                &format!("{} message {}", channel.topic, seen[i]),
            )?;
            seen[i] += 1;
            stamps[i].insert(cloud.timestamp_nanos);
        }
        Ok(())
    })?;
    Ok(stamps)
}

/// The scans of `input` on `scan_topic`, with their poses, as the observers of its ground truth
/// for the known-space metrics: all of them, less the scan evaluated when its
/// `lidar-mcap.map` record says `leave_one_out`. Refused for a file without that record (what
/// built the ground truth is then unknown) and for one whose scans are not the map's.
pub fn read_known_space(input: &Path, scan_topic: &str, margin: f32) -> Result<KnownSpace> {
    let metadata = crate::mcap_io::summary::read_metadata(input)?;
    let record: MapRecord = find_record(&metadata, input)?.ok_or_else(|| {
        Error::invalid(format!(
            "{}: no lidar-mcap.map record, so which scans built its ground truth is unknown (the known-space metrics need a file written by `lidar-mcap map`, or completed from one)",
            input.display()
        ))
    })?;
    let stage_input = StageInput::open(input)?;
    let mut pairer = stage_input.scan_pairer(scan_topic, None)?;
    let mut observers = Vec::new();
    stage_input.stream(|event| {
        if let Some(scan) = pairer.offer(&event)? {
            observers.push(Observer::new(
                scan.timestamp_nanos,
                scan.world_from_lidar,
                &scan.cloud.points,
            )?);
        }
        Ok(())
    })?;
    pairer.finish()?;
    // The record's counts tell the map's scans from another topic stamped like them (the
    // completion, the ground truth), which pairs with the same poses.
    let points: u64 = observers.iter().map(|o| o.points as u64).sum();
    if observers.len() != record.scans || points != record.points_in {
        return Err(Error::invalid(format!(
            "{}: its map was built from {} scans of {} points, and {scan_topic} holds {} with poses, of {points} points: the known-space metrics need the scans that built the ground truth (name their topic with --scan-topic)",
            input.display(),
            record.scans,
            record.points_in,
            observers.len()
        )));
    }
    Ok(KnownSpace {
        observers,
        leave_one_out: record.leave_one_out.unwrap_or(false),
        margin,
    })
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
    run_eval_with_scans(input, options, write, on_scan).map(|(m, _)| m)
}

/// [`run_eval`], also saying whether the unseen metrics were computed.
pub fn run_eval_with_scans(
    input: &Path,
    options: &EvalOptions,
    write: Option<&Path>,
    on_scan: &mut dyn FnMut(usize),
) -> Result<(SequenceMetrics, ScanTopicUse)> {
    if options.prediction_topic == options.ground_truth_topic {
        return Err(Error::invalid(format!(
            "--prediction and --ground-truth are both {}: compare two different topics",
            options.prediction_topic
        )));
    }
    let mut pairer = TopicPairer::new(&options.prediction_topic, &options.ground_truth_topic);
    let input = StageInput::open(input)?;
    // Without a summary section the topic's presence is unknown until the end: a named topic
    // is trusted (its pairs are skipped, with the reason, if it never comes), the default not.
    let scan_use = match (
        &options.scan_topic,
        options.scan_topic.as_deref().map(|t| input.has_topic(t)),
    ) {
        (None, _) => ScanTopicUse::NotAsked,
        (Some(topic), Some(Some(true))) => ScanTopicUse::Used(topic.clone()),
        (Some(topic), Some(None)) if options.require_scan_topic => {
            ScanTopicUse::Used(topic.clone())
        }
        (Some(topic), _) if options.require_scan_topic => {
            return Err(Error::invalid(format!(
                "{}: --scan-topic {topic}: the file has no such topic",
                input.path().display()
            )));
        }
        (Some(topic), _) => ScanTopicUse::Absent(topic.clone()),
    };
    let scan_topic = match &scan_use {
        ScanTopicUse::Used(t) => Some(t.as_str()),
        _ => None,
    };
    let out = match write {
        Some(path) => {
            let mut o = input.output(path, &McapOptions::default(), &[EVAL_METRICS])?;
            let ch =
                o.add_json_channel(EVAL_METRICS, "lidar-mcap.FrameMetrics", METRICS_JSON_SCHEMA)?;
            Some((o, ch))
        }
        None => None,
    };
    let mut sink = Sink {
        metrics: SequenceMetrics::new(),
        out,
        config: &options.metrics,
        known_space: options.known_space.as_deref(),
        done: 0,
        on_scan,
    };
    // Pairs waiting for their scan (or scans for their pair), when the scan is its own topic.
    let mut with_scans: StampJoin<CloudPair, Cloud> = StampJoin::default();
    let own_topic =
        scan_topic.filter(|t| *t != options.prediction_topic && *t != options.ground_truth_topic);
    let range = options.scans.unwrap_or(ScanRange::ALL);
    // Pairs whose ground truth is in the range, evaluated or skipped.
    let mut paired_in_range = 0;
    input.stream(|event| {
        if let Some((o, _)) = sink.out.as_mut() {
            o.copy(&event)?;
        }
        if let (Some(topic), InputEvent::Message { channel, data, .. }) = (own_topic, &event)
            && channel.topic == topic
        {
            let scan = decode_message(channel, data, &format!("{topic} message"))?;
            if let Some((pair, scan)) = with_scans.second(scan.timestamp_nanos, scan.cloud) {
                sink.evaluate(&pair, Some(&scan))?;
            }
            return Ok(());
        }
        let Some(pair) = pairer.offer(&event)? else {
            return Ok(());
        };
        let this = pair.second_index as usize;
        if !range.contains(this) || options.reached_max_scans(&sink.metrics) {
            return Ok(());
        }
        let stamp = pair.timestamp_nanos;
        if options
            .only_stamps
            .as_ref()
            .is_some_and(|s| !s.contains(&stamp))
        {
            return Ok(());
        }
        paired_in_range += 1;
        if pair.first.is_empty() || pair.second.is_empty() {
            let which = if pair.first.is_empty() {
                &options.prediction_topic
            } else {
                &options.ground_truth_topic
            };
            sink.metrics.skip(stamp, format!("{which} is empty"));
            return Ok(());
        }
        match scan_topic {
            None => sink.evaluate(&pair, None),
            // The scan is one of the pair's own clouds (the raw scan as the prediction).
            Some(t) if own_topic.is_none() => {
                let scan = if t == options.prediction_topic {
                    &pair.first
                } else {
                    &pair.second
                };
                sink.evaluate(&pair, Some(scan))
            }
            Some(_) => match with_scans.first(stamp, pair) {
                Some((pair, scan)) => sink.evaluate(&pair, Some(&scan)),
                None => Ok(()),
            },
        }
    })?;
    let Sink {
        mut metrics, out, ..
    } = sink;
    for stamp in with_scans.finish().first_only {
        metrics.skip(
            stamp,
            format!(
                "no {} message with this timestamp (the unseen metrics need it)",
                scan_topic.unwrap_or_default()
            ),
        );
    }
    // Ground truth is indexed 0.. on its topic, so the range holds this many of them.
    let ground_truth_in_range = range.len_of(pairer.seen_second() as usize);
    let unpaired = pairer.finish()?;
    // With `--scans`, a prediction without ground truth has no index to select it by.
    let unpaired_first: &[u64] = if options.scans.is_some() || options.only_stamps.is_some() {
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
    if !options.reached_max_scans(&metrics) && options.only_stamps.is_none() {
        metrics.count_without_prediction(if options.scans.is_some() {
            ground_truth_in_range - paired_in_range
        } else {
            unpaired.second_only.len()
        });
    }
    if let Some((mut o, _)) = out {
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
    Ok((metrics, scan_use))
}
