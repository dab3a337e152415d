//! Pairs point clouds with their `world → sensor` transforms by timestamp while streaming. Ingest
//! writes each scan's transform right after the scan; other producers may put it before. Either
//! way only a handful of messages wait for their partner, so memory stays bounded.

use std::collections::BTreeMap;

use mcap::records::MessageHeader;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::mcap_io::pointcloud::decode_cloud;
use crate::mcap_io::topics::{FRAME_TRANSFORM_SCHEMA, POINT_CLOUD_SCHEMA, TRANSFORMS};
use crate::mcap_io::transform::decode_transform;
use crate::mcap_io::{ChannelInfo, InputEvent};

/// A scan read back from MCAP with its pose.
#[derive(Debug, Clone)]
pub struct PosedScan {
    /// Header of the PointCloud message (its log time, sequence, channel).
    pub header: MessageHeader,
    pub frame_id: String,
    pub timestamp_nanos: u64,
    pub world_from_lidar: Pose,
    pub cloud: Cloud,
}

/// How many scans or transforms may wait for their partner before we call the input broken.
const MAX_PENDING: usize = 64;

/// Feeds events in; get scans out once both halves have been seen.
pub struct ScanPairer {
    topic: String,
    pending_clouds: BTreeMap<u64, (MessageHeader, String, Cloud)>,
    pending_poses: BTreeMap<u64, Pose>,
    seen_scans: u64,
    matched: bool,
}

impl ScanPairer {
    pub fn new(topic: &str) -> Self {
        Self {
            topic: topic.to_string(),
            pending_clouds: BTreeMap::new(),
            pending_poses: BTreeMap::new(),
            seen_scans: 0,
            matched: false,
        }
    }

    /// Whether this channel carries the scans.
    pub fn is_scan_channel(&self, channel: &ChannelInfo) -> bool {
        channel.topic == self.topic
    }

    /// Offers an event; returns a scan when one is complete.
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
            if channel.schema_name() != POINT_CLOUD_SCHEMA || channel.message_encoding != "protobuf"
            {
                return Err(Error::invalid(format!(
                    "{}: schema {:?} ({}) is not a protobuf foxglove.PointCloud",
                    channel.topic,
                    channel.schema_name(),
                    channel.message_encoding
                )));
            }
            let what = format!("{} message {}", channel.topic, self.seen_scans);
            self.seen_scans += 1;
            let decoded = decode_cloud(data, &what)?;
            let stamp = decoded.timestamp_nanos;
            if let Some(pose) = self.pending_poses.remove(&stamp) {
                return Ok(Some(PosedScan {
                    header: *header,
                    frame_id: decoded.frame_id,
                    timestamp_nanos: stamp,
                    world_from_lidar: pose,
                    cloud: decoded.cloud,
                }));
            }
            self.pending_clouds
                .insert(stamp, (*header, decoded.frame_id, decoded.cloud));
            if self.pending_clouds.len() > MAX_PENDING {
                return Err(Error::invalid(format!(
                    "{}: {} scans have no {} transform with the same timestamp (first at {} ns)",
                    self.topic,
                    self.pending_clouds.len(),
                    TRANSFORMS,
                    self.pending_clouds.keys().next().copied().unwrap_or(0)
                )));
            }
        } else if channel.topic == TRANSFORMS && channel.schema_name() == FRAME_TRANSFORM_SCHEMA {
            let tf = decode_transform(data, TRANSFORMS)?;
            if let Some((header, frame_id, cloud)) = self.pending_clouds.remove(&tf.timestamp_nanos)
            {
                return Ok(Some(PosedScan {
                    header,
                    frame_id,
                    timestamp_nanos: tf.timestamp_nanos,
                    world_from_lidar: tf.parent_from_child,
                    cloud,
                }));
            }
            self.pending_poses
                .insert(tf.timestamp_nanos, tf.parent_from_child);
            while self.pending_poses.len() > MAX_PENDING {
                self.pending_poses.pop_first();
            }
        }
        Ok(None)
    }

    /// Call at the end of the input: errors if no scan channel existed or scans lacked poses.
    pub fn finish(&self) -> Result<()> {
        if !self.matched {
            return Err(Error::invalid(format!(
                "no messages on {} (a foxglove.PointCloud topic)",
                self.topic
            )));
        }
        if let Some(stamp) = self.pending_clouds.keys().next() {
            return Err(Error::invalid(format!(
                "{} scans on {} have no {} transform (first at {} ns)",
                self.pending_clouds.len(),
                self.topic,
                TRANSFORMS,
                stamp
            )));
        }
        Ok(())
    }
}
