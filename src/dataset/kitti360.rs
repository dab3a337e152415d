//! KITTI-360 raw scans with the vehicle poses of `data_poses`:
//! `ROOT/data_3d_raw/2013_05_28_drive_SSSS_sync/velodyne_points/{data/*.bin, timestamps.txt}`,
//! `ROOT/data_poses/2013_05_28_drive_SSSS_sync/poses.txt` (frame-indexed, not every frame has one)
//! and `ROOT/calibration/{calib_cam_to_velo.txt, calib_cam_to_pose.txt}`.
//!
//! `world_from_velodyne = poses[frame] · pose_from_cam0 · (velo_from_cam0)⁻¹`.

use std::collections::BTreeMap;
use std::path::Path;

use super::kitti_files::{
    keyed_lines, pose_from_3x4, read_scan_bin, read_text, require_dir, selected_scans,
};
use super::{DatasetKind, ReadOptions, SelectedScans, Sequence};
use crate::cloud::Scan;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// The drive folder name KITTI-360 uses for a sequence number.
pub fn drive_name(sequence: &str) -> String {
    format!("2013_05_28_drive_{sequence}_sync")
}

/// A validated KITTI-360 sequence.
#[derive(Debug)]
pub struct Kitti360Sequence {
    scans: SelectedScans,
    skipped: Vec<(usize, String)>,
    calibration: Vec<(String, Pose)>,
}

impl Kitti360Sequence {
    /// Validates the layout for `sequence` (e.g. "0000") and prepares to read the selected frames.
    /// Frames without a pose are skipped and listed in [`Sequence::skipped`].
    pub fn open(root: &Path, sequence: &str, options: &ReadOptions) -> Result<Self> {
        let drive = drive_name(sequence);
        let raw_dir = root
            .join("data_3d_raw")
            .join(&drive)
            .join("velodyne_points");
        require_dir(&raw_dir, "velodyne_points")?;
        let data_dir = raw_dir.join("data");
        require_dir(&data_dir, "velodyne_points/data")?;
        let selected = selected_scans(&data_dir, options)?;

        let timestamps_path = raw_dir.join("timestamps.txt");
        let timestamps = read_timestamps(&timestamps_path)?;
        let poses_path = root.join("data_poses").join(&drive).join("poses.txt");
        let poses = read_frame_poses(&poses_path)?;

        let calib_dir = root.join("calibration");
        let cam_to_velo_path = calib_dir.join("calib_cam_to_velo.txt");
        let velo_from_cam0 = read_single_matrix(&cam_to_velo_path)?;
        let cam_to_pose_path = calib_dir.join("calib_cam_to_pose.txt");
        let cameras = read_cam_to_pose(&cam_to_pose_path)?;
        let pose_from_cam0 = cameras
            .iter()
            .find(|(k, _)| k == "image_00")
            .map(|(_, p)| *p)
            .ok_or_else(|| Error::format(&cam_to_pose_path, "no \"image_00:\" line"))?;
        let cam0_from_velo = velo_from_cam0
            .inverse()
            .ok_or_else(|| Error::format(&cam_to_velo_path, "the matrix is singular"))?;
        let pose_from_velo = pose_from_cam0.compose(&cam0_from_velo);

        let mut scans = SelectedScans::new(sequence);
        scans.other_files = vec![
            timestamps_path.clone(),
            poses_path.clone(),
            cam_to_velo_path,
            cam_to_pose_path,
        ];
        let mut skipped = Vec::new();
        for (frame, path) in selected {
            let Some(stamp) = timestamps.get(frame) else {
                return Err(Error::format(
                    &timestamps_path,
                    format!(
                        "{} lines, but scan {frame:010}.bin needs line {}",
                        timestamps.len(),
                        frame + 1
                    ),
                ));
            };
            let Some(world_from_pose) = poses.get(&frame) else {
                skipped.push((frame, "no pose in data_poses/poses.txt".to_string()));
                continue;
            };
            scans.push(
                frame,
                path,
                world_from_pose.compose(&pose_from_velo),
                *stamp,
            )?;
        }
        if scans.frames.is_empty() {
            return Err(Error::format(
                &poses_path,
                "none of the selected frames has a pose",
            ));
        }
        scans.check_times_increase(&timestamps_path)?;
        let mut calibration = cameras;
        calibration.push(("cam0_to_velo".to_string(), velo_from_cam0));
        calibration.push(("velo_to_pose".to_string(), pose_from_velo));
        Ok(Self {
            scans,
            skipped,
            calibration,
        })
    }
}

