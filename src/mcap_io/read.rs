//! Streaming MCAP input over any byte source, with chunk and data-section CRCs checked: memory
//! holds one chunk at a time, never the file.

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use mcap::records::{MessageHeader, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::error::{Error, Result};

/// A schema seen in the input.
#[derive(Debug, Clone)]
pub struct SchemaInfo {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel seen in the input, with its schema.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: std::collections::BTreeMap<String, String>,
    pub schema: Option<Arc<SchemaInfo>>,
}

impl ChannelInfo {
    pub fn schema_name(&self) -> &str {
        self.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("")
    }
}

/// What the stream yields.
#[derive(Debug)]
pub enum InputEvent {
    /// A data-section record other than a message (schema, channel, attachment, metadata, private
    /// records). Summary-section repeats and indexes are not yielded: writers regenerate them.
    Record(Record<'static>),
    /// A message with its channel.
    Message {
        channel: Arc<ChannelInfo>,
        header: MessageHeader,
        data: Vec<u8>,
    },
}

/// Reads records in file order from a byte source.
pub struct McapInput<R: Read> {
    source: R,
    reader: LinearReader,
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    name: String,
    finished_data: bool,
}

impl McapInput<File> {
    /// A reader that starts at the record at byte `offset` (a chunk's start, from the summary's
    /// chunk index) and knows `summary`'s schemas and channels, which the records skipped over
    /// declared. Chunk CRCs are checked; the data section's CRC cannot be (part of it is not
    /// read).
    pub fn open_at(path: &Path, offset: u64, summary: &mcap::Summary) -> Result<Self> {
        use std::io::{Seek, SeekFrom};
        let (mut file, len) = crate::input::open(path)?;
        file.seek(SeekFrom::Start(offset))
            .map_err(|e| Error::io(path, e))?;
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(false)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(record_limit(len));
        let mut input = Self::with_options(file, path.display().to_string(), options);
        for schema in summary.schemas.values() {
            input.add_schema(schema.id, &schema.name, &schema.encoding, &schema.data);
        }
        for c in summary.channels.values() {
            let schema_id = c.schema.as_ref().map_or(0, |s| s.id);
            input
                .add_channel(c.id, schema_id, &c.topic, &c.message_encoding, &c.metadata)
                .map_err(|e| input.fail(e))?;
        }
        Ok(input)
    }

    pub fn open(path: &Path) -> Result<Self> {
        let (file, len) = crate::input::open(path)?;
        Ok(Self::with_limit(
            file,
            path.display().to_string(),
            record_limit(len),
        ))
    }
}

/// The longest record (or decompressed chunk) a file of `file_bytes` may hold: no record is
/// longer than its file, and a chunk decompresses to at most a few times its size, so a record
/// declaring 2^60 bytes is an error before anything is allocated.
pub fn record_limit(file_bytes: u64) -> usize {
    usize::try_from(file_bytes.max(MIN_RECORD_LIMIT)).unwrap_or(usize::MAX)
}

/// The record limit of small files (and of sources of unknown size): room for any chunk a
/// writer makes (the `mcap` crate's default chunk is 4 MiB, ours 4 MiB).
const MIN_RECORD_LIMIT: u64 = 64 << 20;

impl<R: Read> McapInput<R> {
    /// `name` is used in error messages. Records are limited to [`record_limit`] of an unknown
    /// size.
    pub fn new(source: R, name: String) -> Self {
        Self::with_limit(source, name, record_limit(0))
    }

    /// A reader that refuses records longer than `record_limit` bytes.
    pub fn with_limit(source: R, name: String, record_limit: usize) -> Self {
        let options = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(record_limit);
        Self::with_options(source, name, options)
    }

    fn with_options(source: R, name: String, options: LinearReaderOptions) -> Self {
        Self {
            source,
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            name,
            finished_data: false,
        }
    }

    /// Registers a schema (from a Schema record, or a summary's schemas).
    fn add_schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) {
        let info = Arc::new(SchemaInfo {
            id,
            name: name.to_string(),
            encoding: encoding.to_string(),
            data: data.to_vec(),
        });
        self.schemas.insert(id, info);
    }

    /// Registers a channel (from a Channel record, or a summary's channels); its schema must
    /// have been registered.
    fn add_channel(
        &mut self,
        id: u16,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &std::collections::BTreeMap<String, String>,
    ) -> std::result::Result<(), String> {
        let schema = if schema_id == 0 {
            None
        } else {
            Some(self.schemas.get(&schema_id).cloned().ok_or_else(|| {
                format!("channel {id} ({topic}) refers to unknown schema {schema_id}")
            })?)
        };
        self.channels.insert(
            id,
            Arc::new(ChannelInfo {
                id,
                topic: topic.to_string(),
                message_encoding: message_encoding.to_string(),
                metadata: metadata.clone(),
                schema,
            }),
        );
        Ok(())
    }

    fn fail(&self, e: impl std::fmt::Display) -> Error {
        Error::invalid(format!("{}: not a readable MCAP file: {e}", self.name))
    }

    /// The next event, or `None` at the end of the file.
    pub fn next_event(&mut self) -> Option<Result<InputEvent>> {
        loop {
            let event = match self.reader.next_event()? {
                Ok(ev) => ev,
                Err(e) => return Some(Err(self.fail(e))),
            };
            let record = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need);
                    match self.source.read(buf) {
                        Ok(n) => {
                            self.reader.notify_read(n);
                            continue;
                        }
                        Err(e) => return Some(Err(Error::io(&self.name, e))),
                    }
                }
                // Opcode 0 is reserved and no writer emits it: a run of them is zero-filled
                // garbage (2 GB of zeros would otherwise be 238 million empty records).
                LinearReadEvent::Record { opcode: 0, .. } => {
                    return Some(Err(
                        self.fail("a record with the reserved opcode 0x00 (zero-filled data?)")
                    ));
                }
                LinearReadEvent::Record { opcode, data } => {
                    match super::guard::parse(opcode, data) {
                        Ok(r) => r.into_owned(),
                        Err(e) => return Some(Err(self.fail(e))),
                    }
                }
            };
            if self.finished_data {
                continue; // summary section: repeats of what we already yielded, and indexes
            }
            match record {
                Record::DataEnd(_) => {
                    self.finished_data = true;
                }
                Record::Header(_)
                | Record::Footer(_)
                | Record::MessageIndex(_)
                | Record::ChunkIndex(_)
                | Record::AttachmentIndex(_)
                | Record::Statistics(_)
                | Record::MetadataIndex(_)
                | Record::SummaryOffset(_)
                | Record::Chunk { .. } => {}
                Record::Schema { header, data } => {
                    self.add_schema(header.id, &header.name, &header.encoding, &data);
                    return Some(Ok(InputEvent::Record(Record::Schema { header, data })));
                }
                Record::Channel(ch) => {
                    let added = self.add_channel(
                        ch.id,
                        ch.schema_id,
                        &ch.topic,
                        &ch.message_encoding,
                        &ch.metadata,
                    );
                    if let Err(e) = added {
                        return Some(Err(self.fail(e)));
                    }
                    return Some(Ok(InputEvent::Record(Record::Channel(ch))));
                }
                Record::Message { header, data } => {
                    let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                        return Some(Err(
                            self.fail(format!("message on unknown channel {}", header.channel_id))
                        ));
                    };
                    return Some(Ok(InputEvent::Message {
                        channel,
                        header,
                        data: data.into_owned(),
                    }));
                }
                other => return Some(Ok(InputEvent::Record(other))),
            }
        }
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

/// Copies non-message records (schemas, channels, attachments, metadata, private records) to an
/// output, keeping their ids, so a stage's output holds every input record.
pub fn copy_record(out: &mut super::McapOutput, record: &Record<'static>) -> Result<()> {
    let w = out.writer();
    match record {
        Record::Schema { header, data } => {
            w.add_schema_with_id(header.id, &header.name, &header.encoding, data)?;
        }
        Record::Channel(ch) => {
            w.add_channel_with_id(
                ch.id,
                ch.schema_id,
                &ch.topic,
                &ch.message_encoding,
                &ch.metadata,
            )?;
        }
        Record::Attachment { header, data, .. } => {
            w.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name.clone(),
                media_type: header.media_type.clone(),
                data: std::borrow::Cow::Borrowed(data),
            })?;
        }
        Record::Metadata(m) => w.write_metadata(m)?,
        Record::Unknown { opcode, data } if *opcode >= 0x80 => {
            w.write_private_record(*opcode, data, Default::default())?;
        }
        _ => {}
    }
    Ok(())
}
