//! Pairs the clouds of two topics by timestamp while streaming (prediction ↔ ground truth for
//! `eval`, scan ↔ ground truth for `train`). The map stage writes a scan's ground truth right after
//! it, so only a few messages ever wait for their partner.

use std::collections::BTreeMap;
use std::path::Path;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::pointcloud::decode_cloud;
use crate::mcap_io::topics::POINT_CLOUD_SCHEMA;
use crate::mcap_io::{ChannelInfo, InputEvent};
use crate::stages::copy::for_each_event;

/// Clouds of the two topics with the same timestamp.
#[derive(Debug, Clone)]
pub struct CloudPair {
    pub timestamp_nanos: u64,
    pub first: Cloud,
    pub second: Cloud,
}

/// What was left without a partner at the end of the input.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Unpaired {
    pub first_only: Vec<u64>,
    pub second_only: Vec<u64>,
}

/// The pairing state over a stream of events.
pub struct TopicPairer {
    first_topic: String,
    second_topic: String,
    first: BTreeMap<u64, Cloud>,
    second: BTreeMap<u64, Cloud>,
    seen: [u64; 2],
    /// Clouds older than this many messages behind the newest are given up as unpaired.
    window: usize,
    unpaired: Unpaired,
}

fn check_schema(channel: &ChannelInfo) -> Result<()> {
    if channel.schema_name() != POINT_CLOUD_SCHEMA || channel.message_encoding != "protobuf" {
        return Err(Error::invalid(format!(
            "{}: schema {:?} ({}) is not a protobuf foxglove.PointCloud",
            channel.topic,
            channel.schema_name(),
            channel.message_encoding
        )));
    }
    Ok(())
}

impl TopicPairer {
    pub fn new(first_topic: &str, second_topic: &str) -> Self {
        Self {
            first_topic: first_topic.to_string(),
            second_topic: second_topic.to_string(),
            first: BTreeMap::new(),
            second: BTreeMap::new(),
            seen: [0, 0],
            window: 256,
            unpaired: Unpaired::default(),
        }
    }

    pub fn offer(&mut self, event: &InputEvent) -> Result<Option<CloudPair>> {
        let InputEvent::Message { channel, data, .. } = event else {
            return Ok(None);
        };
        let is_first = channel.topic == self.first_topic;
        let is_second = channel.topic == self.second_topic;
        if !is_first && !is_second {
            return Ok(None);
        }
        check_schema(channel)?;
        let slot = if is_first { 0 } else { 1 };
        let what = format!("{} message {}", channel.topic, self.seen[slot]);
        self.seen[slot] += 1;
        let decoded = decode_cloud(data, &what)?;
        let stamp = decoded.timestamp_nanos;
        let (mine, other) = if is_first {
            (&mut self.first, &mut self.second)
        } else {
            (&mut self.second, &mut self.first)
        };
        if let Some(partner) = other.remove(&stamp) {
            let (first, second) = if is_first {
                (decoded.cloud, partner)
            } else {
                (partner, decoded.cloud)
            };
            return Ok(Some(CloudPair {
                timestamp_nanos: stamp,
                first,
                second,
            }));
        }
        mine.insert(stamp, decoded.cloud);
        while self.first.len() > self.window {
            if let Some((s, _)) = self.first.pop_first() {
                self.unpaired.first_only.push(s);
            }
        }
        while self.second.len() > self.window {
            if let Some((s, _)) = self.second.pop_first() {
                self.unpaired.second_only.push(s);
            }
        }
        Ok(None)
    }

    /// Ends the stream: errors if a topic never appeared; reports timestamps left unpaired.
    pub fn finish(mut self) -> Result<Unpaired> {
        for (topic, n) in [
            (&self.first_topic, self.seen[0]),
            (&self.second_topic, self.seen[1]),
        ] {
            if n == 0 {
                return Err(Error::invalid(format!("no messages on {topic}")));
            }
        }
        self.unpaired.first_only.extend(self.first.keys());
        self.unpaired.second_only.extend(self.second.keys());
        self.unpaired.first_only.sort_unstable();
        self.unpaired.second_only.sort_unstable();
        Ok(self.unpaired)
    }
}

