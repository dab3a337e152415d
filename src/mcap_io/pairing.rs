//! The one timestamp join of the project: two streams of messages matched by their stamps while
//! streaming, with a bounded window of messages waiting for their partner.
//!
//! Every producer this project reads writes partners close together (ingest writes a scan's
//! transform right after the scan, `map` a scan's ground truth right after it, `complete` a
//! completion right after its scan), so only a handful ever wait and memory stays bounded by the
//! window, not by the file. What a caller does with a message given up is its own rule:
//! [`TopicPairer`] reports it as unpaired, [`ScanPairer`] calls a scan without a pose an error
//! and drops transforms that no scan asked for.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mcap::records::MessageHeader;

use super::pointcloud::decode_message;
use super::read::for_each_event;
use super::ros2::{self, TfTree};
use super::topics::{FRAME_TRANSFORM_SCHEMA, TRANSFORMS, WORLD_FRAME};
use super::transform::decode_transform;
use super::{ChannelInfo, InputEvent};
use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// Messages of one stream that may wait for their partner before the oldest is given up.
pub const WINDOW: usize = 64;

/// Stamps left without a partner: given up when the window was full, or still waiting at the end.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Unpaired {
    pub first_only: Vec<u64>,
    pub second_only: Vec<u64>,
}

/// Items of two streams joined by timestamp (one item per stamp and stream; a repeated stamp
/// replaces the waiting item).
#[derive(Debug, Clone)]
pub struct StampJoin<A, B> {
    first: BTreeMap<u64, A>,
    second: BTreeMap<u64, B>,
    window: usize,
    given_up: Unpaired,
}

impl<A, B> Default for StampJoin<A, B> {
    fn default() -> Self {
        Self::new(WINDOW)
    }
}

impl<A, B> StampJoin<A, B> {
    pub fn new(window: usize) -> Self {
        Self {
            first: BTreeMap::new(),
            second: BTreeMap::new(),
            window,
            given_up: Unpaired::default(),
        }
    }

    /// Offers an item of the first stream; returns it with its partner if that was waiting.
    pub fn first(&mut self, stamp: u64, item: A) -> Option<(A, B)> {
        if let Some(partner) = self.second.remove(&stamp) {
            return Some((item, partner));
        }
        self.first.insert(stamp, item);
        give_up_oldest(&mut self.first, self.window, &mut self.given_up.first_only);
        None
    }

    /// Offers an item of the second stream; returns its partner with it if that was waiting.
    pub fn second(&mut self, stamp: u64, item: B) -> Option<(A, B)> {
        if let Some(partner) = self.first.remove(&stamp) {
            return Some((partner, item));
        }
        self.second.insert(stamp, item);
        give_up_oldest(
            &mut self.second,
            self.window,
            &mut self.given_up.second_only,
        );
        None
    }

    /// Stamps given up so far because the window was full.
    pub fn given_up(&self) -> &Unpaired {
        &self.given_up
    }

    /// Items of the first stream waiting now.
    pub fn waiting_first(&self) -> usize {
        self.first.len()
    }

    /// The oldest stamp of the first stream still waiting.
    pub fn oldest_first(&self) -> Option<u64> {
        self.first.keys().next().copied()
    }

    /// Ends the streams: every stamp without a partner, sorted.
    pub fn finish(self) -> Unpaired {
        let mut unpaired = self.given_up;
        unpaired.first_only.extend(self.first.keys());
        unpaired.second_only.extend(self.second.keys());
        unpaired.first_only.sort_unstable();
        unpaired.second_only.sort_unstable();
        unpaired
    }
}

fn give_up_oldest<T>(waiting: &mut BTreeMap<u64, T>, window: usize, given_up: &mut Vec<u64>) {
    while waiting.len() > window {
        if let Some((stamp, _)) = waiting.pop_first() {
            given_up.push(stamp);
        }
    }
}

/// The one rule for stamps that repeat on a topic: every stage pairs a scan with its pose,
/// ground truth and completion by its stamp, so two messages of one topic with one stamp could
/// not be told apart (the join would keep one silently). An error names both.
#[derive(Debug, Default, Clone)]
pub struct RepeatedStamps {
    first_index: HashMap<u64, u64>,
}

