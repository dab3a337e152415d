//! `info --check`: every record of a file read once, in file order, with one record (one chunk,
//! decompressed) in memory at a time, in the spirit of `mcap doctor`. Every CRC is verified (a
//! stored CRC of 0 means "not computed"), the message indexes against the chunk they follow,
//! and the summary's indexes, offsets and statistics against the records they describe.

mod cross;
mod walk;

use std::path::Path;

use crate::error::Result;

/// One thing wrong with a file: what record, where it starts, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub record: String,
    pub offset: u64,
    pub problem: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} at byte {}: {}",
            self.record, self.offset, self.problem
        )
    }
}

/// What a check found.
#[derive(Debug, Default)]
pub struct CheckReport {
    pub records: u64,
    pub messages: u64,
    pub chunks: u64,
    /// Empty for a sound file. A problem that leaves the rest unreadable (a truncated file, a
    /// record longer than its file) ends the check, so it is the last.
    pub problems: Vec<Problem>,
}

/// The most problems listed; a file damaged throughout would otherwise print one per record.
pub const MAX_PROBLEMS: usize = 50;

/// Checks the file at `path`. Errors are for a file that cannot be opened or read; what is
/// wrong inside it is in the report.
pub fn check_file(path: &Path) -> Result<CheckReport> {
    let (file, len) = crate::input::open(path)?;
    let mut walk = walk::Walk::new(std::io::BufReader::with_capacity(1 << 20, file), len, path);
    walk.run()?;
    let mut report = walk.finish();
    report.problems.truncate(MAX_PROBLEMS);
    Ok(report)
}

#[cfg(test)]
mod tests;
