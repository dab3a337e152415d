//! `merge`: an input and the shards a stage made of it (`complete --scans A..B
//! --new-channels-only`) → the file the unsharded stage would have written. Every input record
//! is copied in file order, each shard message goes right after the input scan it belongs to
//! (its sequence number is that scan's index), and the shards' completion records become one.
//! The result has the same messages, in the same order, as the unsharded run; with the same
//! chunk size it is the same file byte for byte (tested).
//!
//! Refused, with no output: a file that is not a shard, a shard of another input (its record
//! holds the input's summary hash), shards of different stages or settings, overlapping shards,
//! scans no shard covers (unless allowed), and a shard that fails its CRCs or does not parse.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{MessageHeader, Metadata};

use crate::error::{Error, Result};
use crate::mcap_io::records::{
    CompletionRecord, Decimals, MetadataRecord, ShardRecord, find_record,
};
use crate::mcap_io::summary::{read_summary_and_metadata, summary_sha256};
use crate::mcap_io::topics::{COMPLETION_METADATA, SHARD_METADATA};
use crate::mcap_io::{InputEvent, McapInput, McapOptions};
use crate::stages::StageInput;

/// Options of the stage.
#[derive(Debug, Clone, Default)]
pub struct MergeOptions {
    /// Accept shards that leave scans uncovered (those scans then have no output, as after
    /// `complete --scans`).
    pub allow_gaps: bool,
    pub mcap: McapOptions,
}

/// What the stage did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MergeSummary {
    pub shards: usize,
    /// Scans on the input's scan topic.
    pub input_scans: usize,
    /// Scans the shards completed.
    pub scans: usize,
    /// Messages taken from the shards.
    pub shard_messages: u64,
    pub output_bytes: u64,
}

/// One shard: its record, its channels and metadata (from its summary), and a cursor over its
/// messages.
struct Shard {
    path: PathBuf,
    record: ShardRecord,
    /// Clamped `scan_range`.
    start: usize,
    end: usize,
    channels: Vec<Arc<mcap::Channel<'static>>>,
    metadata: Vec<Metadata>,
    /// Opened at the first read and closed at the end, so only one shard is open at a time.
    reader: Option<McapInput<File>>,
    /// The next message, read ahead.
    next: Option<(MessageHeader, Vec<u8>)>,
    exhausted: bool,
}

impl Shard {
    fn open(path: &Path, input_sha256: &str, input: &Path) -> Result<Self> {
        let not_shard = |why: &str| {
            Error::format(
                path,
                format!(
                    "{why}; merge takes shards made with `complete --scans A..B --new-channels-only`"
                ),
            )
        };
        let Some((summary, metadata)) = read_summary_and_metadata(path)? else {
            return Err(not_shard("has no summary section (an unfinished file?)"));
        };
        let record: ShardRecord = find_record(&metadata, path)?
            .ok_or_else(|| not_shard(&format!("has no {SHARD_METADATA} record")))?;
        if record.input_summary_sha256 != input_sha256 {
            return Err(Error::format(
                path,
                format!(
                    "was made from another input ({}, summary sha256 {}…), not {} (summary sha256 {}…)",
                    record.input,
                    short(&record.input_summary_sha256),
                    input.display(),
                    short(input_sha256),
                ),
            ));
        }
        let (start, end) =
            recorded_range(&record.scan_range, record.input_scans).ok_or_else(|| {
                Error::format(
                    path,
                    format!("its scan_range {:?} is not A..B", record.scan_range),
                )
            })?;
        let mut channels: Vec<_> = summary.channels.values().cloned().collect();
        channels.sort_by_key(|c| c.id);
        Ok(Self {
            path: path.to_path_buf(),
            record,
            start,
            end,
            channels,
            metadata: metadata
                .into_iter()
                .filter(|m| m.name != SHARD_METADATA)
                .collect(),
            reader: None,
            next: None,
            exhausted: false,
        })
    }

    /// The scan index of the next message, reading ahead; `None` at the end.
    fn peek(&mut self) -> Result<Option<usize>> {
        while self.next.is_none() && !self.exhausted {
            let reader = match &mut self.reader {
                Some(r) => r,
                None => self.reader.insert(McapInput::open(&self.path)?),
            };
            match reader.next_event() {
                None => {
                    self.exhausted = true;
                    self.reader = None;
                }
                Some(event) => {
                    if let InputEvent::Message { header, data, .. } = event? {
                        let scan = header.sequence as usize;
                        if !(self.start..self.end).contains(&scan) {
                            return Err(Error::format(
                                &self.path,
                                format!(
                                    "has a message for scan {scan}, outside its scan range {}..{}",
                                    self.start, self.end
                                ),
                            ));
                        }
                        self.next = Some((header, data));
                    }
                }
            }
        }
        Ok(self.next.as_ref().map(|(h, _)| h.sequence as usize))
    }
}

