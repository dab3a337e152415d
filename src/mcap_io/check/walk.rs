//! The pass of `info --check` over a file's records, in order: CRCs, the records inside each
//! chunk and the message indexes after it are checked here; what the summary says of the
//! records is gathered into [`Facts`] and compared at the end (`cross.rs`).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

use mcap::records::{self, Record};

mod chunk;

use super::{CheckReport, MAX_PROBLEMS, Problem};
use crate::error::{Error, Result};

/// A chunk as the data section holds it, for its chunk index.
#[derive(Debug)]
pub(super) struct ChunkFacts {
    /// Bytes of the whole record (opcode and length included).
    pub record_bytes: u64,
    pub header: records::ChunkHeader,
    pub compressed_size: u64,
    pub message_index_offsets: BTreeMap<u16, u64>,
    /// Bytes of the message index records that follow it.
    pub message_index_bytes: u64,
}

/// What the pass counted and where, for the summary's checks.
#[derive(Debug, Default)]
pub(super) struct Facts {
    pub messages: u64,
    pub per_channel: BTreeMap<u16, u64>,
    pub start: u64,
    pub end: u64,
    pub schemas: BTreeSet<u16>,
    pub channels: BTreeSet<u16>,
    /// Attachment records by offset: their bytes and header, and their data's size.
    pub attachments: BTreeMap<u64, (u64, records::AttachmentHeader, u64)>,
    /// Metadata records by offset: their bytes and name.
    pub metadata: BTreeMap<u64, (u64, String)>,
    pub chunks: BTreeMap<u64, ChunkFacts>,
    /// Every summary-section record: opcode, offset, bytes.
    pub summary_records: Vec<(u8, u64, u64)>,
    pub statistics: Option<(u64, records::Statistics)>,
    pub chunk_indexes: Vec<(u64, records::ChunkIndex)>,
    pub attachment_indexes: Vec<(u64, records::AttachmentIndex)>,
    pub metadata_indexes: Vec<(u64, records::MetadataIndex)>,
    pub summary_offsets: Vec<(u64, records::SummaryOffset)>,
}

/// The chunk just read, while the message indexes after it are checked.
struct OpenChunk {
    offset: u64,
    /// Each message's offset inside the decompressed records: its channel and log time.
    messages: HashMap<u64, (u16, u64)>,
    per_channel: BTreeMap<u16, u64>,
    indexed: BTreeMap<u16, u64>,
    index_bytes: u64,
}

#[derive(PartialEq)]
enum Section {
    Data,
    Summary,
}

pub(super) struct Walk<R> {
    source: R,
    len: u64,
    path: PathBuf,
    at: u64,
    records: u64,
    data_crc: crc32fast::Hasher,
    summary_crc: crc32fast::Hasher,
    section: Section,
    summary_start: u64,
    open_chunk: Option<OpenChunk>,
    /// A problem after which nothing more can be read (the rest of the file is not records).
    fatal: bool,
    footer: Option<(u64, records::Footer)>,
    pub(super) facts: Facts,
    pub(super) problems: Vec<Problem>,
}

/// The kind of record an opcode names, for problem reports.
pub(super) fn kind(opcode: u8) -> &'static str {
    match opcode {
        0x01 => "header",
        0x02 => "footer",
        0x03 => "schema",
        0x04 => "channel",
        0x05 => "message",
        0x06 => "chunk",
        0x07 => "message index",
        0x08 => "chunk index",
        0x09 => "attachment",
        0x0A => "attachment index",
        0x0B => "statistics",
        0x0C => "metadata",
        0x0D => "metadata index",
        0x0E => "summary offset",
        0x0F => "data end",
        0x80.. => "private record",
        _ => "record",
    }
}

impl<R: Read> Walk<R> {
    pub fn new(source: R, len: u64, path: &Path) -> Self {
        Self {
            source,
            len,
            path: path.to_path_buf(),
            at: 0,
            records: 0,
            data_crc: crc32fast::Hasher::new(),
            summary_crc: crc32fast::Hasher::new(),
            section: Section::Data,
            summary_start: 0,
            open_chunk: None,
            fatal: false,
            footer: None,
            facts: Facts {
                start: u64::MAX,
                ..Facts::default()
            },
            problems: Vec::new(),
        }
    }

