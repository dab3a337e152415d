//! The chunks of `info --check`: each decompressed (no more than it declares), its CRC, every
//! record inside it, and the message indexes after it against those records.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;

use mcap::records::{self, Record};

use super::{ChunkFacts, OpenChunk, Walk, kind};

impl<R: Read> Walk<R> {
    /// A chunk: its records decompressed (at most the size it declares), their CRC, and each
    /// record inside, kept by offset for the message indexes after it.
    pub(super) fn chunk(
        &mut self,
        offset: u64,
        bytes: u64,
        header: records::ChunkHeader,
        data: &[u8],
    ) {
        let facts = ChunkFacts {
            record_bytes: bytes,
            compressed_size: data.len() as u64,
            header,
            message_index_offsets: BTreeMap::new(),
            message_index_bytes: 0,
        };
        let mut open = OpenChunk {
            offset,
            messages: HashMap::new(),
            per_channel: BTreeMap::new(),
            indexed: BTreeMap::new(),
            index_bytes: 0,
        };
        let h = &facts.header;
        let limit = crate::mcap_io::read::record_limit(self.len) as u64;
        let decompressed = if h.uncompressed_size > limit {
            Err(format!(
                "declares {} decompressed bytes, more than a file of {} bytes can hold",
                h.uncompressed_size, self.len
            ))
        } else {
            decompress(&h.compression, data, h.uncompressed_size)
        };
        let (start, end, crc) = (h.message_start_time, h.message_end_time, h.uncompressed_crc);
        match decompressed {
            Err(e) => self.problem("chunk", offset, e),
            Ok(records) => {
                let computed = crc32fast::hash(&records);
                if crc != 0 && crc != computed {
                    self.problem(
                        "chunk",
                        offset,
                        format!("CRC mismatch (stored {crc:#010x}, computed {computed:#010x})"),
                    );
                } else {
                    self.chunk_records(offset, &records, (start, end), &mut open);
                }
            }
        }
        self.facts.chunks.insert(offset, facts);
        self.open_chunk = Some(open);
    }

    fn chunk_records(
        &mut self,
        chunk: u64,
        records: &[u8],
        times: (u64, u64),
        open: &mut OpenChunk,
    ) {
        for record in crate::mcap_io::guard::records(records) {
            let (at, opcode, body) = match record {
                Ok(r) => r,
                Err(e) => {
                    self.problem("chunk", chunk, format!("its records: {e}"));
                    return;
                }
            };
            let parsed = crate::mcap_io::guard::parse(opcode, body);
            match parsed {
                Err(e) => self.problem("chunk", chunk, format!("byte {at} of its records: {e}")),
                Ok(Record::Schema { header, .. }) => {
                    self.facts.schemas.insert(header.id);
                }
                Ok(Record::Channel(c)) => self.channel(chunk, &c),
                Ok(Record::Message { header, .. }) => {
                    if header.log_time < times.0 || header.log_time > times.1 {
                        self.problem(
                            "chunk",
                            chunk,
                            format!(
                                "a message at log time {} outside the chunk's {}..{}",
                                header.log_time, times.0, times.1
                            ),
                        );
                    }
                    self.message(chunk, &header);
                    open.messages
                        .insert(at as u64, (header.channel_id, header.log_time));
                    *open.per_channel.entry(header.channel_id).or_default() += 1;
                }
                Ok(r) => self.problem(
                    "chunk",
                    chunk,
                    format!("a {} inside a chunk", kind(r.opcode())),
                ),
            }
        }
    }

    pub(super) fn message_index(&mut self, offset: u64, bytes: u64, index: &records::MessageIndex) {
        let Some(mut open) = self.open_chunk.take() else {
            self.problem("message index", offset, "follows no chunk");
            return;
        };
        let mut bad = None;
        for (i, entry) in index.records.iter().enumerate() {
            let found = open.messages.get(&entry.offset);
            if found != Some(&(index.channel_id, entry.log_time)) {
                let size = self.facts.chunks[&open.offset].header.uncompressed_size;
                bad = Some(if entry.offset >= size {
                    format!(
                        "entry {i} points to byte {} of a chunk of {size} decompressed bytes",
                        entry.offset
                    )
                } else {
                    format!(
                        "entry {i} points to byte {} of its chunk, where no message of channel \
                         {} at log time {} starts",
                        entry.offset, index.channel_id, entry.log_time
                    )
                });
                break;
            }
        }
        if let Some(problem) = bad {
            self.problem("message index", offset, problem);
        }
        *open.indexed.entry(index.channel_id).or_default() += index.records.len() as u64;
        open.index_bytes += bytes;
        if let Some(chunk) = self.facts.chunks.get_mut(&open.offset) {
            chunk.message_index_offsets.insert(index.channel_id, offset);
            chunk.message_index_bytes = open.index_bytes;
        }
        self.open_chunk = Some(open);
    }

    /// The end of a chunk's message indexes: when it has any, they list every message.
    pub(super) fn close_chunk(&mut self) {
        let Some(open) = self.open_chunk.take() else {
            return;
        };
        if open.indexed.is_empty() {
            return;
        }
        for (channel, &count) in &open.per_channel {
            let listed = open.indexed.get(channel).copied().unwrap_or(0);
            if listed != count {
                self.problem(
                    "chunk",
                    open.offset,
                    format!(
                        "its message indexes list {listed} messages of channel {channel}, it \
                         holds {count}"
                    ),
                );
            }
        }
    }
}

/// A chunk's records, decompressed; exactly `size` bytes or an error.
fn decompress(compression: &str, data: &[u8], size: u64) -> std::result::Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(size as usize);
    let read = match compression {
        "" => {
            out.extend_from_slice(data);
            Ok(())
        }
        "zstd" => zstd::stream::read::Decoder::new(data)
            .and_then(|d| d.take(size + 1).read_to_end(&mut out).map(|_| ())),
        "lz4" => {
            lz4::Decoder::new(data).and_then(|d| d.take(size + 1).read_to_end(&mut out).map(|_| ()))
        }
        other => return Err(format!("unknown compression {other:?}")),
    };
    read.map_err(|e| format!("its {compression} data does not decompress: {e}"))?;
    if out.len() as u64 > size {
        return Err(format!(
            "decompresses to more than the {size} bytes it declares"
        ));
    }
    if (out.len() as u64) < size {
        return Err(format!(
            "decompresses to {} bytes, it declares {size}",
            out.len()
        ));
    }
    Ok(out)
}