impl RepeatedStamps {
    /// Records message `index` of `topic` at `stamp`; errors if an earlier message had it.
    pub fn check(&mut self, topic: &str, index: u64, stamp: u64) -> Result<()> {
        match self.first_index.insert(stamp, index) {
            Some(earlier) => Err(Error::invalid(format!(
                "{topic}: messages {earlier} and {index} have the same timestamp {stamp} ns; \
                 each scan needs its own (they are paired by it)"
            ))),
            None => Ok(()),
        }
    }
}

/// Clouds of the two topics with the same timestamp.
#[derive(Debug, Clone)]
pub struct CloudPair {
    pub timestamp_nanos: u64,
    pub first: Cloud,
    pub second: Cloud,
    /// The second cloud's index on its topic, in file order (for ground truth written by `map`,
    /// the scan's index).
    pub second_index: u64,
}

/// Pairs the clouds of two topics (prediction ↔ ground truth for `eval`, scan ↔ ground truth
/// for `train`).
pub struct TopicPairer {
    first_topic: String,
    second_topic: String,
    join: StampJoin<(Cloud, u64), (Cloud, u64)>,
    seen: [u64; 2],
    repeats: [RepeatedStamps; 2],
}

impl TopicPairer {
    pub fn new(first_topic: &str, second_topic: &str) -> Self {
        Self {
            first_topic: first_topic.to_string(),
            second_topic: second_topic.to_string(),
            join: StampJoin::default(),
            seen: [0, 0],
            repeats: Default::default(),
        }
    }

    pub fn offer(&mut self, event: &InputEvent) -> Result<Option<CloudPair>> {
        let InputEvent::Message { channel, data, .. } = event else {
            return Ok(None);
        };
        let is_first = channel.topic == self.first_topic;
        if !is_first && channel.topic != self.second_topic {
            return Ok(None);
        }
        let slot = if is_first { 0 } else { 1 };
        let index = self.seen[slot];
        let what = format!("{} message {index}", channel.topic);
        self.seen[slot] += 1;
        let decoded = decode_message(channel, data, &what)?;
        let stamp = decoded.timestamp_nanos;
        self.repeats[slot].check(&channel.topic, index, stamp)?;
        let joined = if is_first {
            self.join.first(stamp, (decoded.cloud, index))
        } else {
            self.join.second(stamp, (decoded.cloud, index))
        };
        Ok(
            joined.map(|((first, _), (second, second_index))| CloudPair {
                timestamp_nanos: stamp,
                first,
                second,
                second_index,
            }),
        )
    }

    /// Messages seen so far on the second topic (the next one's `second_index`).
    pub fn seen_second(&self) -> u64 {
        self.seen[1]
    }

