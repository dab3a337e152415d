//! Summary-section reads: what `info` reports (channels, schemas, message counts, time range and
//! metadata, without decompressing a chunk, like `mcap info`), and the few summary facts the
//! stages need before their streaming pass (message counts for progress, the ids in use).

mod contents;
mod report;

use std::path::Path;

use crate::error::{Error, Result};

use contents::contents_of;
pub use contents::{AttachmentEntry, Contents, contents_from_data};
pub use report::{ChannelSummary, FileSummary, SchemaSummary, summarize};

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

/// The summary section and the header's profile (`ros2` for a rosbag2 file, empty for
/// ingest's; an output of the file keeps it), from one open of the file. The profile is empty
/// when the header cannot be read: the streaming pass reports why.
pub fn read_summary_and_profile(path: &Path) -> Result<(Option<mcap::Summary>, String)> {
    let (file, _) = crate::input::open(path)?;
    // SAFETY: as in `read_summary_and_metadata`.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let profile = profile_of(&map[..map.len().min(4096)]).unwrap_or_default();
    let summary = summary_and_metadata_of(path, &map)?.map(|(summary, _)| summary);
    Ok((summary, profile))
}

/// sha256 (hex) of a file's data-end record, summary section, summary offsets and footer, from
/// one open: the fingerprint a shard records of its input. The data-end record holds the data
/// section's CRC (when the writer computed it, as ours does), and the summary every channel,
/// the message counts and time range and every chunk's offset and sizes, so a change to the
/// data changes it; reading it costs no chunk. A file without a summary section is hashed whole.
pub fn summary_sha256(path: &Path) -> Result<String> {
    let (file, _) = crate::input::open(path)?;
    // SAFETY: as in `read_summary_and_metadata`.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let hashed = match summary_section(path, &map)? {
        Some(section) if !section.is_empty() => {
            let start = section.as_ptr() as usize - map.as_ptr() as usize;
            // DataEnd: opcode 0x0F, length 4, the data section's CRC.
            let data_end = start
                .checked_sub(DATA_END_BYTES)
                .filter(|&at| map[at] == 0x0F);
            &map[data_end.unwrap_or(start)..]
        }
        _ => &map[..],
    };
    Ok(crate::input::hex_sha256(hashed))
}

/// Where to start reading to reach the `n`-th message (from 0) on `topic`: the offset of the
/// chunk that holds it and how many messages on `topic` come before that chunk. Counted from
/// the chunks' message index records (opcode 0x07, length, channel id, then a u32 byte length of
/// 16-byte entries), read at the offsets the summary's chunk index gives. `None` (read from the
/// start) when the file has no usable indexes, or when their counts do not add up to the
/// summary's statistics (messages outside chunks, or an index that lies).
pub fn chunk_of_message(
    path: &Path,
    summary: &mcap::Summary,
    topic: &str,
    n: usize,
) -> Result<Option<(u64, usize)>> {
    let ids: Vec<u16> = summary
        .channels
        .values()
        .filter(|c| c.topic == topic)
        .map(|c| c.id)
        .collect();
    let total = messages_on(Some(summary), topic) as usize;
    if ids.is_empty() || total == 0 || summary.chunk_indexes.is_empty() {
        return Ok(None);
    }
    let (file, _) = crate::input::open(path)?;
    // SAFETY: as in `read_summary_and_metadata`.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let entries_at = |offset: u64| -> Option<usize> {
        let at = usize::try_from(offset).ok()?;
        let head = map.get(at..at.checked_add(1 + 8 + 2 + 4)?)?;
        let record_len = u64::from_le_bytes(head[1..9].try_into().ok()?);
        let bytes = u32::from_le_bytes(head[11..15].try_into().ok()?) as u64;
        (head[0] == 0x07 && bytes + 6 <= record_len && bytes.is_multiple_of(16))
            .then_some((bytes / 16) as usize)
    };
    let mut chunks: Vec<&mcap::records::ChunkIndex> = summary.chunk_indexes.iter().collect();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    let mut counts = Vec::with_capacity(chunks.len());
    for chunk in &chunks {
        let mut count = 0;
        for id in &ids {
            if let Some(&offset) = chunk.message_index_offsets.get(id) {
                let Some(entries) = entries_at(offset) else {
                    return Ok(None);
                };
                count += entries;
            }
        }
        counts.push(count);
    }
    if counts.iter().sum::<usize>() != total {
        return Ok(None);
    }
    let mut before = 0;
    for (chunk, count) in chunks.iter().zip(counts) {
        if before + count > n {
            return Ok(Some((chunk.chunk_start_offset, before)));
        }
        before += count;
    }
    Ok(None)
}

/// Magic, then the Header record (opcode 0x01, u64 length) whose first field is the profile.
fn profile_of(head: &[u8]) -> Option<String> {
    let rest = head.strip_prefix(mcap::MAGIC)?;
    let (&opcode, rest) = rest.split_first()?;
    let (_, rest) = rest.split_first_chunk::<8>()?;
    let (len, rest) = rest.split_first_chunk::<4>()?;
    let profile = rest.get(..u32::from_le_bytes(*len) as usize)?;
    (opcode == 0x01)
        .then(|| String::from_utf8(profile.to_vec()).ok())
        .flatten()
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
    let (file, _) = crate::input::open(path)?;
    // SAFETY: the map is read-only and lives only inside this function; a concurrent truncation by
    // another process would fault, which is the accepted risk of every mmap-based MCAP reader.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    summary_and_metadata_of(path, &map)
}

