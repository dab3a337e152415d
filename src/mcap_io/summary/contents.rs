//! What a file holds, from its summary section where that says enough, completed from one pass
//! over the data section where it says less. Every summary record is optional in a valid MCAP:
//! a writer may leave out the repeated channels or schemas (they then stand only in the data
//! section, often inside chunks), the statistics, or any index. `mcap::Summary::read` refuses a
//! summary whose channel names a schema that stands only in the data section, and a summary
//! without channels would let a stage number its new channels over the input's.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use mcap::records::{self, Record};

use crate::error::{Error, Result};
use crate::mcap_io::read::{InputEvent, McapInput};

/// One attachment, from the attachment index or the attachment record itself.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AttachmentEntry {
    pub name: String,
    pub media_type: String,
    pub log_time: u64,
    pub size: u64,
}

/// The summary (completed), the metadata records and the attachments of a file.
#[derive(Debug)]
pub struct Contents {
    pub summary: mcap::Summary,
    /// Metadata records in file order, repeats kept.
    pub metadata: Vec<records::Metadata>,
    pub attachments: Vec<AttachmentEntry>,
    /// Whether the summary section said everything (the data section was not read).
    pub from_summary: bool,
}

/// What a summary lacks, so the data pass collects only that.
#[derive(Debug, Default, Clone, Copy)]
struct Lacking {
    statistics: bool,
    channels: bool,
    metadata: bool,
    attachments: bool,
}

impl Lacking {
    fn any(self) -> bool {
        self.statistics || self.channels || self.metadata || self.attachments
    }

    fn everything() -> Self {
        Self {
            statistics: true,
            channels: true,
            metadata: true,
            attachments: true,
        }
    }
}

/// A channel record whose schema the summary does not hold: resolved by the data pass.
type PendingChannel = records::Channel;

/// The contents of a file with a summary section (`section`, its bytes in `map`), completed
/// from the data section where the summary lacks something.
pub fn contents_of(path: &Path, map: &[u8], section: &[u8]) -> Result<Contents> {
    let (summary, pending) = parse_section(path, section)?;
    let lacking = lacking(&summary, &pending);
    let metadata = if lacking.metadata {
        Vec::new()
    } else {
        indexed_metadata(path, map, &summary)?
    };
    let attachments = if lacking.attachments {
        Vec::new()
    } else {
        summary
            .attachment_indexes
            .iter()
            .map(|a| AttachmentEntry {
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                log_time: a.log_time,
                size: a.data_size,
            })
            .collect()
    };
    let mut contents = Contents {
        summary,
        metadata,
        attachments,
        from_summary: !lacking.any(),
    };
    if lacking.any() {
        // The bytes already in hand (a mapped file, or a fuzzer's input), not the path again.
        let name = path.display().to_string();
        let limit = crate::mcap_io::read::record_limit(map.len() as u64);
        let input = McapInput::with_limit(std::io::Cursor::new(map), name, limit);
        fill_from_data(path, input, pending, &mut contents, lacking)?;
    }
    Ok(contents)
}

/// The contents of a file without a summary section, from one pass over its data.
pub fn contents_from_data(path: &Path) -> Result<Contents> {
    let mut contents = Contents {
        summary: mcap::Summary::default(),
        metadata: Vec::new(),
        attachments: Vec::new(),
        from_summary: false,
    };
    fill_from_data(
        path,
        McapInput::open(path)?,
        Vec::new(),
        &mut contents,
        Lacking::everything(),
    )?;
    Ok(contents)
}

/// The summary section's records, one by one; channels whose schema is not in it are returned
/// apart.
fn parse_section(path: &Path, section: &[u8]) -> Result<(mcap::Summary, Vec<PendingChannel>)> {
    let bad = |e: String| unreadable(path, e);
    let mut summary = mcap::Summary::default();
    let mut channels = Vec::new();
    for record in super::super::guard::records(section) {
        let (at, opcode, body) = record.map_err(bad)?;
        let record = super::super::guard::parse(opcode, body)
            .map_err(|e| bad(format!("summary record at byte {at}: {e}")))?;
        match record {
            Record::Schema { header, data } => {
                summary.schemas.insert(header.id, schema_of(header, data));
            }
            Record::Channel(c) => channels.push(c),
            Record::Statistics(s) => summary.stats = Some(s),
            Record::ChunkIndex(c) => summary.chunk_indexes.push(c),
            Record::AttachmentIndex(a) => summary.attachment_indexes.push(a),
            Record::MetadataIndex(m) => summary.metadata_indexes.push(m),
            _ => {}
        }
    }
    let pending = channels
        .into_iter()
        .filter_map(|c| add_channel(&mut summary, c).err())
        .collect();
    Ok((summary, pending))
}

fn unreadable(path: &Path, problem: String) -> Error {
    Error::invalid(format!(
        "{}: not a readable MCAP file: {problem}",
        path.display()
    ))
}

fn schema_of(
    header: records::SchemaHeader,
    data: std::borrow::Cow<'_, [u8]>,
) -> Arc<mcap::Schema<'static>> {
    Arc::new(mcap::Schema {
        id: header.id,
        name: header.name,
        encoding: header.encoding,
        data: data.into_owned().into(),
    })
}