    pub(super) fn problem(&mut self, record: &str, offset: u64, problem: impl Into<String>) {
        if self.problems.len() <= MAX_PROBLEMS {
            self.problems.push(Problem {
                record: record.to_string(),
                offset,
                problem: problem.into(),
            });
        }
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<()> {
        self.source
            .read_exact(buf)
            .map_err(|e| Error::io(&self.path, e))?;
        self.at += buf.len() as u64;
        Ok(())
    }

    /// Reads every record; problems go into the report, only I/O failures are errors.
    pub fn run(&mut self) -> Result<()> {
        let mut magic = [0u8; 8];
        if self.len < 8 {
            self.problem("file", 0, "shorter than the MCAP magic");
            self.fatal = true;
            return Ok(());
        }
        self.read_exact(&mut magic)?;
        self.data_crc.update(&magic);
        if magic != *mcap::MAGIC {
            self.problem("file", 0, "no MCAP magic at the start");
            self.fatal = true;
            return Ok(());
        }
        while self.footer.is_none() && !self.fatal {
            self.next_record()?;
        }
        if !self.fatal {
            self.closing_magic()?;
        }
        Ok(())
    }

    fn next_record(&mut self) -> Result<()> {
        let offset = self.at;
        if self.len - offset < 9 {
            self.problem(
                "file",
                offset,
                "the file ends without a footer and closing magic (truncated?)",
            );
            self.fatal = true;
            return Ok(());
        }
        let mut head = [0u8; 9];
        self.read_exact(&mut head)?;
        let opcode = head[0];
        let length = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0; 8]));
        if length > self.len - self.at {
            self.problem(
                kind(opcode),
                offset,
                format!(
                    "declares {length} bytes, {} past the end of the file (truncated?)",
                    length - (self.len - self.at)
                ),
            );
            self.fatal = true;
            return Ok(());
        }
        let mut body = vec![0u8; length as usize];
        self.read_exact(&mut body)?;
        self.records += 1;
        if opcode != 0x07 {
            self.close_chunk();
        }
        self.hash(opcode, &head, &body);
        if opcode == 0x00 {
            // No writer emits it: the rest is most likely zeros, one "record" per 9 bytes.
            self.problem(
                "record",
                offset,
                "the reserved opcode 0x00 (zero-filled data?)",
            );
            self.fatal = true;
            return Ok(());
        }
        if let Err(e) = crate::mcap_io::guard::check_record(opcode, &body) {
            self.problem(kind(opcode), offset, e);
            return Ok(());
        }
        if opcode == 0x09 {
            self.attachment_crc(offset, &mut body);
        }
        match mcap::parse_record(opcode, &body) {
            Ok(record) => self.record(offset, 9 + length, record),
            Err(e) => self.problem(kind(opcode), offset, format!("does not parse: {e}")),
        }
        Ok(())
    }

    /// Feeds the data-section CRC (everything before the data end record) and the summary
    /// CRC (from the summary's start through the footer's fields before its CRC).
    fn hash(&mut self, opcode: u8, head: &[u8], body: &[u8]) {
        match (&self.section, opcode) {
            (Section::Data, 0x0F) => {}
            (Section::Data, _) => {
                self.data_crc.update(head);
                self.data_crc.update(body);
            }
            (Section::Summary, 0x02) => {
                self.summary_crc.update(head);
                self.summary_crc
                    .update(&body[..body.len().saturating_sub(4)]);
            }
            (Section::Summary, _) => {
                self.summary_crc.update(head);
                self.summary_crc.update(body);
            }
        }
    }

    fn record(&mut self, offset: u64, bytes: u64, record: Record<'_>) {
        if self.section == Section::Summary && !matches!(record, Record::Footer(_)) {
            self.facts
                .summary_records
                .push((record.opcode(), offset, bytes));
        }
        match record {
            Record::Header(_) if offset != 8 => {
                self.problem("header", offset, "a header that is not the first record");
            }
            Record::Header(_) => {}
            Record::Footer(footer) => self.footer = Some((offset, footer)),
            Record::Schema { header, .. } => {
                if header.id == 0 {
                    self.problem("schema", offset, "schema id 0 is reserved (no schema)");
                }
                self.facts.schemas.insert(header.id);
            }
            Record::Channel(c) => self.channel(offset, &c),
            Record::Message { header, .. } => self.message(offset, &header),
            Record::Chunk { header, data } => self.chunk(offset, bytes, header, &data),
            Record::MessageIndex(index) => self.message_index(offset, bytes, &index),
            Record::Attachment { header, data, .. } => {
                let size = data.len() as u64;
                self.facts.attachments.insert(offset, (bytes, header, size));
            }
            Record::Metadata(m) => {
                self.facts.metadata.insert(offset, (bytes, m.name));
            }
            Record::DataEnd(end) => self.data_end(offset, &end),
            Record::Statistics(s) => self.facts.statistics = Some((offset, s)),
            Record::ChunkIndex(c) => self.facts.chunk_indexes.push((offset, c)),
            Record::AttachmentIndex(a) => self.facts.attachment_indexes.push((offset, a)),
            Record::MetadataIndex(m) => self.facts.metadata_indexes.push((offset, m)),
            Record::SummaryOffset(s) => self.facts.summary_offsets.push((offset, s)),
            Record::Unknown { .. } => {}
        }
    }

    /// An attachment's CRC, checked here and then cleared, so the record still parses (the
    /// `mcap` parser refuses a wrong one) and its index can be checked against it. The CRC
    /// covers the fields before it (log and create time, name, media type, data); padding may
    /// follow it. `check_record` proved the lengths.
    fn attachment_crc(&mut self, offset: u64, body: &mut [u8]) {
        let u32_at = |at: usize| u32::from_le_bytes(body[at..at + 4].try_into().unwrap_or([0; 4]));
        let media_at = 16 + 4 + u32_at(16) as usize;
        let data_at = media_at + 4 + u32_at(media_at) as usize;
        let data_len = u64::from_le_bytes(body[data_at..data_at + 8].try_into().unwrap_or([0; 8]));
        let crc_at = data_at + 8 + data_len as usize;
        let stored = u32_at(crc_at);
        let computed = crc32fast::hash(&body[..crc_at]);
        if stored != 0 && stored != computed {
            self.problem(
                "attachment",
                offset,
                format!("CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"),
            );
        }
        body[crc_at..crc_at + 4].copy_from_slice(&[0; 4]);
    }

    fn channel(&mut self, offset: u64, c: &records::Channel) {
        if c.schema_id != 0 && !self.facts.schemas.contains(&c.schema_id) {
            self.problem(
                "channel",
                offset,
                format!(
                    "channel {} ({}) refers to schema {}, which no record before it declares",
                    c.id, c.topic, c.schema_id
                ),
            );
        }
        self.facts.channels.insert(c.id);
    }

    fn message(&mut self, offset: u64, header: &records::MessageHeader) {
        if !self.facts.channels.contains(&header.channel_id) {
            self.problem(
                "message",
                offset,
                format!(
                    "on channel {}, which no record before it declares",
                    header.channel_id
                ),
            );
        }
        if self.section == Section::Summary {
            self.problem("message", offset, "a message in the summary section");
        }
        let f = &mut self.facts;
        f.messages += 1;
        *f.per_channel.entry(header.channel_id).or_default() += 1;
        f.start = f.start.min(header.log_time);
        f.end = f.end.max(header.log_time);
    }

    fn data_end(&mut self, offset: u64, end: &records::DataEnd) {
        let computed = std::mem::take(&mut self.data_crc).finalize();
        let stored = end.data_section_crc;
        if stored != 0 && stored != computed {
            self.problem(
                "data end",
                offset,
                format!(
                    "data section CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
                ),
            );
        }
        self.section = Section::Summary;
        self.summary_start = self.at;
    }

    fn closing_magic(&mut self) -> Result<()> {
        let at = self.at;
        let mut magic = [0u8; 8];
        if self.len - at < 8 {
            self.problem("file", at, "no closing magic after the footer (truncated?)");
            return Ok(());
        }
        self.read_exact(&mut magic)?;
        if magic != *mcap::MAGIC {
            self.problem("file", at, "no closing magic after the footer");
        } else if self.at != self.len {
            self.problem(
                "file",
                self.at,
                format!("{} bytes after the closing magic", self.len - self.at),
            );
        }
        Ok(())
    }

    /// The report, after the summary's checks (skipped after a problem that ended the pass).
    pub fn finish(mut self) -> CheckReport {
        self.close_chunk();
        if !self.fatal
            && let Some((offset, footer)) = self.footer.take()
        {
            let computed = std::mem::take(&mut self.summary_crc).finalize();
            self.footer_checks(offset, &footer, computed);
            self.cross_checks();
        }
        CheckReport {
            records: self.records,
            messages: self.facts.messages,
            chunks: self.facts.chunks.len() as u64,
            problems: self.problems,
        }
    }

    fn footer_checks(&mut self, offset: u64, footer: &records::Footer, computed: u32) {
        let stored = footer.summary_crc;
        if stored != 0 && stored != computed {
            self.problem(
                "footer",
                offset,
                format!("summary CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"),
            );
        }
        let first = self.facts.summary_records.first().map(|r| r.1);
        let expected = first.unwrap_or(0);
        if footer.summary_start != expected && !(first.is_none() && footer.summary_start == offset)
        {
            self.problem(
                "footer",
                offset,
                format!(
                    "summary_start is {}, the summary section starts at {}",
                    footer.summary_start, expected
                ),
            );
        }
        let offsets = self.facts.summary_offsets.first().map_or(0, |s| s.0);
        if footer.summary_offset_start != offsets {
            self.problem(
                "footer",
                offset,
                format!(
                    "summary_offset_start is {}, the first summary offset is at {}",
                    footer.summary_offset_start, offsets
                ),
            );
        }
    }
}
