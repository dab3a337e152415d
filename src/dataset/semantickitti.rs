//! SemanticKITTI (KITTI odometry layout):
//! `ROOT/sequences/NN/{velodyne/*.bin, labels/*.label, calib.txt, poses.txt, times.txt}`.
//!
//! `poses.txt` holds camera-0 poses; the LiDAR pose in the world is `Tr⁻¹·P·Tr` with `Tr` the
//! velodyne→camera-0 calibration, so the world is the first scan's LiDAR frame (up to KITTI's
//! small calibration error).

use std::path::{Path, PathBuf};

use super::kitti_files::{
    numbered_files, pose_from_3x4, read_labels, read_scan_bin, read_text, require_dir,
};
use super::{DatasetKind, ReadOptions, Sequence};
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
    sequence: String,
    directory: PathBuf,
    frames: Vec<usize>,
    scan_paths: Vec<PathBuf>,
    label_paths: Vec<Option<PathBuf>>,
    world_from_lidar: Vec<Pose>,
    timestamps_nanos: Vec<u64>,
    camera_from_lidar: Pose,
    projections: Vec<(String, Pose)>,
    input_bytes: u64,
    has_labels: bool,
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
        let all_scans = numbered_files(&velodyne_dir, "bin")?;
        let selected: Vec<(usize, PathBuf)> = all_scans
            .into_iter()
            .filter(|(f, _)| options.frames.contains(*f))
            .collect();
        if selected.is_empty() {
            return Err(Error::format(
                &velodyne_dir,
                format!("no .bin scans in frames {}", options.frames),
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

        let mut frames = Vec::with_capacity(selected.len());
        let mut scan_paths = Vec::with_capacity(selected.len());
        let mut world_from_lidar = Vec::with_capacity(selected.len());
        let mut timestamps_nanos = Vec::with_capacity(selected.len());
        let mut input_bytes = 0;
        for (frame, path) in selected {
            input_bytes += std::fs::metadata(&path)
                .map_err(|e| Error::io(&path, e))?
                .len();
            let camera_pose = camera_poses[frame];
            world_from_lidar.push(
                lidar_from_camera
                    .compose(&camera_pose)
                    .compose(&camera_from_lidar),
            );
            let secs = times[frame];
            if secs < 0.0 {
                return Err(Error::parse(
                    &times_path,
                    frame + 1,
                    format!("negative time {secs}"),
                ));
            }
            timestamps_nanos.push(epoch + (secs * 1e9).round() as u64);
            frames.push(frame);
            scan_paths.push(path);
        }
        if let Some(w) = timestamps_nanos.windows(2).position(|w| w[1] < w[0]) {
            return Err(Error::parse(
                &times_path,
                frames[w + 1] + 1,
                "times go backwards",
            ));
        }
        Ok(Self {
            sequence: sequence.to_string(),
            directory,
            frames,
            scan_paths,
            label_paths,
            world_from_lidar,
            timestamps_nanos,
            camera_from_lidar,
            projections,
            input_bytes,
            has_labels: labelled > 0,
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
    fn sequence(&self) -> &str {
        &self.sequence
    }
    fn frames(&self) -> &[usize] {
        &self.frames
    }
    fn skipped(&self) -> &[(usize, String)] {
        &[]
    }
    fn read(&self, position: usize) -> Result<Scan> {
        let path = self
            .scan_paths
            .get(position)
            .ok_or_else(|| Error::invalid(format!("scan position {position} out of range")))?;
        let mut cloud = read_scan_bin(path)?;
        if let Some(label_path) = &self.label_paths[position] {
            cloud.labels = Some(read_labels(label_path, cloud.len())?);
        }
        Ok(Scan {
            index: self.frames[position],
            timestamp_nanos: self.timestamps_nanos[position],
            world_from_lidar: self.world_from_lidar[position],
            cloud,
        })
    }
    fn calibration(&self) -> Vec<(String, Pose)> {
        let mut out = self.projections.clone();
        out.push(("Tr".to_string(), self.camera_from_lidar));
        out
    }
    fn input_bytes(&self) -> u64 {
        self.input_bytes
    }
    fn has_labels(&self) -> bool {
        self.has_labels
    }
}

/// Reads `calib.txt`: `P0:`..`P3:` projections (kept for the metadata) and `Tr:`.
pub fn read_calib(path: &Path) -> Result<(Pose, Vec<(String, Pose)>)> {
    let text = read_text(path)?;
    let mut tr = None;
    let mut projections = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let (key, rest) = line.split_once(':').ok_or_else(|| {
            Error::parse(
                path,
                i + 1,
                format!("expected \"KEY: 12 numbers\", found {line:?}"),
            )
        })?;
        let key = key.trim();
        match key {
            "Tr" => tr = Some(pose_from_3x4(path, i + 1, rest)?),
            "P0" | "P1" | "P2" | "P3" => {
                let v = super::kitti_files::parse_numbers(path, i + 1, rest, 12)?;
                let arr: [f64; 12] = v
                    .try_into()
                    .map_err(|_| Error::parse(path, i + 1, "expected 12 numbers"))?;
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
    let text = read_text(path)?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| pose_from_3x4(path, i + 1, l))
        .collect()
}

/// Reads `times.txt`: seconds since the sequence start, one per line.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    let text = read_text(path)?;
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
