//! SemanticKITTI (KITTI odometry layout):
//! `ROOT/sequences/NN/{velodyne/*.bin, labels/*.label, calib.txt, poses.txt, times.txt}`.
//!
//! `poses.txt` holds camera-0 poses; the LiDAR pose in the world is `Tr⁻¹·P·Tr` with `Tr` the
//! velodyne→camera-0 calibration, so the world is the first scan's LiDAR frame (up to KITTI's
//! small calibration error).

use std::path::{Path, PathBuf};

use super::kitti_files::{
    keyed_lines, pose_from_3x4, read_labels, read_scan_bin, read_text, require_dir, selected_scans,
};
use super::{DatasetKind, ReadOptions, SelectedScans, Sequence};
use crate::cloud::Scan;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// SemanticKITTI's `times.txt` counts seconds from the start of the sequence. We add a fixed epoch
/// so timestamps look like real dates in viewers yet stay reproducible: 2011-10-03 00:00:00 UTC,
/// the recording day of KITTI odometry sequence 00 (raw drive 2011_10_03_0027).
pub const DEFAULT_EPOCH_NANOS: u64 = 1_317_600_000_000_000_000;

/// A validated SemanticKITTI sequence.
#[derive(Debug)]
pub struct SemanticKittiSequence {
    scans: SelectedScans,
    directory: PathBuf,
    label_paths: Vec<Option<PathBuf>>,
    camera_from_lidar: Pose,
    projections: Vec<(String, Pose)>,
    has_labels: bool,
    /// Selected frames whose `.bin` is empty, with the reason.
    skipped: Vec<(usize, String)>,
}

impl SemanticKittiSequence {
    /// Validates `root/sequences/<sequence>` and prepares to read the selected frames.
    pub fn open(root: &Path, sequence: &str, options: &ReadOptions) -> Result<Self> {
        let directory = root.join("sequences").join(sequence);
        if !directory.is_dir() {
            return Err(Error::format(
                &directory,
                format!("no such sequence folder (expected ROOT/sequences/{sequence}/)"),
            ));
        }
        let velodyne_dir = directory.join("velodyne");
        require_dir(&velodyne_dir, "velodyne")?;
        // An empty .bin is a scan the sensor never delivered: skipped and listed, not a scan
        // of 0 points that every stage would then have to refuse.
        let (empty, selected): (Vec<_>, Vec<_>) = selected_scans(&velodyne_dir, options)?
            .into_iter()
            .partition(|(_, path)| {
                std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.len() == 0)
            });
        let skipped: Vec<(usize, String)> = empty
            .iter()
            .map(|(frame, path)| (*frame, format!("{} is empty (0 points)", path.display())))
            .collect();
        if selected.is_empty() {
            return Err(Error::format(
                &velodyne_dir,
                format!(
                    "every selected scan is empty ({} files of 0 bytes)",
                    empty.len()
                ),
            ));
        }

        let calib_path = directory.join("calib.txt");
        let (camera_from_lidar, projections) = read_calib(&calib_path)?;
        let lidar_from_camera = camera_from_lidar
            .inverse()
            .ok_or_else(|| Error::format(&calib_path, "Tr is singular"))?;

        let poses_path = directory.join("poses.txt");
        let camera_poses = read_poses(&poses_path)?;
        let times_path = directory.join("times.txt");
        let times = read_times(&times_path)?;
        let last_frame = selected.last().map(|(f, _)| *f).unwrap_or(0);
        if camera_poses.len() <= last_frame {
            return Err(Error::format(
                &poses_path,
                format!(
                    "{} lines, but scan {last_frame:06}.bin needs line {}",
                    camera_poses.len(),
                    last_frame + 1
                ),
            ));
        }
        if times.len() <= last_frame {
            return Err(Error::format(
                &times_path,
                format!(
                    "{} lines, but scan {last_frame:06}.bin needs line {}",
                    times.len(),
                    last_frame + 1
                ),
            ));
        }
        let epoch = options.epoch_nanos.unwrap_or(DEFAULT_EPOCH_NANOS);

        let labels_dir = directory.join("labels");
        let mut label_paths = Vec::with_capacity(selected.len());
        let mut missing = Vec::new();
        for (frame, _) in &selected {
            let p = labels_dir.join(format!("{frame:06}.label"));
            if p.is_file() {
                label_paths.push(Some(p));
            } else if p.exists() {
                // There, but a directory, FIFO or device: a broken dataset, never "missing".
                return Err(Error::format(&p, "is not a regular file"));
            } else {
                missing.push(*frame);
                label_paths.push(None);
            }
        }
        let labelled = selected.len() - missing.len();
        if labelled > 0 && !missing.is_empty() && !options.allow_missing_labels {
            let names: Vec<String> = missing
                .iter()
                .take(10)
                .map(|f| format!("{f:06}.label"))
                .collect();
            return Err(Error::format(
                &labels_dir,
                format!(
                    "{} of {} scans have no label file ({}{}); pass --allow-missing-labels to ingest them without labels",
                    missing.len(),
                    selected.len(),
                    names.join(", "),
                    if missing.len() > 10 { ", ..." } else { "" }
                ),
            ));
        }