/// Adds a channel whose schema is known (or which has none); gives it back otherwise.
fn add_channel(
    summary: &mut mcap::Summary,
    c: records::Channel,
) -> std::result::Result<(), PendingChannel> {
    let schema = match c.schema_id {
        0 => None,
        id => match summary.schemas.get(&id) {
            Some(s) => Some(s.clone()),
            None => return Err(c),
        },
    };
    summary.channels.entry(c.id).or_insert_with(|| {
        Arc::new(mcap::Channel {
            id: c.id,
            topic: c.topic,
            schema,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
        })
    });
    Ok(())
}

/// What the summary leaves out of what its statistics count; everything but chunk indexes
/// without statistics, which give no count to compare with.
fn lacking(summary: &mcap::Summary, pending: &[PendingChannel]) -> Lacking {
    let Some(stats) = &summary.stats else {
        return Lacking::everything();
    };
    let unknown_channel = stats
        .channel_message_counts
        .keys()
        .any(|id| !summary.channels.contains_key(id));
    Lacking {
        statistics: false,
        channels: !pending.is_empty()
            || unknown_channel
            || (stats.channel_count as usize) > summary.channels.len()
            || (stats.schema_count as usize) > summary.schemas.len(),
        metadata: (stats.metadata_count as usize) > summary.metadata_indexes.len(),
        attachments: (stats.attachment_count as usize) > summary.attachment_indexes.len(),
    }
}

/// The metadata records the summary's metadata index points at.
fn indexed_metadata(
    path: &Path,
    map: &[u8],
    summary: &mcap::Summary,
) -> Result<Vec<records::Metadata>> {
    let bad = |e: String| unreadable(path, e);
    let mut indexes: Vec<&records::MetadataIndex> = summary.metadata_indexes.iter().collect();
    indexes.sort_by_key(|m| m.offset);
    indexes
        .into_iter()
        .map(|idx| {
            let record = usize::try_from(idx.offset)
                .ok()
                .zip(usize::try_from(idx.length).ok())
                .and_then(|(at, len)| map.get(at..at.checked_add(len)?))
                .ok_or_else(|| bad("a metadata index points outside the file".into()))?;
            super::super::guard::check_section(record).map_err(bad)?;
            mcap::read::metadata(map, idx).map_err(|e| bad(e.to_string()))
        })
        .collect()
}

/// One pass over the data section, taking what `lacking` names: the schemas and channels the
/// summary left out, the metadata and attachment records, and statistics counted from the
/// messages (so `messages_on` and the seek by chunk work as on an indexed file).
fn fill_from_data(
    path: &Path,
    mut input: McapInput<impl std::io::Read>,
    pending: Vec<PendingChannel>,
    contents: &mut Contents,
    lacking: Lacking,
) -> Result<()> {
    let mut schemas: HashMap<u16, Arc<mcap::Schema<'static>>> = HashMap::new();
    let mut channels: BTreeMap<u16, records::Channel> = BTreeMap::new();
    let mut stats = records::Statistics::default();
    let (mut start, mut end) = (u64::MAX, 0u64);
    while let Some(event) = input.next_event() {
        match event? {
            InputEvent::Message { header, .. } => {
                stats.message_count += 1;
                *stats
                    .channel_message_counts
                    .entry(header.channel_id)
                    .or_default() += 1;
                start = start.min(header.log_time);
                end = end.max(header.log_time);
            }
            InputEvent::Record(Record::Schema { header, data }) => {
                schemas
                    .entry(header.id)
                    .or_insert_with(|| schema_of(header, data));
            }
            InputEvent::Record(Record::Channel(c)) => {
                channels.entry(c.id).or_insert(c);
            }
            InputEvent::Record(Record::Metadata(m)) => {
                stats.metadata_count += 1;
                if lacking.metadata {
                    contents.metadata.push(m);
                }
            }
            InputEvent::Record(Record::Attachment { header, data, .. }) => {
                stats.attachment_count += 1;
                if lacking.attachments {
                    contents.attachments.push(AttachmentEntry {
                        name: header.name,
                        media_type: header.media_type,
                        log_time: header.log_time,
                        size: data.len() as u64,
                    });
                }
            }
            InputEvent::Record(_) => {}
        }
    }
    let summary = &mut contents.summary;
    if lacking.channels || lacking.statistics {
        for (id, schema) in schemas {
            summary.schemas.entry(id).or_insert(schema);
        }
        for c in pending.into_iter().chain(channels.into_values()) {
            let (id, topic, schema_id) = (c.id, c.topic.clone(), c.schema_id);
            if add_channel(summary, c).is_err() {
                return Err(unreadable(
                    path,
                    format!(
                        "channel {id} ({topic}) refers to schema {schema_id}, which the file does \
                         not hold"
                    ),
                ));
            }
        }
    }
    if lacking.statistics {
        stats.message_start_time = if stats.message_count == 0 { 0 } else { start };
        stats.message_end_time = end;
        stats.schema_count = summary.schemas.len() as u16;
        stats.channel_count = summary.channels.len() as u32;
        stats.chunk_count = summary.chunk_indexes.len() as u32;
        summary.stats = Some(stats);
    }
    Ok(())
}
