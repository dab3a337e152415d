//! `info`: channels, schemas, message counts, time range and metadata, from the summary section
//! only (no chunk is decompressed), like `mcap info`.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::mcap_io::read::{read_metadata, read_summary};

/// One channel of the summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    pub schema: String,
    pub message_encoding: String,
    pub messages: u64,
}

/// What `info` reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FileSummary {
    pub path: String,
    pub bytes: u64,
    pub messages: u64,
    pub chunks: u32,
    pub attachments: u32,
    pub start_time_ns: u64,
    pub end_time_ns: u64,
    pub duration_s: f64,
    pub channels: Vec<ChannelSummary>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

pub fn summarize(path: &Path) -> Result<FileSummary> {
    let bytes = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let summary = read_summary(path)?
        .ok_or_else(|| Error::format(path, "no summary section (was the file finished?)"))?;
    let stats = summary
        .stats
        .clone()
        .ok_or_else(|| Error::format(path, "the summary has no statistics record"))?;
    let mut channels: Vec<ChannelSummary> = summary
        .channels
        .values()
        .map(|c| ChannelSummary {
            id: c.id,
            topic: c.topic.clone(),
            schema: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            message_encoding: c.message_encoding.clone(),
            messages: stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0),
        })
        .collect();
    channels.sort_by_key(|c| c.id);
    let metadata = read_metadata(path)?
        .into_iter()
        .map(|m| (m.name, m.metadata))
        .collect();
    Ok(FileSummary {
        path: path.display().to_string(),
        bytes,
        messages: stats.message_count,
        chunks: stats.chunk_count,
        attachments: stats.attachment_count,
        start_time_ns: stats.message_start_time,
        end_time_ns: stats.message_end_time,
        duration_s: (stats
            .message_end_time
            .saturating_sub(stats.message_start_time)) as f64
            / 1e9,
        channels,
        metadata,
    })
}