        let mut scans = SelectedScans::new(sequence);
        scans.other_files = [calib_path, poses_path, times_path.clone()]
            .into_iter()
            .chain(label_paths.iter().flatten().cloned())
            .collect();
        for (frame, path) in selected {
            let world_from_lidar = lidar_from_camera
                .compose(&camera_poses[frame])
                .compose(&camera_from_lidar);
            let secs = times[frame];
            if secs < 0.0 {
                return Err(Error::parse(
                    &times_path,
                    frame + 1,
                    format!("negative time {secs}"),
                ));
            }
            let stamp = stamp_nanos(epoch, secs)
                .ok_or_else(|| {
                    Error::parse(
                        &times_path,
                        frame + 1,
                        format!(
                            "time {secs} s after the epoch {epoch} ns (--epoch-nanos) is past u64 nanoseconds"
                        ),
                    )
                })?;
            scans.push(frame, path, world_from_lidar, stamp)?;
        }
        scans.check_times_increase(&times_path)?;
        Ok(Self {
            scans,
            directory,
            label_paths,
            camera_from_lidar,
            projections,
            has_labels: labelled > 0,
            skipped,
        })
    }

    pub fn directory(&self) -> &Path {
        &self.directory
    }

    /// `Tr`: the velodyne → camera-0 calibration.
    pub fn camera_from_lidar(&self) -> Pose {
        self.camera_from_lidar
    }
}

impl Sequence for SemanticKittiSequence {
    fn kind(&self) -> DatasetKind {
        DatasetKind::SemanticKitti
    }
    fn scans(&self) -> &SelectedScans {
        &self.scans
    }
    fn skipped(&self) -> &[(usize, String)] {
        &self.skipped
    }
    fn read(&self, position: usize) -> Result<Scan> {
        self.scans.scan(position, |path| {
            let mut cloud = read_scan_bin(path)?;
            if let Some(Some(label_path)) = self.label_paths.get(position) {
                cloud.labels = Some(read_labels(label_path, cloud.len())?);
            }
            Ok(cloud)
        })
    }
    fn calibration(&self) -> Vec<(String, Pose)> {
        let mut out = self.projections.clone();
        out.push(("Tr".to_string(), self.camera_from_lidar));
        out
    }
    fn has_labels(&self) -> bool {
        self.has_labels
    }
}

/// Reads `calib.txt`: `P0:`..`P3:` projections (kept for the metadata) and `Tr:`.
/// `epoch` plus `secs` in nanoseconds, `None` where that overflows u64 (a release build would
/// wrap silently).
fn stamp_nanos(epoch: u64, secs: f64) -> Option<u64> {
    let nanos = (secs * 1e9).round();
    // u64::MAX as f64 rounds up to 2^64, so below it the cast is exact, never saturating.
    (nanos.is_finite() && nanos >= 0.0 && nanos < u64::MAX as f64)
        .then_some(nanos as u64)
        .and_then(|n| epoch.checked_add(n))
}

pub fn read_calib(path: &Path) -> Result<(Pose, Vec<(String, Pose)>)> {
    parse_calib(path, &read_text(path)?)
}

/// [`read_calib`] of text already read; `path` names the file in errors.
pub fn parse_calib(path: &Path, text: &str) -> Result<(Pose, Vec<(String, Pose)>)> {
    let mut tr = None;
    let mut projections = Vec::new();
    for (line, key, rest) in keyed_lines(path, text, "KEY: 12 numbers")? {
        match key {
            "Tr" => tr = Some(pose_from_3x4(path, line, rest)?),
            "P0" | "P1" | "P2" | "P3" => {
                let v = super::kitti_files::parse_numbers(path, line, rest, 12)?;
                let arr: [f64; 12] = v
                    .try_into()
                    .map_err(|_| Error::parse(path, line, "expected 12 numbers"))?;
                projections.push((key.to_string(), Pose::from_row_major_3x4(&arr)));
            }
            _ => {}
        }
    }
    let tr = tr
        .ok_or_else(|| Error::format(path, "no \"Tr:\" line (velodyne to camera-0 calibration)"))?;
    Ok((tr, projections))
}

/// Reads `poses.txt`: one 3×4 camera-0 pose per line.
pub fn read_poses(path: &Path) -> Result<Vec<Pose>> {
    parse_poses(path, &read_text(path)?)
}

/// [`read_poses`] of text already read; `path` names the file in errors.
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<Pose>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| pose_from_3x4(path, i + 1, l))
        .collect()
}

/// Reads `times.txt`: seconds since the sequence start, one per line.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    parse_times(path, &read_text(path)?)
}

/// [`read_times`] of text already read; `path` names the file in errors.
pub fn parse_times(path: &Path, text: &str) -> Result<Vec<f64>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    Error::parse(
                        path,
                        i + 1,
                        format!("{:?} is not a time in seconds", l.trim()),
                    )
                })
        })
        .collect()
}