/// A recorded `A..B` (possibly empty) clamped to `input_scans`.
fn recorded_range(text: &str, input_scans: usize) -> Option<(usize, usize)> {
    let (a, b) = text.split_once("..")?;
    let (start, end): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
    (start <= end).then_some((start.min(input_scans), end.min(input_scans)))
}

fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// Merges `shards` of `input` into `output`.
pub fn run_merge(
    input: &Path,
    shards: &[PathBuf],
    output: &Path,
    options: &MergeOptions,
) -> Result<MergeSummary> {
    if shards.is_empty() {
        return Err(Error::invalid("no shards to merge"));
    }
    crate::atomic::refuse_overwriting_inputs(output, shards.iter().map(PathBuf::as_path))?;
    let input_sha256 = summary_sha256(input)?;
    let mut shards = shards
        .iter()
        .map(|p| Shard::open(p, &input_sha256, input))
        .collect::<Result<Vec<_>>>()?;
    shards.sort_by_key(|s| (s.start, s.end));
    let first = &shards[0];
    let (stage, topic, input_scans) = (
        first.record.stage.clone(),
        first.record.scan_topic.clone(),
        first.record.input_scans,
    );
    if stage != "complete" {
        return Err(Error::format(
            &first.path,
            format!("is a shard of `{stage}`; merge combines `complete` shards"),
        ));
    }
    for s in &shards[1..] {
        if (s.record.stage.as_str(), s.record.scan_topic.as_str()) != (stage.as_str(), &topic) {
            return Err(Error::invalid(format!(
                "{} is a `{}` shard of {} and {} a `{stage}` shard of {topic}: merge shards of one run",
                s.path.display(),
                s.record.stage,
                s.record.scan_topic,
                first.path.display(),
            )));
        }
    }
    check_coverage(&shards, input_scans, options.allow_gaps)?;
    let channels = shard_channels(&shards)?;
    let completion = merged_completion(&shards, input_scans)?;
    let others = other_metadata(&shards)?;

    let input = StageInput::open(input)?;
    let topics: Vec<&str> = channels.iter().map(|c| c.topic.as_str()).collect();
    let mut out = input.output(output, &options.mcap, &topics)?;
    for channel in &channels {
        if input
            .summary()
            .is_some_and(|s| s.channels.contains_key(&channel.id))
        {
            return Err(Error::invalid(format!(
                "{}: the shards' channel {} ({}) has an id the input uses",
                input.path().display(),
                channel.id,
                channel.topic
            )));
        }
        out.add_channel_as(channel)?;
    }
    let mut index = 0usize;
    let mut current = 0usize;
    let mut shard_messages = 0u64;
    input.stream(|event| {
        out.copy(&event)?;
        let InputEvent::Message { channel, .. } = &event else {
            return Ok(());
        };
        if channel.topic != topic {
            return Ok(());
        }
        let scan = index;
        index += 1;
        while let Some(shard) = shards.get_mut(current) {
            match shard.peek()? {
                None => current += 1,
                Some(s) if s == scan => {
                    let (header, data) = shard.next.take().expect("peeked");
                    out.write_raw(&header, &data)?;
                    shard_messages += 1;
                }
                Some(s) if s < scan => {
                    return Err(Error::format(
                        &shard.path,
                        format!("its messages for scan {s} come after those of a later scan"),
                    ));
                }
                Some(_) => break,
            }
        }
        Ok(())
    })?;
    for shard in &mut shards {
        if let Some(scan) = shard.peek()? {
            return Err(Error::format(
                &shard.path,
                format!(
                    "has a message for scan {scan}, but {} has {index} scans on {topic}",
                    input.path().display()
                ),
            ));
        }
    }
    if index != input_scans {
        return Err(Error::invalid(format!(
            "{} has {index} scans on {topic}, its shards were made of {input_scans}",
            input.path().display()
        )));
    }
    for m in &others {
        out.writer().write_metadata(m)?;
    }
    out.write_record(&completion)?;
    let output_bytes = out.finish()?;
    Ok(MergeSummary {
        shards: shards.len(),
        input_scans,
        scans: completion.scans,
        shard_messages,
        output_bytes,
    })
}

