//! An MCAP output that only appears at its final path once it is complete: records go to an
//! [`AtomicFile`] in the destination folder, renamed over the destination by
//! [`McapOutput::finish`]. A failed or interrupted stage leaves no half-written file behind.
//! Every MCAP→MCAP stage has the same shape on this side: copy each input record unchanged and
//! append new channels numbered above the input's ([`McapOutput::after_input`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use foxglove::messages::PointCloud;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use super::pointcloud::{CloudEncoding, Coloring, encode_cloud};
use super::read::{InputEvent, copy_record};
use super::records::{MetadataRecord, TOOL_VERSION_KEY, tool_version};
use super::ros2;
use super::summary::ids_above;
use crate::atomic::AtomicFile;
use crate::cloud::Cloud;
use crate::error::{Error, Result};

/// How outputs are chunked and compressed.
#[derive(Debug, Clone)]
pub struct McapOptions {
    /// zstd level (1 is fast and already shrinks float point data well).
    pub zstd_level: u32,
    pub chunk_size: u64,
    /// zstd worker threads compressing each chunk (at least 1). zstd's multi-threaded frames
    /// do not depend on the worker count, so the output is the same bytes for any value.
    pub compression_threads: u32,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self {
            zstd_level: 1,
            chunk_size: 4 * 1024 * 1024,
            compression_threads: default_threads() as u32,
        }
    }
}

/// `RAYON_NUM_THREADS` where set (what a scheduler such as the Ray driver gives a process, so
/// that it also bounds the zstd workers), else the machine's cores (1 where unknown).
pub fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// A channel of point clouds and the encoding its messages take.
#[derive(Debug, Clone, Copy)]
pub struct CloudChannel {
    pub id: u16,
    pub encoding: CloudEncoding,
}

/// A seekable MCAP writer bound to a temp file that becomes `path` on success.
///
/// Two ways to start one: [`McapOutput::create`] for a new file (the writer numbers schemas and
/// channels and shares identical schemas), and [`McapOutput::after_input`] for a stage's output,
/// which copies every input record with its own ids and so numbers its new schemas and channels
/// above the input's, where no copied record can collide with them.
pub struct McapOutput {
    writer: Writer<BufWriter<File>>,
    out: AtomicFile,
    /// The next schema and channel ids of a stage output; `None` for a new file.
    next_ids: Option<(u16, u16)>,
}

impl McapOutput {
    pub fn create(path: &Path, options: &McapOptions) -> Result<Self> {
        Self::create_with_profile(path, options, "")
    }

    /// [`Self::create`] with the header's `profile` (`ros2` for an output of a rosbag2 file,
    /// which ROS 2 readers such as `rosbags` require).
    fn create_with_profile(path: &Path, options: &McapOptions, profile: &str) -> Result<Self> {
        let out = AtomicFile::create(path)?;
        let file = out
            .file()
            .try_clone()
            .map_err(|e| Error::io(out.temp_path(), e))?;
        let writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(options.zstd_level)
            .compression_threads(options.compression_threads.max(1))
            .chunk_size(Some(options.chunk_size))
            .library(format!("lidar-mcap {}", env!("CARGO_PKG_VERSION")))
            .profile(profile)
            .create(BufWriter::with_capacity(1 << 20, file))?;
        Ok(Self {
            writer,
            out,
            next_ids: None,
        })
    }

    /// The output of a stage whose input has the summary `summary` and header profile
    /// `profile` (read once by the caller): new schema and channel ids start above the input's.
    pub fn after_input(
        summary: Option<&mcap::Summary>,
        profile: &str,
        path: &Path,
        options: &McapOptions,
    ) -> Result<Self> {
        let (max_schema, max_channel) = ids_above(summary);
        let mut output = Self::create_with_profile(path, options, profile)?;
        output.next_ids = Some((max_schema.saturating_add(1), max_channel.saturating_add(1)));
        Ok(output)
    }

    /// Registers a channel carrying a Foxglove protobuf type `T` on `topic`.
    pub fn add_foxglove_channel<T: foxglove::Encode>(&mut self, topic: &str) -> Result<u16> {
        let schema =
            T::get_schema().ok_or_else(|| Error::invalid("Foxglove type without schema"))?;
        self.add_channel(
            topic,
            &schema.name,
            &schema.encoding,
            &schema.data,
            &T::get_message_encoding(),
        )
    }