impl Sequence for Kitti360Sequence {
    fn kind(&self) -> DatasetKind {
        DatasetKind::Kitti360
    }
    fn scans(&self) -> &SelectedScans {
        &self.scans
    }
    fn skipped(&self) -> &[(usize, String)] {
        &self.skipped
    }
    fn read(&self, position: usize) -> Result<Scan> {
        self.scans.scan(position, read_scan_bin)
    }
    fn calibration(&self) -> Vec<(String, Pose)> {
        self.calibration.clone()
    }
    fn has_labels(&self) -> bool {
        false
    }
}

/// Parses `YYYY-MM-DD HH:MM:SS.fffffffff` (UTC) to nanoseconds since the Unix epoch.
pub fn parse_timestamp(text: &str) -> Option<u64> {
    let t = chrono::NaiveDateTime::parse_from_str(text.trim(), "%Y-%m-%d %H:%M:%S%.f").ok()?;
    u64::try_from(t.and_utc().timestamp_nanos_opt()?).ok()
}

fn read_timestamps(path: &Path) -> Result<Vec<u64>> {
    parse_timestamps(path, &read_text(path)?)
}

/// [`read_timestamps`] of text already read; `path` names the file in errors.
pub fn parse_timestamps(path: &Path, text: &str) -> Result<Vec<u64>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            parse_timestamp(l).ok_or_else(|| {
                Error::parse(
                    path,
                    i + 1,
                    format!(
                        "{:?} is not a timestamp like 2013-05-28 08:46:02.903844544",
                        l.trim()
                    ),
                )
            })
        })
        .collect()
}

/// `frame r11 r12 r13 t1 r21 r22 r23 t2 r31 r32 r33 t3` per line.
fn read_frame_poses(path: &Path) -> Result<BTreeMap<usize, Pose>> {
    parse_frame_poses(path, &read_text(path)?)
}

/// [`read_frame_poses`] of text already read; `path` names the file in errors.
pub fn parse_frame_poses(path: &Path, text: &str) -> Result<BTreeMap<usize, Pose>> {
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let (frame, rest) = line
            .trim()
            .split_once(char::is_whitespace)
            .ok_or_else(|| Error::parse(path, i + 1, "expected a frame number and 12 numbers"))?;
        let frame: usize = frame
            .parse()
            .map_err(|_| Error::parse(path, i + 1, format!("{frame:?} is not a frame number")))?;
        if out
            .insert(frame, pose_from_3x4(path, i + 1, rest)?)
            .is_some()
        {
            return Err(Error::parse(
                path,
                i + 1,
                format!("frame {frame} has two poses"),
            ));
        }
    }
    Ok(out)
}

fn read_single_matrix(path: &Path) -> Result<Pose> {
    parse_single_matrix(path, &read_text(path)?)
}

/// [`read_single_matrix`] of text already read; `path` names the file in errors.
pub fn parse_single_matrix(path: &Path, text: &str) -> Result<Pose> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .collect();
    match lines.as_slice() {
        [(i, line)] => pose_from_3x4(path, i + 1, line),
        _ => Err(Error::format(
            path,
            format!(
                "expected one line of 12 numbers, found {} lines",
                lines.len()
            ),
        )),
    }
}

fn read_cam_to_pose(path: &Path) -> Result<Vec<(String, Pose)>> {
    parse_cam_to_pose(path, &read_text(path)?)
}

/// [`read_cam_to_pose`] of text already read; `path` names the file in errors.
pub fn parse_cam_to_pose(path: &Path, text: &str) -> Result<Vec<(String, Pose)>> {
    keyed_lines(path, text, "image_0N: 12 numbers")?
        .into_iter()
        .map(|(line, key, rest)| Ok((key.to_string(), pose_from_3x4(path, line, rest)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_parse_to_utc_nanoseconds() {
        let n = parse_timestamp("2013-05-28 08:46:02.903844544").unwrap();
        assert_eq!(n, 1_369_730_762_903_844_544);
        assert!(parse_timestamp("yesterday").is_none());
    }
}
