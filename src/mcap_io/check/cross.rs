//! The summary section's claims against what the pass counted: statistics, chunk, attachment
//! and metadata indexes, and summary offsets.

use std::io::Read;

use super::walk::{Walk, kind};

impl<R: Read> Walk<R> {
    pub(super) fn cross_checks(&mut self) {
        self.statistics();
        self.chunk_indexes();
        self.attachment_indexes();
        self.metadata_indexes();
        self.summary_offsets();
    }

    fn statistics(&mut self) {
        let Some((offset, s)) = self.facts.statistics.clone() else {
            return;
        };
        let f = &self.facts;
        let (start, end) = if f.messages == 0 {
            (0, 0)
        } else {
            (f.start, f.end)
        };
        let counted: [(&str, u64, u64); 9] = [
            ("message_count", s.message_count, f.messages),
            (
                "schema_count",
                s.schema_count as u64,
                f.schemas.len() as u64,
            ),
            (
                "channel_count",
                s.channel_count as u64,
                f.channels.len() as u64,
            ),
            (
                "attachment_count",
                s.attachment_count as u64,
                f.attachments.len() as u64,
            ),
            (
                "metadata_count",
                s.metadata_count as u64,
                f.metadata.len() as u64,
            ),
            ("chunk_count", s.chunk_count as u64, f.chunks.len() as u64),
            ("message_start_time", s.message_start_time, start),
            ("message_end_time", s.message_end_time, end),
            (
                "channels with messages",
                s.channel_message_counts.len() as u64,
                f.per_channel.len() as u64,
            ),
        ];
        let mut wrong: Vec<String> = counted
            .iter()
            .filter(|(_, said, found)| said != found)
            .map(|(what, said, found)| format!("{what} is {said}, the file has {found}"))
            .collect();
        for (channel, &count) in &f.per_channel {
            let said = s.channel_message_counts.get(channel).copied().unwrap_or(0);
            if said != count {
                wrong.push(format!(
                    "channel {channel} has {count} messages, its message count is {said}"
                ));
            }
        }
        for problem in wrong {
            self.problem("statistics", offset, problem);
        }
    }

    fn chunk_indexes(&mut self) {
        let indexes = std::mem::take(&mut self.facts.chunk_indexes);
        for (offset, index) in &indexes {
            let Some(chunk) = self.facts.chunks.get(&index.chunk_start_offset) else {
                self.problem(
                    "chunk index",
                    *offset,
                    format!(
                        "points to byte {}, where no chunk starts",
                        index.chunk_start_offset
                    ),
                );
                continue;
            };
            let h = &chunk.header;
            let fields: [(&str, String, String); 8] = [
                (
                    "chunk_length",
                    index.chunk_length.to_string(),
                    chunk.record_bytes.to_string(),
                ),
                (
                    "compression",
                    index.compression.clone(),
                    h.compression.clone(),
                ),
                (
                    "compressed_size",
                    index.compressed_size.to_string(),
                    chunk.compressed_size.to_string(),
                ),
                (
                    "uncompressed_size",
                    index.uncompressed_size.to_string(),
                    h.uncompressed_size.to_string(),
                ),
                (
                    "message_start_time",
                    index.message_start_time.to_string(),
                    h.message_start_time.to_string(),
                ),
                (
                    "message_end_time",
                    index.message_end_time.to_string(),
                    h.message_end_time.to_string(),
                ),
                (
                    "message_index_length",
                    index.message_index_length.to_string(),
                    chunk.message_index_bytes.to_string(),
                ),
                (
                    "message_index_offsets",
                    format!("{:?}", index.message_index_offsets),
                    format!("{:?}", chunk.message_index_offsets),
                ),
            ];
            let wrong: Vec<String> = fields
                .into_iter()
                .filter(|(_, said, found)| said != found)
                .map(|(what, said, found)| format!("{what} is {said}, the chunk's is {found}"))
                .collect();
            for problem in wrong {
                self.problem("chunk index", *offset, problem);
            }
        }
        if !indexes.is_empty() {
            let unindexed: Vec<u64> = self
                .facts
                .chunks
                .keys()
                .filter(|at| !indexes.iter().any(|(_, i)| i.chunk_start_offset == **at))
                .copied()
                .collect();
            for at in unindexed {
                self.problem("chunk", at, "the summary's chunk indexes leave it out");
            }
        }
    }

    fn attachment_indexes(&mut self) {
        let indexes = std::mem::take(&mut self.facts.attachment_indexes);
        for (offset, index) in &indexes {
            let found = self
                .facts
                .attachments
                .get(&index.offset)
                .map(|(bytes, h, size)| {
                    *bytes == index.length
                        && h.name == index.name
                        && h.media_type == index.media_type
                        && h.log_time == index.log_time
                        && h.create_time == index.create_time
                        && *size == index.data_size
                });
            match found {
                None => self.problem(
                    "attachment index",
                    *offset,
                    format!(
                        "points to byte {}, where no attachment starts",
                        index.offset
                    ),
                ),
                Some(false) => self.problem(
                    "attachment index",
                    *offset,
                    format!("disagrees with the attachment at byte {}", index.offset),
                ),
                Some(true) => {}
            }
        }
    }

    fn metadata_indexes(&mut self) {
        let indexes = std::mem::take(&mut self.facts.metadata_indexes);
        for (offset, index) in &indexes {
            match self.facts.metadata.get(&index.offset) {
                None => self.problem(
                    "metadata index",
                    *offset,
                    format!(
                        "points to byte {}, where no metadata record starts",
                        index.offset
                    ),
                ),
                Some((bytes, name)) if *bytes != index.length || *name != index.name => {
                    let problem = format!(
                        "says {} ({} bytes) at byte {}, the record there is {name} ({bytes} bytes)",
                        index.name, index.length, index.offset
                    );
                    self.problem("metadata index", *offset, problem);
                }
                Some(_) => {}
            }
        }
    }

    /// Each summary offset spans exactly the records of its opcode, from a record's start to
    /// a record's end.
    fn summary_offsets(&mut self) {
        let groups = std::mem::take(&mut self.facts.summary_offsets);
        for (offset, group) in &groups {
            let end = group.group_start.saturating_add(group.group_length);
            let records: Vec<(u8, u64, u64)> = self
                .facts
                .summary_records
                .iter()
                .filter(|r| r.1 >= group.group_start && r.1 < end)
                .copied()
                .collect();
            let starts_at_record = records.first().is_some_and(|r| r.1 == group.group_start);
            let ends_at_record = records.last().is_some_and(|r| r.1 + r.2 == end);
            let all_of_kind = records.iter().all(|r| r.0 == group.group_opcode);
            let every_one = self
                .facts
                .summary_records
                .iter()
                .filter(|r| r.0 == group.group_opcode)
                .count()
                == records.len();
            if !(starts_at_record && ends_at_record && all_of_kind && every_one) {
                let problem = format!(
                    "its {} group, bytes {}..{end}, is not the summary's {} records",
                    kind(group.group_opcode),
                    group.group_start,
                    kind(group.group_opcode)
                );
                self.problem("summary offset", *offset, problem);
            }
        }
    }
}
