//! Dataset readers: each turns a dataset's own folder layout into [`Scan`]s, one at a time, after
//! validating everything that can be validated up front (folders, calibration, pose and timestamp
//! counts, label coverage) so a long ingest does not fail at scan 4000.

pub mod kitti360;
mod kitti_files;
pub mod semantickitti;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::cloud::{Cloud, Scan};
use crate::error::{Error, Result};
use crate::geometry::Pose;

pub use kitti_files::{decode_labels, decode_scan_bin, read_labels, read_scan_bin};
pub use kitti360::Kitti360Sequence;
pub use semantickitti::SemanticKittiSequence;

/// The dataset layouts we read (and the simulator writes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetKind {
    SemanticKitti,
    Kitti360,
}

impl DatasetKind {
    pub fn as_str(self) -> &'static str {
        match self {
            DatasetKind::SemanticKitti => "semantickitti",
            DatasetKind::Kitti360 => "kitti360",
        }
    }
}

impl fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A half-open range of frame numbers, written `A..B` (B excluded), `A..=B`, `A..` or `..B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRange {
    pub start: usize,
    /// Exclusive end; `None` means up to the last frame.
    pub end: Option<usize>,
}

impl FrameRange {
    pub fn contains(&self, frame: usize) -> bool {
        frame >= self.start && self.end.is_none_or(|end| frame < end)
    }
}

impl FromStr for FrameRange {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::invalid(format!(
                "frame range {s:?}: expected A..B, A..=B, A.. or ..B"
            ))
        };
        let (a, b, inclusive) = if let Some((a, b)) = s.split_once("..=") {
            (a, b, true)
        } else if let Some((a, b)) = s.split_once("..") {
            (a, b, false)
        } else {
            return Err(bad());
        };
        let start = if a.is_empty() {
            0
        } else {
            a.trim().parse().map_err(|_| bad())?
        };
        let end = if b.is_empty() {
            if inclusive {
                return Err(bad());
            }
            None
        } else {
            let b: usize = b.trim().parse().map_err(|_| bad())?;
            Some(if inclusive { b + 1 } else { b })
        };
        if end.is_some_and(|e| e <= start) {
            return Err(Error::invalid(format!("frame range {s:?} is empty")));
        }
        Ok(FrameRange { start, end })
    }
}

impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.end {
            Some(end) => write!(f, "{}..{}", self.start, end),
            None => write!(f, "{}..", self.start),
        }
    }
}

/// Options common to every reader.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    pub frames: FrameRange,
    /// Accept a sequence in which only some scans have a label file.
    pub allow_missing_labels: bool,
    /// Nanoseconds added to SemanticKITTI's relative `times.txt` seconds (see [`semantickitti::DEFAULT_EPOCH_NANOS`]).
    pub epoch_nanos: Option<u64>,
}

/// What every reader resolves up front: the selected scans' files, poses and stamps.
#[derive(Debug, Clone, Default)]
pub struct SelectedScans {
    /// The sequence id as the dataset names it ("00", "0000").
    pub sequence: String,
    /// Frame numbers that will be read, in order.
    pub frames: Vec<usize>,
    pub scan_paths: Vec<PathBuf>,
    pub world_from_lidar: Vec<Pose>,
    pub timestamps_nanos: Vec<u64>,
    /// Total bytes of the scan files.
    pub input_bytes: u64,
    /// Every other file the reader reads (labels, calibration, poses, times).
    pub other_files: Vec<PathBuf>,
}

impl SelectedScans {
    pub fn new(sequence: &str) -> Self {
        Self {
            sequence: sequence.to_string(),
            ..Self::default()
        }
    }

    /// Adds a scan file with its pose and stamp, counting its bytes.
    pub fn push(
        &mut self,
        frame: usize,
        path: PathBuf,
        world_from_lidar: Pose,
        timestamp_nanos: u64,
    ) -> Result<()> {
        self.input_bytes += std::fs::metadata(&path)
            .map_err(|e| Error::io(&path, e))?
            .len();
        self.frames.push(frame);
        self.scan_paths.push(path);
        self.world_from_lidar.push(world_from_lidar);
        self.timestamps_nanos.push(timestamp_nanos);
        Ok(())
    }

    /// Errors at the first scan whose stamp is not after its predecessor's, naming the line of
    /// `times` (one line per frame) that holds it: MCAP consumers play scans in time order, and
    /// every stage pairs a scan with its ground truth and completion by its stamp, so two scans
    /// with one stamp would be told apart by nothing.
    pub fn check_times_increase(&self, times: &Path) -> Result<()> {
        match self.timestamps_nanos.windows(2).position(|w| w[1] <= w[0]) {
            Some(w) => Err(Error::parse(
                times,
                self.frames[w + 1] + 1,
                if self.timestamps_nanos[w + 1] == self.timestamps_nanos[w] {
                    format!(
                        "the same time as the scan before ({} ns): times must increase",
                        self.timestamps_nanos[w]
                    )
                } else {
                    "times go backwards".to_string()
                },
            )),
            None => Ok(()),
        }
    }

    /// The `position`-th selected scan, its cloud read from its file by `read`.
    pub fn scan(&self, position: usize, read: impl FnOnce(&Path) -> Result<Cloud>) -> Result<Scan> {
        let path = self
            .scan_paths
            .get(position)
            .ok_or_else(|| Error::invalid(format!("scan position {position} out of range")))?;
        Ok(Scan {
            index: self.frames[position],
            timestamp_nanos: self.timestamps_nanos[position],
            world_from_lidar: self.world_from_lidar[position],
            cloud: read(path)?,
        })
    }
}

/// A validated sequence ready to be read scan by scan.
pub trait Sequence: Send + Sync {
    fn kind(&self) -> DatasetKind;
    /// The selected scans.
    fn scans(&self) -> &SelectedScans;
    /// Frames inside the requested range that are skipped, with the reason (e.g. no pose).
    fn skipped(&self) -> &[(usize, String)];
    /// Reads the `position`-th selected scan (not the frame number).
    fn read(&self, position: usize) -> Result<Scan>;
    /// Named calibration matrices, recorded in the MCAP metadata.
    fn calibration(&self) -> Vec<(String, Pose)>;
    /// Whether scans carry labels.
    fn has_labels(&self) -> bool;

    /// The sequence id as the dataset names it ("00", "0000").
    fn sequence(&self) -> &str {
        &self.scans().sequence
    }
    /// Frame numbers that will be read, in order.
    fn frames(&self) -> &[usize] {
        &self.scans().frames
    }
    /// Total bytes of the scan files that will be read (for throughput reports).
    fn input_bytes(&self) -> u64 {
        self.scans().input_bytes
    }
    /// Every file the sequence reads: an output must be none of them.
    fn input_files(&self) -> Vec<&Path> {
        let scans = self.scans();
        scans
            .scan_paths
            .iter()
            .chain(&scans.other_files)
            .map(PathBuf::as_path)
            .collect()
    }
}
