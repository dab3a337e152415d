//! What `info` reports: from the summary section alone on a fully indexed file (no chunk is
//! decompressed, like `mcap info`), completed from the data section for what the summary lacks.

use std::collections::BTreeMap;
use std::path::Path;

use super::contents::{AttachmentEntry, Contents, contents_from_data};
use crate::error::{Error, Result};

/// One channel of the file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    pub schema: String,
    /// 0 for a schemaless channel.
    pub schema_id: u16,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub messages: u64,
}

/// One schema of the file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SchemaSummary {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data_bytes: usize,
}

/// What `info` reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FileSummary {
    pub path: String,
    pub bytes: u64,
    pub messages: u64,
    pub chunks: u32,
    pub attachments: u32,
    /// `None` for a file without messages.
    pub start_time_ns: Option<u64>,
    pub end_time_ns: Option<u64>,
    pub duration_s: f64,
    pub schemas: Vec<SchemaSummary>,
    pub channels: Vec<ChannelSummary>,
    /// Each metadata record's entries by name (the last record of a repeated name).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Every metadata record's name in file order, repeats kept.
    pub metadata_names: Vec<String>,
    pub attachment_list: Vec<AttachmentEntry>,
    /// Whether everything came from the summary section; false when the data section was read
    /// for what the summary lacks (or the file has no summary section).
    pub indexed: bool,
}

impl From<&mcap::Schema<'_>> for SchemaSummary {
    fn from(s: &mcap::Schema<'_>) -> Self {
        Self {
            id: s.id,
            name: s.name.clone(),
            encoding: s.encoding.clone(),
            data_bytes: s.data.len(),
        }
    }
}

impl ChannelSummary {
    fn of(c: &mcap::Channel<'_>, messages: u64) -> Self {
        Self {
            id: c.id,
            topic: c.topic.clone(),
            schema: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            schema_id: c.schema.as_ref().map_or(0, |s| s.id),
            message_encoding: c.message_encoding.clone(),
            metadata: c.metadata.clone(),
            messages,
        }
    }
}

/// What `info` reports of the file at `path`.
pub fn summarize(path: &Path) -> Result<FileSummary> {
    let (file, bytes) = crate::input::open(path)?;
    // SAFETY: as in `read_summary_and_metadata`.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let contents = match super::contents(path, &map)? {
        Some(c) => c,
        None => contents_from_data(path)?,
    };
    Ok(report(path, bytes, contents))
}

fn report(path: &Path, bytes: u64, contents: Contents) -> FileSummary {
    let Contents {
        summary,
        metadata,
        attachments,
        from_summary,
    } = contents;
    let stats = summary.stats.clone().unwrap_or_default();
    let mut schemas: Vec<SchemaSummary> = summary
        .schemas
        .values()
        .map(|s| s.as_ref().into())
        .collect();
    schemas.sort_by_key(|s| s.id);
    let counts = &stats.channel_message_counts;
    let mut channels: Vec<ChannelSummary> = summary
        .channels
        .values()
        .map(|c| ChannelSummary::of(c, counts.get(&c.id).copied().unwrap_or(0)))
        .collect();
    channels.sort_by_key(|c| c.id);
    let has_messages = stats.message_count > 0;
    let (start, end) = (stats.message_start_time, stats.message_end_time);
    FileSummary {
        path: path.display().to_string(),
        bytes,
        messages: stats.message_count,
        chunks: stats.chunk_count,
        attachments: attachments.len() as u32,
        start_time_ns: has_messages.then_some(start),
        end_time_ns: has_messages.then_some(end),
        duration_s: end.saturating_sub(start) as f64 / 1e9,
        schemas,
        channels,
        metadata_names: metadata.iter().map(|m| m.name.clone()).collect(),
        metadata: metadata.into_iter().map(|m| (m.name, m.metadata)).collect(),
        attachment_list: attachments,
        indexed: from_summary,
    }
}