    /// Registers a JSON channel with a JSON Schema (Foxglove's plot panel reads these).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<u16> {
        self.add_channel(
            topic,
            schema_name,
            super::topics::JSON_SCHEMA,
            json_schema.as_bytes(),
            super::topics::JSON,
        )
    }

    fn add_channel(
        &mut self,
        topic: &str,
        name: &str,
        encoding: &str,
        data: &[u8],
        message_encoding: &str,
    ) -> Result<u16> {
        let metadata = BTreeMap::new();
        let Some((schema_id, channel_id)) = self.next_ids else {
            let schema_id = self.writer.add_schema(name, encoding, data)?;
            return Ok(self
                .writer
                .add_channel(schema_id, topic, message_encoding, &metadata)?);
        };
        self.writer
            .add_schema_with_id(schema_id, name, encoding, data)?;
        self.writer.add_channel_with_id(
            channel_id,
            schema_id,
            topic,
            message_encoding,
            &metadata,
        )?;
        self.next_ids = Some((schema_id.saturating_add(1), channel_id.saturating_add(1)));
        Ok(channel_id)
    }

    /// Registers `channel` with its own schema and channel ids (`merge`, which puts a shard's
    /// channels back with the ids the shard gave them). The schema is written once, however
    /// many channels share it.
    pub fn add_channel_as(&mut self, channel: &mcap::Channel) -> Result<()> {
        let schema_id = match &channel.schema {
            Some(schema) => {
                self.writer.add_schema_with_id(
                    schema.id,
                    &schema.name,
                    &schema.encoding,
                    &schema.data,
                )?;
                schema.id
            }
            None => 0,
        };
        self.writer.add_channel_with_id(
            channel.id,
            schema_id,
            &channel.topic,
            &channel.message_encoding,
            &channel.metadata,
        )?;
        Ok(())
    }

    /// Registers a channel of point clouds on `topic` in `encoding`.
    pub fn add_cloud_channel(
        &mut self,
        topic: &str,
        encoding: CloudEncoding,
    ) -> Result<CloudChannel> {
        let id = match encoding {
            CloudEncoding::Protobuf => self.add_foxglove_channel::<PointCloud>(topic)?,
            CloudEncoding::Ros2 => self.add_channel(
                topic,
                ros2::POINT_CLOUD2_SCHEMA,
                ros2::ROS2MSG,
                ros2::POINT_CLOUD2_DEFINITION.as_bytes(),
                ros2::CDR,
            )?,
        };
        Ok(CloudChannel { id, encoding })
    }

    /// Writes `cloud` (in `frame_id`, stamped `timestamp_nanos`) on a cloud channel.
    #[allow(clippy::too_many_arguments)]
    pub fn write_cloud(
        &mut self,
        channel: CloudChannel,
        sequence: u32,
        log_time: u64,
        cloud: &Cloud,
        frame_id: &str,
        timestamp_nanos: u64,
        coloring: Coloring,
    ) -> Result<()> {
        let bytes = match channel.encoding {
            CloudEncoding::Protobuf => prost::Message::encode_to_vec(&encode_cloud(
                cloud,
                frame_id,
                timestamp_nanos,
                coloring,
            )),
            CloudEncoding::Ros2 => {
                ros2::encode_point_cloud2(cloud, frame_id, timestamp_nanos, coloring)?
            }
        };
        self.write_raw(
            &MessageHeader {
                channel_id: channel.id,
                sequence,
                log_time,
                publish_time: log_time,
            },
            &bytes,
        )
    }

    /// Copies one input event unchanged (same ids, times and sequence numbers).
    pub fn copy(&mut self, event: &InputEvent) -> Result<()> {
        match event {
            InputEvent::Record(record) => copy_record(self, record),
            InputEvent::Message { header, data, .. } => self.write_raw(header, data),
        }
    }

    /// Writes a protobuf message on a registered channel; `log_time` doubles as publish time.
    pub fn write_proto<M: prost::Message>(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        msg: &M,
    ) -> Result<()> {
        let bytes = msg.encode_to_vec();
        self.write_raw(
            &MessageHeader {
                channel_id,
                sequence,
                log_time,
                publish_time: log_time,
            },
            &bytes,
        )
    }

    pub fn write_raw(&mut self, header: &MessageHeader, data: &[u8]) -> Result<()> {
        Ok(self.writer.write_to_known_channel(header, data)?)
    }

    /// Writes a metadata record with the tool version added.
    pub fn write_record<R: MetadataRecord>(&mut self, record: &R) -> Result<()> {
        let mut metadata = record.to_metadata();
        metadata.insert(TOOL_VERSION_KEY.to_string(), tool_version());
        Ok(self.writer.write_metadata(&Metadata {
            name: R::NAME.to_string(),
            metadata,
        })?)
    }

    /// Direct access for copying records with their original ids.
    pub fn writer(&mut self) -> &mut Writer<BufWriter<File>> {
        &mut self.writer
    }

    /// Writes the summary, flushes and renames the temp file to the destination. Returns the
    /// output size in bytes.
    pub fn finish(mut self) -> Result<u64> {
        self.writer.finish()?;
        let buf = self.writer.into_inner();
        buf.into_inner()
            .map_err(|e| Error::io(self.out.temp_path(), e.into_error()))?;
        self.out.commit()
    }
}