    /// Ends the stream: errors if a topic never appeared; reports timestamps left unpaired.
    pub fn finish(self) -> Result<Unpaired> {
        for (topic, n) in [
            (&self.first_topic, self.seen[0]),
            (&self.second_topic, self.seen[1]),
        ] {
            if n == 0 {
                return Err(Error::invalid(format!("no messages on {topic}")));
            }
        }
        Ok(self.join.finish())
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

/// A scan read back from MCAP with its pose.
#[derive(Debug, Clone)]
pub struct PosedScan {
    /// Header of the cloud message (its log time, sequence, channel).
    pub header: MessageHeader,
    pub frame_id: String,
    pub timestamp_nanos: u64,
    /// The fixed frame the pose is in (`world` for ingest's files; for a ROS 2 log the frame
    /// `--world-frame` names or the fallback found).
    pub world_frame: String,
    pub world_from_lidar: Pose,
    pub cloud: Cloud,
}

/// Where the scans' poses come from.
enum ScanPoses {
    /// `foxglove.FrameTransform` on `/tf` with each scan's timestamp (ingest's convention),
    /// joined while streaming.
    Stamped(StampJoin<(MessageHeader, String, Cloud), Pose>),
    /// The log's tf2 tree, read before the scans: each scan's pose is the chain from the world
    /// frame to its `frame_id`, interpolated at its stamp.
    Tree {
        tree: TfTree,
        requested_world: Option<String>,
        /// The world frame of each cloud frame, resolved once.
        worlds: HashMap<String, String>,
    },
}

/// Pairs the scans of a topic with their poses: the `world → sensor` transforms on `/tf`, which
/// ingest writes right after each scan and other producers may put before it, or, in a ROS 2
/// log, the tf2 tree.
pub struct ScanPairer {
    topic: String,
    poses: ScanPoses,
    seen_scans: u64,
    repeats: RepeatedStamps,
    matched: bool,
    dropped_non_finite: u64,
}

impl ScanPairer {
    /// A pairer for ingest's convention only (stamped `foxglove.FrameTransform`).
    pub fn new(topic: &str) -> Self {
        Self {
            topic: topic.to_string(),
            poses: ScanPoses::Stamped(StampJoin::default()),
            seen_scans: 0,
            repeats: RepeatedStamps::default(),
            matched: false,
            dropped_non_finite: 0,
        }
    }

    /// The pairer for `input`: the tf2 tree when the file has `tf2_msgs/msg/TFMessage`
    /// messages (read now, in one pass), else stamped transforms. `world_frame` is the fixed
    /// frame of a tf2 tree (`None`: world, then map, then odom).
    pub fn for_input(
        input: &Path,
        summary: Option<&mcap::Summary>,
        topic: &str,
        world_frame: Option<&str>,
    ) -> Result<Self> {
        let mut pairer = Self::new(topic);
        let may_have_tree = summary.is_none_or(|s| {
            s.channels.values().any(|c| {
                c.schema
                    .as_ref()
                    .is_some_and(|schema| schema.name == ros2::TF_MESSAGE_SCHEMA)
            })
        });
        if may_have_tree && let Some(tree) = TfTree::read(input)? {
            pairer.poses = ScanPoses::Tree {
                tree,
                requested_world: world_frame.map(str::to_string),
                worlds: HashMap::new(),
            };
        } else if let Some(world) = world_frame
            && world != WORLD_FRAME
        {
            return Err(Error::invalid(format!(
                "{}: --world-frame {world:?}: the file has no tf2 transforms; its poses are {WORLD_FRAME} → sensor on {TRANSFORMS}",
                input.display()
            )));
        }
        Ok(pairer)
    }

    /// A pairer with this one's topic and pose source (the tf2 tree is not read again) and
    /// nothing offered yet, for a second pass over the same input.
    pub fn restarted(&self) -> Self {
        let poses = match &self.poses {
            ScanPoses::Stamped(_) => ScanPoses::Stamped(StampJoin::default()),
            ScanPoses::Tree {
                tree,
                requested_world,
                worlds,
            } => ScanPoses::Tree {
                tree: tree.clone(),
                requested_world: requested_world.clone(),
                worlds: worlds.clone(),
            },
        };
        Self {
            poses,
            ..Self::new(&self.topic)
        }
    }

    /// Whether this channel carries the scans.
    pub fn is_scan_channel(&self, channel: &ChannelInfo) -> bool {
        channel.topic == self.topic
    }

    /// Points dropped so far for a non-finite coordinate.
    pub fn dropped_non_finite(&self) -> u64 {
        self.dropped_non_finite
    }

    /// Offers an event; returns a scan when one is complete. A scan whose transform does not
    /// come within the window (or that the tree cannot place) is an error; a transform no scan
    /// asked for is dropped.
    pub fn offer(&mut self, event: &InputEvent) -> Result<Option<PosedScan>> {
        let InputEvent::Message {
            channel,
            header,
            data,
        } = event
        else {
            return Ok(None);
        };
        if channel.topic == self.topic {
            self.matched = true;
            let index = self.seen_scans;
            let what = format!("{} message {index}", channel.topic);
            self.seen_scans += 1;
            let decoded = decode_message(channel, data, &what)?;
            self.dropped_non_finite += decoded.dropped_non_finite as u64;
            let stamp = decoded.timestamp_nanos;
            self.repeats.check(&channel.topic, index, stamp)?;
            return match &mut self.poses {
                ScanPoses::Stamped(join) => {
                    let joined = join.first(stamp, (*header, decoded.frame_id, decoded.cloud));
                    if let Some(&first) = join.given_up().first_only.first() {
                        return Err(Error::invalid(format!(
                            "{}: {} scans have no {} transform with the same timestamp (first at {} ns)",
                            self.topic,
                            join.waiting_first() + join.given_up().first_only.len(),
                            TRANSFORMS,
                            first
                        )));
                    }
                    Ok(joined.map(|item| posed(stamp, WORLD_FRAME.into(), item)))
                }
                ScanPoses::Tree {
                    tree,
                    requested_world,
                    worlds,
                } => {
                    let frame = decoded.frame_id;
                    let place = |e: Error| {
                        Error::invalid(format!("{what} at {stamp} ns in frame {frame:?}: {e}"))
                    };
                    if frame.is_empty() {
                        return Err(place(Error::invalid("the cloud has no frame_id")));
                    }
                    let world = match worlds.get(&frame) {
                        Some(w) => w.clone(),
                        None => {
                            let w = tree
                                .world_frame(requested_world.as_deref(), &frame)
                                .map_err(place)?;
                            worlds.insert(frame.clone(), w.clone());
                            w
                        }
                    };
                    let pose = tree.lookup(&world, &frame, stamp).map_err(place)?;
                    Ok(Some(posed(
                        stamp,
                        world,
                        ((*header, frame, decoded.cloud), pose),
                    )))
                }
            };
        }
        if let ScanPoses::Stamped(join) = &mut self.poses
            && channel.topic == TRANSFORMS
            && channel.schema_name() == FRAME_TRANSFORM_SCHEMA
        {
            let tf = decode_transform(data, TRANSFORMS)?;
            let stamp = tf.timestamp_nanos;
            return Ok(join
                .second(stamp, tf.parent_from_child)
                .map(|item| posed(stamp, WORLD_FRAME.into(), item)));
        }
        Ok(None)
    }

    /// Call at the end of the input: errors if no scan channel existed or scans lacked poses.
    pub fn finish(&self) -> Result<()> {
        if !self.matched {
            return Err(Error::invalid(format!(
                "no messages on {} (a foxglove.PointCloud or sensor_msgs/msg/PointCloud2 topic)",
                self.topic
            )));
        }
        if let ScanPoses::Stamped(join) = &self.poses
            && let Some(stamp) = join.oldest_first()
        {
            return Err(Error::invalid(format!(
                "{} scans on {} have no {} transform (first at {} ns)",
                join.waiting_first(),
                self.topic,
                TRANSFORMS,
                stamp
            )));
        }
        Ok(())
    }
}

fn posed(
    timestamp_nanos: u64,
    world_frame: String,
    ((header, frame_id, cloud), world_from_lidar): ((MessageHeader, String, Cloud), Pose),
) -> PosedScan {
    PosedScan {
        header,
        frame_id,
        timestamp_nanos,
        world_frame,
        world_from_lidar,
        cloud,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joins_in_either_order_and_gives_up_the_oldest_beyond_the_window() {
        let mut join: StampJoin<&str, u32> = StampJoin::new(2);
        assert!(join.first(10, "a").is_none());
        assert_eq!(join.second(10, 1), Some(("a", 1)));
        assert!(join.second(20, 2).is_none());
        assert_eq!(join.first(20, "b"), Some(("b", 2)));
        for stamp in [30, 40, 50] {
            assert!(join.first(stamp, "x").is_none());
        }
        assert_eq!(join.given_up().first_only, vec![30]);
        assert_eq!(join.waiting_first(), 2);
        assert!(join.second(5, 9).is_none());
        let unpaired = join.finish();
        assert_eq!(unpaired.first_only, vec![30, 40, 50]);
        assert_eq!(unpaired.second_only, vec![5]);
    }
}
