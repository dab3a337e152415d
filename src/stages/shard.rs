//! Running a stage on part of its input: `--scans A..B` picks scans by their index on the scan
//! topic (in file order), and `--new-channels-only` makes the output a shard (the stage's new
//! channels and a [`ShardRecord`], no copy of the input) that `merge` puts back together.
//! Everything a scan's output depends on (its seed, its messages' sequence numbers) comes from
//! its index in the whole input, so shards reproduce the unsharded run exactly.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use crate::error::Result;
use crate::mcap_io::records::ShardRecord;
use crate::mcap_io::summary::summary_sha256;

/// Scan indices `start ≤ i < end` (`end` `None`: to the last scan).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanRange {
    pub start: usize,
    pub end: Option<usize>,
}

impl ScanRange {
    /// Every scan.
    pub const ALL: ScanRange = ScanRange {
        start: 0,
        end: None,
    };

    /// The first `n` scans (`--limit N`).
    pub fn first(n: usize) -> Self {
        Self {
            start: 0,
            end: Some(n),
        }
    }

    pub fn contains(&self, index: usize) -> bool {
        index >= self.start && self.end.is_none_or(|end| index < end)
    }

    /// Whether no scan at `index` or later is in the range.
    pub fn is_past(&self, index: usize) -> bool {
        self.end.is_some_and(|end| index >= end)
    }

    /// The range with its end at most `scans` (an input's count).
    pub fn clamped(&self, scans: usize) -> (usize, usize) {
        let end = self.end.map_or(scans, |end| end.min(scans));
        (self.start.min(end), end)
    }

    /// How many of an input's `scans` the range takes.
    pub fn len_of(&self, scans: usize) -> usize {
        let (start, end) = self.clamped(scans);
        end - start
    }
}

impl fmt::Display for ScanRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.end {
            Some(end) => write!(f, "{}..{end}", self.start),
            None => write!(f, "{}..", self.start),
        }
    }
}

impl FromStr for ScanRange {
    type Err = String;

    /// `A..B`, `A..` or `..B`, as Rust writes a half-open range.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (a, b) = s
            .split_once("..")
            .ok_or_else(|| format!("{s:?} is not a range A..B (scan indices, B excluded)"))?;
        let index = |t: &str, what: &str| -> std::result::Result<usize, String> {
            t.trim()
                .parse()
                .map_err(|_| format!("{s:?}: {what} {t:?} is not a scan index"))
        };
        let start = if a.trim().is_empty() {
            0
        } else {
            index(a, "start")?
        };
        let end = if b.trim().is_empty() {
            None
        } else {
            Some(index(b, "end")?)
        };
        if end.is_some_and(|end| end <= start) {
            return Err(format!("{s:?} holds no scan (the end is excluded)"));
        }
        Ok(Self { start, end })
    }
}

/// The record a shard of `input` carries; `input_scans` is the scan topic's message count.
pub fn shard_record(
    stage: &str,
    input: &Path,
    scan_topic: &str,
    range: ScanRange,
    input_scans: usize,
    scans: usize,
) -> Result<ShardRecord> {
    let (start, end) = range.clamped(input_scans);
    Ok(ShardRecord {
        stage: stage.into(),
        input: input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        input_summary_sha256: summary_sha256(input)?,
        scan_topic: scan_topic.into(),
        scan_range: format!("{start}..{end}"),
        input_scans,
        scans,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_half_open_ranges() {
        let r: ScanRange = "3..7".parse().unwrap();
        assert_eq!(
            r,
            ScanRange {
                start: 3,
                end: Some(7)
            }
        );
        assert_eq!(r.to_string(), "3..7");
        assert!(!r.contains(2) && r.contains(3) && r.contains(6) && !r.contains(7));
        assert!(r.is_past(7) && !r.is_past(6));
        assert_eq!("5..".parse::<ScanRange>().unwrap().to_string(), "5..");
        assert_eq!("..4".parse::<ScanRange>().unwrap(), ScanRange::first(4));
        assert_eq!(r.clamped(5), (3, 5));
        assert_eq!(r.len_of(5), 2);
        assert_eq!(ScanRange::first(9).clamped(3), (0, 3));
        assert_eq!("8..".parse::<ScanRange>().unwrap().len_of(5), 0);
        for bad in ["3", "7..3", "4..4", "a..2", "1..-2", ""] {
            assert!(bad.parse::<ScanRange>().is_err(), "{bad}");
        }
    }
}