/// Reads every pair of `first_topic` / `second_topic` clouds of a file, calling `f` per pair.
pub fn for_each_pair(
    input: &Path,
    first_topic: &str,
    second_topic: &str,
    mut f: impl FnMut(CloudPair) -> Result<()>,
) -> Result<Unpaired> {
    let mut pairer = TopicPairer::new(first_topic, second_topic);
    for_each_event(input, |event| {
        if let Some(pair) = pairer.offer(&event)? {
            f(pair)?;
        }
        Ok(())
    })?;
    pairer.finish()
}

/// Scan / ground-truth pairs of a file, cropped to what `config`'s model uses (so hundreds of
/// scans fit in memory), appended to `pairs`. Returns the timestamps left without a partner.
pub fn load_training_pairs(
    input: &Path,
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &crate::model::ModelConfig,
    pairs: &mut Vec<crate::model::TrainingPair>,
) -> Result<Unpaired> {
    use crate::model::preprocess::{crop_ground_truth, crop_scan};
    for_each_pair(input, scan_topic, ground_truth_topic, |pair| {
        pairs.push(crate::model::TrainingPair {
            scan: crop_scan(&pair.first.points, config),
            ground_truth: crop_ground_truth(&pair.second.points, config),
        });
        Ok(())
    })
}

/// Refiner training examples of a `complete` output: each coarse completion (`coarse_topic`)
/// with the scan (`scan_topic`) and ground truth (`ground_truth_topic`) of the same timestamp,
/// the scan and ground truth cropped to the refiner's range. One streaming pass: completions are
/// paired with their ground truth as [`for_each_pair`] does, and scans wait by timestamp for
/// their pair (or a pair for its scan). Returns the number of completions left without a scan or
/// ground truth.
pub fn load_refiner_examples(
    input: &Path,
    coarse_topic: &str,
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &crate::model::RefinerConfig,
    examples: &mut Vec<crate::model::RefinerExample>,
) -> Result<usize> {
    let before = examples.len();
    let mut pairer = TopicPairer::new(coarse_topic, ground_truth_topic);
    let mut scans = BTreeMap::new();
    let mut waiting = BTreeMap::new();
    let mut seen_scans = 0usize;
    for_each_event(input, |event| {
        if let InputEvent::Message { channel, data, .. } = &event
            && channel.topic == scan_topic
        {
            check_schema(channel)?;
            let scan = decode_cloud(data, &format!("{scan_topic} message {seen_scans}"))?;
            seen_scans += 1;
            let cropped = config.crop_scan(&scan.cloud.points);
            match waiting.remove(&scan.timestamp_nanos) {
                Some(pair) => examples.push(refiner_example(pair, cropped, config)),
                None => {
                    scans.insert(scan.timestamp_nanos, cropped);
                }
            }
            return Ok(());
        }
        if let Some(pair) = pairer.offer(&event)? {
            match scans.remove(&pair.timestamp_nanos) {
                Some(scan) => examples.push(refiner_example(pair, scan, config)),
                None => {
                    waiting.insert(pair.timestamp_nanos, pair);
                }
            }
        }
        Ok(())
    })?;
    let unpaired = pairer.finish()?;
    if seen_scans == 0 {
        return Err(Error::invalid(format!("no messages on {scan_topic}")));
    }
    if examples.len() == before {
        return Err(Error::invalid(format!(
            "{}: no {coarse_topic} message has a {scan_topic} scan and {ground_truth_topic} \
             with its timestamp (is it a `complete` output of a `map` output?)",
            input.display()
        )));
    }
    Ok(unpaired.first_only.len() + waiting.len())
}

fn refiner_example(
    pair: CloudPair,
    scan: Vec<crate::geometry::Point>,
    config: &crate::model::RefinerConfig,
) -> crate::model::RefinerExample {
    crate::model::RefinerExample {
        coarse: pair.first.points,
        scan,
        ground_truth: config.crop_ground_truth(&pair.second.points),
    }
}