/// Overlaps are refused; so are gaps unless `allow_gaps` (shards are sorted by start).
fn check_coverage(shards: &[Shard], input_scans: usize, allow_gaps: bool) -> Result<()> {
    let mut covered = 0usize;
    let mut last: Option<&Shard> = None;
    let gap = |from: usize, to: usize| {
        Error::invalid(format!(
            "no shard covers scans {from}..{to} of {input_scans}; complete them with --scans {from}..{to}, or pass --allow-gaps"
        ))
    };
    for s in shards {
        if s.record.input_scans != input_scans {
            return Err(Error::format(
                &s.path,
                format!(
                    "records {} input scans, another shard {input_scans}",
                    s.record.input_scans
                ),
            ));
        }
        if let Some(prev) = last
            && s.start < prev.end
        {
            return Err(Error::invalid(format!(
                "{} (scans {}..{}) and {} (scans {}..{}) overlap on scans {}..{}",
                prev.path.display(),
                prev.start,
                prev.end,
                s.path.display(),
                s.start,
                s.end,
                s.start,
                prev.end.min(s.end)
            )));
        }
        if s.start > covered && !allow_gaps {
            return Err(gap(covered, s.start));
        }
        covered = covered.max(s.end);
        last = Some(s);
    }
    if covered < input_scans && !allow_gaps {
        return Err(gap(covered, input_scans));
    }
    Ok(())
}

/// The shards' channels, each once. Shards of one input and one run declare the same channels
/// with the same ids; anything else is refused.
fn shard_channels(shards: &[Shard]) -> Result<Vec<Arc<mcap::Channel<'static>>>> {
    let mut by_id: BTreeMap<u16, (&Path, Arc<mcap::Channel<'static>>)> = BTreeMap::new();
    for s in shards {
        for c in &s.channels {
            match by_id.get(&c.id) {
                None => {
                    by_id.insert(c.id, (&s.path, c.clone()));
                }
                Some((other, seen)) if !same_channel(seen, c) => {
                    let describe = |c: &mcap::Channel| {
                        format!(
                            "{} as {} ({})",
                            c.topic,
                            c.schema.as_ref().map_or("no schema", |s| s.name.as_str()),
                            c.message_encoding
                        )
                    };
                    return Err(Error::invalid(format!(
                        "{} and {} declare channel {} differently ({} vs {}): merge shards of one run",
                        other.display(),
                        s.path.display(),
                        c.id,
                        describe(seen),
                        describe(c)
                    )));
                }
                Some(_) => {}
            }
        }
    }
    Ok(by_id.into_values().map(|(_, c)| c).collect())
}

fn same_channel(a: &mcap::Channel, b: &mcap::Channel) -> bool {
    let schema = |c: &mcap::Channel| {
        c.schema
            .as_ref()
            .map(|s| (s.id, s.name.clone(), s.encoding.clone(), s.data.to_vec()))
    };
    (&a.topic, &a.message_encoding, &a.metadata) == (&b.topic, &b.message_encoding, &b.metadata)
        && schema(a) == schema(b)
}

