//! The shape every MCAP→MCAP stage shares: copy each input record unchanged (same ids, times and
//! sequence numbers) and append new channels whose ids are allocated above the input's, so copied
//! records never collide with ours.

use std::path::Path;

use mcap::records::MessageHeader;

use crate::error::Result;
use crate::mcap_io::read::{ids_above, read_summary};
use crate::mcap_io::{InputEvent, McapInput, McapOptions, McapOutput, copy_record};

/// The output side of a stage: the input's records plus new channels.
pub struct StageOutput {
    out: McapOutput,
    next_schema_id: u16,
    next_channel_id: u16,
}

impl StageOutput {
    /// Creates the output for a stage reading `input`.
    pub fn create(input: &Path, output: &Path, options: &McapOptions) -> Result<Self> {
        Self::create_after(read_summary(input)?.as_ref(), output, options)
    }

    /// Creates the output for a stage whose input has the summary `summary` (already read by
    /// the caller, so the input is not opened again for it).
    pub fn create_after(
        summary: Option<&mcap::Summary>,
        output: &Path,
        options: &McapOptions,
    ) -> Result<Self> {
        let (max_schema, max_channel) = ids_above(summary);
        Ok(Self {
            out: McapOutput::create(output, options)?,
            next_schema_id: max_schema.saturating_add(1),
            next_channel_id: max_channel.saturating_add(1),
        })
    }

    /// A new channel for Foxglove type `T` on `topic`.
    pub fn add_foxglove_channel<T: foxglove::Encode>(&mut self, topic: &str) -> Result<u16> {
        let schema =
            T::get_schema().ok_or_else(|| crate::Error::invalid("Foxglove type without schema"))?;
        self.add_channel(
            topic,
            &schema.name,
            &schema.encoding,
            &schema.data,
            &T::get_message_encoding(),
        )
    }

    /// A new JSON channel described by a JSON Schema.
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<u16> {
        use crate::mcap_io::topics::{JSON, JSON_SCHEMA};
        self.add_channel(
            topic,
            schema_name,
            JSON_SCHEMA,
            json_schema.as_bytes(),
            JSON,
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
        let schema_id = self.next_schema_id;
        self.next_schema_id = self.next_schema_id.saturating_add(1);
        let w = self.out.writer();
        w.add_schema_with_id(schema_id, name, encoding, data)?;
        let channel_id = self.next_channel_id;
        self.next_channel_id = self.next_channel_id.saturating_add(1);
        w.add_channel_with_id(
            channel_id,
            schema_id,
            topic,
            message_encoding,
            &Default::default(),
        )?;
        Ok(channel_id)
    }

    pub fn write_proto<M: prost::Message>(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        msg: &M,
    ) -> Result<()> {
        self.out.write_proto(channel_id, sequence, log_time, msg)
    }

    pub fn write_raw(&mut self, header: &MessageHeader, data: &[u8]) -> Result<()> {
        self.out.write_raw(header, data)
    }

    pub fn write_metadata(
        &mut self,
        name: &str,
        values: std::collections::BTreeMap<String, String>,
    ) -> Result<()> {
        self.out.write_metadata(name, values)
    }

    /// Copies one input event unchanged.
    pub fn copy(&mut self, event: &InputEvent) -> Result<()> {
        match event {
            InputEvent::Record(record) => copy_record(&mut self.out, record),
            InputEvent::Message { header, data, .. } => self.out.write_raw(header, data),
        }
    }

    pub fn finish(self) -> Result<u64> {
        self.out.finish()
    }
}

/// Streams every event of `input` to `f`.
pub fn for_each_event(input: &Path, mut f: impl FnMut(InputEvent) -> Result<()>) -> Result<()> {
    let mut reader = McapInput::open(input)?;
    while let Some(event) = reader.next_event() {
        f(event?)?;
    }
    Ok(())
}
