//! An MCAP output that only appears at its final path once it is complete: records go to an
//! [`AtomicFile`] in the destination folder, renamed over the destination by
//! [`McapOutput::finish`]. A failed or interrupted stage leaves no half-written file behind.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::atomic::AtomicFile;
use crate::error::{Error, Result};

/// How outputs are chunked and compressed.
#[derive(Debug, Clone)]
pub struct McapOptions {
    /// zstd level (1 is fast and already shrinks float point data well).
    pub zstd_level: u32,
    pub chunk_size: u64,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self {
            zstd_level: 1,
            chunk_size: 4 * 1024 * 1024,
        }
    }
}

/// A seekable MCAP writer bound to a temp file that becomes `path` on success.
pub struct McapOutput {
    writer: Writer<BufWriter<File>>,
    out: AtomicFile,
}

impl McapOutput {
    pub fn create(path: &Path, options: &McapOptions) -> Result<Self> {
        let out = AtomicFile::create(path)?;
        let file = out
            .file()
            .try_clone()
            .map_err(|e| Error::io(out.temp_path(), e))?;
        let writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(options.zstd_level)
            .chunk_size(Some(options.chunk_size))
            .library(format!("lidar-mcap {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))?;
        Ok(Self { writer, out })
    }

    /// Registers a channel carrying a Foxglove protobuf type `T` on `topic`.
    pub fn add_foxglove_channel<T: foxglove::Encode>(&mut self, topic: &str) -> Result<u16> {
        let schema =
            T::get_schema().ok_or_else(|| Error::invalid("Foxglove type without schema"))?;
        let schema_id = self
            .writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)?;
        Ok(self.writer.add_channel(
            schema_id,
            topic,
            &T::get_message_encoding(),
            &BTreeMap::new(),
        )?)
    }

    /// Registers a JSON channel with a JSON Schema (Foxglove's plot panel reads these).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<u16> {
        let schema_id = self.writer.add_schema(
            schema_name,
            super::topics::JSON_SCHEMA,
            json_schema.as_bytes(),
        )?;
        Ok(self
            .writer
            .add_channel(schema_id, topic, super::topics::JSON, &BTreeMap::new())?)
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

    pub fn write_metadata(&mut self, name: &str, values: BTreeMap<String, String>) -> Result<()> {
        Ok(self.writer.write_metadata(&Metadata {
            name: name.to_string(),
            metadata: values,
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