/// One completion record for the merged file: what the unsharded run records. Settings must
/// agree; counts add up; the scan range goes when the shards cover every scan; timings (with
/// `--record-timing`) become the shards' total and the median of their medians.
fn merged_completion(shards: &[Shard], input_scans: usize) -> Result<CompletionRecord> {
    let mut records = Vec::new();
    for s in shards {
        let record = find_record::<CompletionRecord>(&s.metadata, &s.path)?.ok_or_else(|| {
            Error::format(&s.path, format!("has no {COMPLETION_METADATA} record"))
        })?;
        records.push((s, record));
    }
    let settings = |r: &CompletionRecord| CompletionRecord {
        scans: 0,
        dropped_non_finite_points: None,
        // A count over the shard's scans, summed below (its presence still has to agree).
        carved_points: r.carved_points.map(|_| 0),
        occupancy_points: r.occupancy_points.map(|_| 0),
        occupancy_pruned_points: r.occupancy_pruned_points.map(|_| 0),
        scan_range: None,
        seconds_per_scan_median: None,
        refine_seconds_per_scan_median: None,
        occupancy_seconds_per_scan_median: None,
        seconds_total: None,
        ..r.clone()
    };
    let (first_shard, first) = &records[0];
    let timed = |r: &CompletionRecord| {
        [
            r.seconds_per_scan_median.is_some(),
            r.refine_seconds_per_scan_median.is_some(),
            r.occupancy_seconds_per_scan_median.is_some(),
            r.seconds_total.is_some(),
        ]
    };
    for (s, r) in &records[1..] {
        if timed(r) != timed(first) {
            return Err(Error::invalid(format!(
                "{} and {}: one was completed with --record-timing and the other without: merge shards of one run",
                first_shard.path.display(),
                s.path.display()
            )));
        }
        if settings(r) != settings(first) {
            let (a, b) = (settings(first).to_metadata(), settings(r).to_metadata());
            let differing: std::collections::BTreeSet<&str> = a
                .keys()
                .chain(b.keys())
                .filter(|k| a.get(*k) != b.get(*k))
                .map(String::as_str)
                .collect();
            return Err(Error::invalid(format!(
                "{} and {} were completed with different settings ({}): merge shards of one run",
                first_shard.path.display(),
                s.path.display(),
                differing.into_iter().collect::<Vec<_>>().join(", ")
            )));
        }
    }
    let sum = |f: fn(&CompletionRecord) -> u64| records.iter().map(|(_, r)| f(r)).sum::<u64>();
    let timing = |f: fn(&CompletionRecord) -> Option<f64>| -> Option<Vec<f64>> {
        records.iter().map(|(_, r)| f(r)).collect()
    };
    let dropped = sum(|r| r.dropped_non_finite_points.unwrap_or(0));
    Ok(CompletionRecord {
        scans: sum(|r| r.scans as u64) as usize,
        dropped_non_finite_points: (dropped > 0).then_some(dropped),
        carved_points: first
            .carved_points
            .map(|_| sum(|r| r.carved_points.unwrap_or(0))),
        occupancy_points: first
            .occupancy_points
            .map(|_| sum(|r| r.occupancy_points.unwrap_or(0))),
        occupancy_pruned_points: first
            .occupancy_pruned_points
            .map(|_| sum(|r| r.occupancy_pruned_points.unwrap_or(0))),
        scan_range: covered_ranges(shards, input_scans),
        seconds_per_scan_median: timing(|r| r.seconds_per_scan_median.map(|d| d.0))
            .map(|v| Decimals(crate::bench::median(&v))),
        refine_seconds_per_scan_median: timing(|r| r.refine_seconds_per_scan_median.map(|d| d.0))
            .map(|v| Decimals(crate::bench::median(&v))),
        occupancy_seconds_per_scan_median: timing(|r| {
            r.occupancy_seconds_per_scan_median.map(|d| d.0)
        })
        .map(|v| Decimals(crate::bench::median(&v))),
        seconds_total: timing(|r| r.seconds_total.map(|d| d.0)).map(|v| Decimals(v.iter().sum())),
        ..first.clone()
    })
}

/// The scans the shards cover (sorted by start, not overlapping) as `A..B[,C..D]`; `None`
/// when that is every scan, as the unsharded run records it.
fn covered_ranges(shards: &[Shard], input_scans: usize) -> Option<String> {
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    for s in shards.iter().filter(|s| s.end > s.start) {
        match ranges.last_mut() {
            Some(last) if last.1 == s.start => last.1 = s.end,
            _ => ranges.push((s.start, s.end)),
        }
    }
    if ranges == [(0, input_scans)] {
        return None;
    }
    Some(
        ranges
            .iter()
            .map(|(a, b)| format!("{a}..{b}"))
            .collect::<Vec<_>>()
            .join(","),
    )
}

/// Metadata records other than the shard and completion records: every shard must hold the same.
fn other_metadata(shards: &[Shard]) -> Result<Vec<Metadata>> {
    let others = |s: &Shard| -> Vec<Metadata> {
        s.metadata
            .iter()
            .filter(|m| m.name != COMPLETION_METADATA)
            .cloned()
            .collect()
    };
    let first = others(&shards[0]);
    for s in &shards[1..] {
        if others(s) != first {
            return Err(Error::invalid(format!(
                "{} and {} hold different metadata records besides {COMPLETION_METADATA}: merge shards of one run",
                shards[0].path.display(),
                s.path.display()
            )));
        }
    }
    Ok(first)
}
