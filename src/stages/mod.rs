//! Stages: streaming MCAP→MCAP transforms, each one shape. The input's summary is read once
//! (`mcap_io::summary`), its records stream through once (twice for `map`, which needs every
//! scan before it can crop any ground truth) and are copied unchanged, and the stage's new
//! channels go into an [`McapOutput::after_input`](crate::mcap_io::McapOutput::after_input),
//! numbered above the input's and renamed into place only when complete.

pub mod accumulate;
pub mod complete;
pub mod eval;
pub mod ingest;
pub mod map;
pub mod merge;
pub mod shard;

use std::path::Path;

use crate::error::{Error, Result};
use crate::mcap_io::pairing::ScanPairer;
use crate::mcap_io::ros2;
use crate::mcap_io::summary::{messages_on, read_summary_and_profile};
use crate::mcap_io::topics::{POINT_CLOUD_SCHEMA, PROTOBUF};
use crate::mcap_io::{CloudEncoding, InputEvent, McapOptions, McapOutput, for_each_event};

/// A stage's input: its path and its summary, read once when the stage starts.
pub struct StageInput<'a> {
    path: &'a Path,
    summary: Option<mcap::Summary>,
    /// The header's profile, which the output keeps.
    profile: String,
}

impl<'a> StageInput<'a> {
    /// Reads the summary section (no chunk); a file without one streams all the same.
    pub fn open(path: &'a Path) -> Result<Self> {
        let (summary, profile) = read_summary_and_profile(path)?;
        Ok(Self {
            path,
            summary,
            profile,
        })
    }

    pub fn path(&self) -> &'a Path {
        self.path
    }

    /// Messages on `topic` according to the summary (0 without statistics), for progress.
    pub fn messages_on(&self, topic: &str) -> usize {
        messages_on(self.summary.as_ref(), topic) as usize
    }

    /// Whether the summary has a channel on `topic`; `None` for a file without a summary
    /// section, whose channels are known only by reading it.
    pub fn has_topic(&self, topic: &str) -> Option<bool> {
        self.summary
            .as_ref()
            .map(|s| s.channels.values().any(|c| c.topic == topic))
    }

    pub fn summary(&self) -> Option<&mcap::Summary> {
        self.summary.as_ref()
    }

    /// The encoding of the clouds on `topic`, from the summary's channel (`None` when the
    /// summary does not have the topic, or has a schema that is no cloud).
    pub fn cloud_encoding(&self, topic: &str) -> Option<CloudEncoding> {
        let channel = self
            .summary
            .as_ref()?
            .channels
            .values()
            .find(|c| c.topic == topic)?;
        let schema = channel.schema.as_ref()?;
        match (schema.name.as_str(), channel.message_encoding.as_str()) {
            (POINT_CLOUD_SCHEMA, PROTOBUF) => Some(CloudEncoding::Protobuf),
            (ros2::POINT_CLOUD2_SCHEMA, ros2::CDR) => Some(CloudEncoding::Ros2),
            _ => None,
        }
    }

    /// The pairer of this input's scans on `topic` with their poses (the tf2 tree of a ROS 2
    /// log is read here, in one pass).
    pub fn scan_pairer(&self, topic: &str, world_frame: Option<&str>) -> Result<ScanPairer> {
        ScanPairer::for_input(self.path, self.summary.as_ref(), topic, world_frame)
    }

    /// One streaming pass over every record, in file order.
    pub fn stream(&self, f: impl FnMut(InputEvent) -> Result<()>) -> Result<()> {
        for_each_event(self.path, f)
    }

    /// Where a stage that needs only scans `first..` of `topic`, and none of the records before
    /// them, starts reading: the offset of the chunk holding scan `first` and the index of the
    /// first scan in it (`None`: from the start).
    pub fn seek_to_scan(&self, topic: &str, first: usize) -> Result<Option<(u64, usize)>> {
        match &self.summary {
            Some(summary) if first > 0 => {
                crate::mcap_io::summary::chunk_of_message(self.path, summary, topic, first)
            }
            _ => Ok(None),
        }
    }

    /// [`Self::stream`] until `f` says stop (`Ok(false)`): the rest of the file is not read.
    /// With `from` (a chunk's offset from [`Self::seek_to_scan`]) it starts there.
    pub fn stream_while(
        &self,
        from: Option<u64>,
        mut f: impl FnMut(InputEvent) -> Result<bool>,
    ) -> Result<()> {
        let mut reader = match (from, &self.summary) {
            (Some(offset), Some(summary)) => {
                crate::mcap_io::McapInput::open_at(self.path, offset, summary)?
            }
            _ => crate::mcap_io::McapInput::open(self.path)?,
        };
        while let Some(event) = reader.next_event() {
            if !f(event?)? {
                break;
            }
        }
        Ok(())
    }

    /// The stage's output at `path`: new channels numbered above this input's. Refuses an
    /// output that is the input, and an input that already has one of `new_topics` (a stage
    /// run on its own output would write a second channel of the same name).
    pub fn output(
        &self,
        path: &Path,
        options: &McapOptions,
        new_topics: &[&str],
    ) -> Result<McapOutput> {
        self.check_output(path, new_topics)?;
        McapOutput::after_input(self.summary.as_ref(), &self.profile, path, options)
    }

    /// The checks of [`Self::output`], for a stage that reads its input before it creates its
    /// output (`map`).
    pub fn check_output(&self, path: &Path, new_topics: &[&str]) -> Result<()> {
        crate::atomic::refuse_overwriting_inputs(path, [self.path])?;
        if let Some(summary) = &self.summary
            && let Some(channel) = summary
                .channels
                .values()
                .find(|c| new_topics.contains(&c.topic.as_str()))
        {
            return Err(Error::format(
                self.path,
                format!(
                    "already has a {} channel (is it this stage's output?); run the stage on its input",
                    channel.topic
                ),
            ));
        }
        Ok(())
    }
}
