//! Summary-section reads: what `info` reports (channels, schemas, message counts, time range and
//! metadata, without decompressing a chunk, like `mcap info`), and the few summary facts the
//! stages need before their streaming pass (message counts for progress, the ids in use).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use crate::error::{Error, Result};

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
    let (summary, metadata) = read_summary_and_metadata(path)?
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
    let metadata = metadata.into_iter().map(|m| (m.name, m.metadata)).collect();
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

/// Schema and channel ids used by an input, from its summary when it has one; stages allocate
/// their new ids above these so nothing collides with records copied later.
pub fn ids_above(summary: Option<&mcap::Summary>) -> (u16, u16) {
    match summary {
        Some(s) => (
            s.schemas.keys().copied().max().unwrap_or(0),
            s.channels.keys().copied().max().unwrap_or(0),
        ),
        None => (0x7F00, 0x7F00),
    }
}

/// Messages on `topic` according to a summary's statistics (0 without them).
pub fn messages_on(summary: Option<&mcap::Summary>, topic: &str) -> u64 {
    let Some(s) = summary else { return 0 };
    let Some(stats) = &s.stats else { return 0 };
    s.channels
        .values()
        .filter(|c| c.topic == topic)
        .map(|c| {
            stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0)
        })
        .sum()
}

/// The summary section (no chunk is read), if the file has one.
pub fn read_summary(path: &Path) -> Result<Option<mcap::Summary>> {
    Ok(read_summary_and_metadata(path)?.map(|(summary, _)| summary))
}

/// Metadata records named in the summary's metadata index, read by offset.
pub fn read_metadata(path: &Path) -> Result<Vec<mcap::records::Metadata>> {
    Ok(read_summary_and_metadata(path)?
        .map(|(_, metadata)| metadata)
        .unwrap_or_default())
}

/// The summary section and the metadata records it indexes, from one open of the file.
pub fn read_summary_and_metadata(
    path: &Path,
) -> Result<Option<(mcap::Summary, Vec<mcap::records::Metadata>)>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    // SAFETY: the map is read-only and lives only inside this function; a concurrent truncation by
    // another process would fault, which is the accepted risk of every mmap-based MCAP reader.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let not_mcap = |e: mcap::McapError| {
        Error::invalid(format!("{}: not a readable MCAP file: {e}", path.display()))
    };
    let Some(summary) = mcap::Summary::read(&map).map_err(not_mcap)? else {
        return Ok(None);
    };
    let metadata = summary
        .metadata_indexes
        .iter()
        .map(|idx| mcap::read::metadata(&map, idx).map_err(not_mcap))
        .collect::<Result<Vec<_>>>()?;
    Ok(Some((summary, metadata)))
}