/// [`read_summary_and_metadata`] of a file's bytes; `path` names it in errors. A summary
/// that lacks records the file holds (channels or schemas only in the data section, no
/// statistics, no metadata index) is completed from one pass over the data section.
pub fn summary_and_metadata_of(
    path: &Path,
    map: &[u8],
) -> Result<Option<(mcap::Summary, Vec<mcap::records::Metadata>)>> {
    Ok(contents(path, map)?.map(|c| (c.summary, c.metadata)))
}

/// The file's [`Contents`], or `None` for a file without a summary section.
pub fn contents(path: &Path, map: &[u8]) -> Result<Option<Contents>> {
    match summary_section(path, map)? {
        Some(section) if !section.is_empty() => Ok(Some(contents_of(path, map, section)?)),
        _ => Ok(None),
    }
}

/// Bytes of a data-end record: opcode, length, data section CRC.
const DATA_END_BYTES: usize = 1 + 8 + 4;

/// Bytes of a footer record: opcode, length, summary start, summary offset start, summary CRC.
const FOOTER_BYTES: usize = 1 + 8 + 8 + 8 + 4;

/// The summary section of a file (empty when the footer records none), after checking what
/// `mcap::Summary::read` takes on trust: the magic at the start, the footer, the section's
/// bounds and its CRC where the footer records one. `None` for a file without the closing magic
/// and footer (a recording cut short), which has no summary to read.
fn summary_section<'a>(path: &Path, map: &'a [u8]) -> Result<Option<&'a [u8]>> {
    let bad = |what: String| Error::format(path, format!("not a readable MCAP file: {what}"));
    if !map.starts_with(mcap::MAGIC) {
        return Err(bad("no MCAP magic at the start".into()));
    }
    let magic = mcap::MAGIC.len();
    if map.len() < 2 * magic + FOOTER_BYTES || !map.ends_with(mcap::MAGIC) {
        return Ok(None);
    }
    let footer_at = map.len() - magic - FOOTER_BYTES;
    let footer = &map[footer_at..map.len() - magic];
    let u64_at = |i: usize| u64::from_le_bytes(footer[i..i + 8].try_into().unwrap_or([0; 8]));
    if footer[0] != 0x02 || u64_at(1) != 20 {
        return Err(bad("no footer record before the closing magic".into()));
    }
    let summary_start = u64_at(9);
    if summary_start == 0 {
        return Ok(Some(&[]));
    }
    let Some(start) = usize::try_from(summary_start)
        .ok()
        .filter(|&start| start <= footer_at)
    else {
        return Err(bad(format!(
            "the footer puts the summary at byte {summary_start}, past the footer at {footer_at}"
        )));
    };
    let stored = u32::from_le_bytes(footer[25..29].try_into().unwrap_or([0; 4]));
    // The CRC covers the summary section and the footer up to (not including) the CRC itself.
    if stored != 0 {
        let computed = crc32fast::hash(&map[start..footer_at + FOOTER_BYTES - 4]);
        if computed != stored {
            return Err(bad(format!(
                "summary section CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
            )));
        }
    }
    Ok(Some(&map[start..footer_at]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_chunk_of_a_message_through_the_indexes() {
        use crate::mcap_io::{McapOptions, McapOutput};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chunks.mcap");
        let options = McapOptions {
            chunk_size: 64,
            ..Default::default()
        };
        let mut out = McapOutput::create(&path, &options).unwrap();
        let scans = out.add_json_channel("/scans", "s", "{}").unwrap();
        let other = out.add_json_channel("/other", "o", "{}").unwrap();
        for i in 0..10u32 {
            let header = |channel_id| mcap::records::MessageHeader {
                channel_id,
                sequence: i,
                log_time: i as u64,
                publish_time: i as u64,
            };
            out.write_raw(&header(scans), &[b'x'; 100]).unwrap();
            out.write_raw(&header(other), &[b'y'; 10]).unwrap();
        }
        out.finish().unwrap();
        let summary = read_summary(&path).unwrap().unwrap();
        let mut chunks: Vec<u64> = summary
            .chunk_indexes
            .iter()
            .map(|c| c.chunk_start_offset)
            .collect();
        chunks.sort_unstable();
        assert!(chunks.len() >= 10, "one scan per chunk at least");
        // Reading from the returned chunk, the first /scans message is the n-th.
        for n in [0, 1, 5, 9] {
            let (offset, before) = chunk_of_message(&path, &summary, "/scans", n)
                .unwrap()
                .unwrap();
            let mut reader = crate::mcap_io::McapInput::open_at(&path, offset, &summary).unwrap();
            let first = std::iter::from_fn(|| reader.next_event())
                .map(Result::unwrap)
                .find_map(|e| match e {
                    crate::mcap_io::InputEvent::Message {
                        channel, header, ..
                    } if channel.topic == "/scans" => Some(header.sequence),
                    _ => None,
                })
                .unwrap();
            assert!(
                before <= n && first as usize == before,
                "{n}: {before} {first}"
            );
        }
        assert!(
            chunk_of_message(&path, &summary, "/scans", 10)
                .unwrap()
                .is_none()
        );
        assert!(
            chunk_of_message(&path, &summary, "/none", 0)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn reads_the_profile_of_a_header_and_nothing_of_garbage() {
        let mut head = mcap::MAGIC.to_vec();
        head.push(0x01);
        head.extend_from_slice(&20u64.to_le_bytes());
        head.extend_from_slice(&4u32.to_le_bytes());
        head.extend_from_slice(b"ros2");
        assert_eq!(profile_of(&head).as_deref(), Some("ros2"));
        assert_eq!(profile_of(&head[..head.len() - 1]), None);
        assert_eq!(profile_of(b"not an mcap file"), None);
    }
}
