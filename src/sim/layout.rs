//! Writers of the two datasets' folder layouts, byte-compatible with the real ones, and the
//! calibrations they carry.
//!
//! SemanticKITTI stores camera-0 poses in the first camera frame; the LiDAR pose is recovered as
//! `Tr⁻¹·P·Tr`, so we write `P = Tr·world_from_lidar·Tr⁻¹` with the first scan's LiDAR frame as
//! the world. KITTI-360 stores the pose of the vehicle (IMU) frame in a world frame; the LiDAR
//! pose is `poses[frame]·cam_to_pose(image_00)·cam_to_velo⁻¹`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use super::sensor::SensorScan;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// KITTI odometry sequence 00's camera projection matrices `P0`..`P3` (row-major 3×4).
pub const KITTI_PROJECTIONS: [[f64; 12]; 4] = [
    [
        718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
    ],
    [
        718.856, 0.0, 607.1928, -386.1448, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
    ],
    [
        718.856,
        0.0,
        607.1928,
        45.38225,
        0.0,
        718.856,
        185.2157,
        -0.1130887,
        0.0,
        0.0,
        1.0,
        0.003779761,
    ],
    [
        718.856,
        0.0,
        607.1928,
        -337.2877,
        0.0,
        718.856,
        185.2157,
        2.369057,
        0.0,
        0.0,
        1.0,
        0.004915215,
    ],
];

/// KITTI odometry sequence 00's `Tr` (velodyne → camera 0), row-major 3×4. Like the real one it
/// is only approximately orthonormal, which keeps readers honest about using a general inverse.
pub const KITTI_CAMERA_FROM_VELODYNE: [f64; 12] = [
    4.276802385584e-04,
    -9.999672484946e-01,
    -8.084491683471e-03,
    -1.198459927713e-02,
    -7.210626507497e-03,
    8.081198471645e-03,
    -9.999413164504e-01,
    -5.403984729748e-02,
    9.999738645903e-01,
    4.859485810390e-04,
    -7.206933692422e-03,
    -2.921968648686e-01,
];

/// KITTI-360's `calib_cam_to_velo.txt` (camera 0 → velodyne), row-major 3×4.
pub const KITTI360_VELODYNE_FROM_CAMERA: [f64; 12] = [
    0.04307104361,
    -0.08829286498,
    0.995162929,
    0.8043914418,
    -0.999004371,
    0.007784614041,
    0.04392796942,
    0.2993489574,
    -0.01162548558,
    -0.9960641394,
    -0.08786966659,
    -0.1770225824,
];

/// KITTI-360's `calib_cam_to_pose.txt` (camera k → vehicle pose frame, which is x forward, y
/// right, z down). `image_00` is the real value; `image_01` is it moved by the 0.6 m stereo
/// baseline along the camera's x axis; `image_02`/`image_03` are side-looking fisheye cameras.
pub const KITTI360_POSE_FROM_CAMERAS: [[f64; 12]; 4] = [
    [
        0.0371783278,
        -0.0986182135,
        0.9944306009,
        1.5752681039,
        0.9992675562,
        -0.0053553387,
        -0.0378902567,
        0.0043914093,
        0.0090621821,
        0.9951109327,
        0.0983468786,
        -0.65,
    ],
    [
        0.0371783278,
        -0.0986182135,
        0.9944306009,
        1.5975751006,
        0.9992675562,
        -0.0053553387,
        -0.0378902567,
        0.6039519430,
        0.0090621821,
        0.9951109327,
        0.0983468786,
        -0.6445626907,
    ],
    [
        1.0, 0.0, 0.0, 0.73, 0.0, 0.0, -1.0, -0.79, 0.0, 1.0, 0.0, -0.68,
    ],
    [
        -1.0, 0.0, 0.0, 0.73, 0.0, 0.0, 1.0, 0.81, 0.0, 1.0, 0.0, -0.68,
    ],
];

/// Start time of the KITTI-360 drives' timestamps (sequence 0000's first scan).
const KITTI360_START: (i32, u32, u32, u32, u32, u32, u32) = (2013, 5, 28, 8, 46, 2, 903_844_544);

/// SemanticKITTI's LiDAR → camera-0 transform `Tr`.
pub fn kitti_camera_from_velodyne() -> Pose {
    Pose::from_row_major_3x4(&KITTI_CAMERA_FROM_VELODYNE)
}

/// KITTI-360's LiDAR pose in the vehicle pose frame: `cam_to_pose(image_00)·cam_to_velo⁻¹`.
pub fn kitti360_pose_from_velodyne() -> Result<Pose> {
    let pose_from_camera = Pose::from_row_major_3x4(&KITTI360_POSE_FROM_CAMERAS[0]);
    let velodyne_from_camera = Pose::from_row_major_3x4(&KITTI360_VELODYNE_FROM_CAMERA);
    let camera_from_velodyne = invert(&velodyne_from_camera, "calib_cam_to_velo")?;
    Ok(pose_from_camera.compose(&camera_from_velodyne))
}

/// Where the simulation's world sits in the KITTI-360 world frame: a UTM-like offset and a turn,
/// so that a reader that confuses the frames fails loudly.
pub fn kitti360_world_from_simulation() -> Pose {
    let rotation = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 1.9);
    Pose::from_translation_rotation(nalgebra::Vector3::new(845.25, 3721.5, 115.75), rotation)
}

/// Whether KITTI-360's `poses.txt` leaves frame `frame` out. The real files have no pose for the
/// first frames and for short gaps; we drop frames 0 and 1 and every frame with
/// `frame % 20 == 13` (5 % of the rest).
pub fn kitti360_pose_omitted(frame: usize) -> bool {
    frame < 2 || frame % 20 == 13
}

fn invert(pose: &Pose, what: &str) -> Result<Pose> {
    pose.inverse()
        .ok_or_else(|| Error::invalid(format!("{what} is singular")))
}

/// Formats like C's `%.*e` (`1.037359e-01`): Rust's `{:e}` writes `1.037359e-1`.
pub fn c_exponential(value: f64, decimals: usize) -> String {
    let text = format!("{value:.decimals$e}");
    match text.split_once('e') {
        Some((mantissa, exponent)) => {
            let exponent: i32 = exponent.parse().unwrap_or(0);
            let sign = if exponent < 0 { '-' } else { '+' };
            format!("{mantissa}e{sign}{:02}", exponent.abs())
        }
        None => text,
    }
}

fn push_numbers(line: &mut String, values: &[f64], format: impl Fn(f64) -> String) {
    for (i, value) in values.iter().enumerate() {
        if i > 0 {
            line.push(' ');
        }
        line.push_str(&format(*value));
    }
}

/// Writes a cloud as a `.bin` and its `.label` file (one `write` each) and records both paths.
fn write_points_and_labels(
    bin: PathBuf,
    label: PathBuf,
    cloud: &SensorScan,
    files: &mut Vec<PathBuf>,
) -> Result<()> {
    write_file(&bin, &encode_points(&cloud.points))?;
    write_file(&label, &encode_labels(&cloud.labels))?;
    files.push(bin);
    files.push(label);
    Ok(())
}

/// `DIR/STEM.bin` and `DIR/STEM.label`: a cloud beside a layout's other files.
fn write_cloud_in(
    dir: &Path,
    stem: &str,
    cloud: &SensorScan,
    files: &mut Vec<PathBuf>,
) -> Result<()> {
    let bin = dir.join(format!("{stem}.bin"));
    let label = dir.join(format!("{stem}.label"));
    write_points_and_labels(bin, label, cloud, files)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| Error::io(path, source))
}

fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|source| Error::io(path, source))
}

/// KITTI's binary point format: little-endian f32 `x, y, z, intensity` per point.
pub fn encode_points(points: &[[f32; 4]]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for point in points {
        for value in point {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
    }
    bytes
}

/// SemanticKITTI's label format: little-endian u32 per point.
pub fn encode_labels(labels: &[u32]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(labels.len() * 4);
    for label in labels {
        bytes.extend_from_slice(&label.to_le_bytes());
    }
    bytes
}

/// `OUT/sequences/NN/` with `velodyne/`, `labels/`, `calib.txt`, `poses.txt`, `times.txt`.
#[derive(Debug)]
pub struct SemanticKittiWriter {
    sequence_dir: PathBuf,
    files: Vec<PathBuf>,
}

impl SemanticKittiWriter {
    pub fn create(out_dir: &Path, sequence: &str) -> Result<Self> {
        let sequence_dir = out_dir.join("sequences").join(sequence);
        create_dir(&sequence_dir.join("velodyne"))?;
        create_dir(&sequence_dir.join("labels"))?;
        Ok(Self {
            sequence_dir,
            files: Vec::new(),
        })
    }

    pub fn sequence_dir(&self) -> &Path {
        &self.sequence_dir
    }

    /// Writes `velodyne/NNNNNN.bin` and `labels/NNNNNN.label`, one `write` each.
    pub fn write_scan(&mut self, index: usize, scan: &SensorScan) -> Result<()> {
        let bin = self
            .sequence_dir
            .join("velodyne")
            .join(format!("{index:06}.bin"));
        let label = self
            .sequence_dir
            .join("labels")
            .join(format!("{index:06}.label"));
        write_points_and_labels(bin, label, scan, &mut self.files)
    }

    /// Writes a cloud beside the sequence's text files (the dense ground truth).
    pub fn write_cloud(&mut self, stem: &str, cloud: &SensorScan) -> Result<()> {
        write_cloud_in(&self.sequence_dir, stem, cloud, &mut self.files)
    }

    /// Writes `calib.txt`, `poses.txt` and `times.txt` for LiDAR poses given in any world frame
    /// (they are re-expressed relative to the first scan).
    pub fn finish(
        mut self,
        world_from_lidar: &[Pose],
        timestamps_secs: &[f64],
    ) -> Result<Vec<PathBuf>> {
        let camera_from_velodyne = kitti_camera_from_velodyne();
        let velodyne_from_camera = invert(&camera_from_velodyne, "Tr")?;
        let mut calib = String::new();
        for (k, projection) in KITTI_PROJECTIONS.iter().enumerate() {
            let _ = write!(calib, "P{k}: ");
            push_numbers(&mut calib, projection, |v| c_exponential(v, 12));
            calib.push('\n');
        }
        calib.push_str("Tr: ");
        push_numbers(&mut calib, &KITTI_CAMERA_FROM_VELODYNE, |v| {
            c_exponential(v, 12)
        });
        calib.push('\n');
        let calib_path = self.sequence_dir.join("calib.txt");
        write_file(&calib_path, calib.as_bytes())?;

        let first_from_world = match world_from_lidar.first() {
            Some(first) => invert(first, "first LiDAR pose")?,
            None => Pose::identity(),
        };
        let mut poses = String::with_capacity(world_from_lidar.len() * 200);
        for pose in world_from_lidar {
            let relative = first_from_world.compose(pose);
            let camera = camera_from_velodyne
                .compose(&relative)
                .compose(&velodyne_from_camera);
            push_numbers(&mut poses, &camera.to_row_major_3x4(), |v| {
                c_exponential(v, 9)
            });
            poses.push('\n');
        }
        let poses_path = self.sequence_dir.join("poses.txt");
        write_file(&poses_path, poses.as_bytes())?;

        let mut times = String::with_capacity(timestamps_secs.len() * 14);
        for &t in timestamps_secs {
            times.push_str(&c_exponential(t, 6));
            times.push('\n');
        }
        let times_path = self.sequence_dir.join("times.txt");
        write_file(&times_path, times.as_bytes())?;
        self.files.extend([calib_path, poses_path, times_path]);
        Ok(self.files)
    }
}

/// `OUT/data_3d_raw/2013_05_28_drive_SSSS_sync/velodyne_points/{data/*.bin, timestamps.txt}`,
/// `OUT/data_poses/2013_05_28_drive_SSSS_sync/{poses.txt, cam0_to_world.txt}` and
/// `OUT/calibration/{calib_cam_to_velo.txt, calib_cam_to_pose.txt}`.
#[derive(Debug)]
pub struct Kitti360Writer {
    raw_dir: PathBuf,
    poses_dir: PathBuf,
    calibration_dir: PathBuf,
    pose_gaps: bool,
    files: Vec<PathBuf>,
}

impl Kitti360Writer {
    /// `sequence` is the drive number ("0000"; shorter numbers are zero-padded to four digits).
    pub fn create(out_dir: &Path, sequence: &str) -> Result<Self> {
        let drive = format!("2013_05_28_drive_{sequence:0>4}_sync");
        let raw_dir = out_dir.join("data_3d_raw").join(&drive);
        let poses_dir = out_dir.join("data_poses").join(&drive);
        let calibration_dir = out_dir.join("calibration");
        create_dir(&raw_dir.join("velodyne_points").join("data"))?;
        create_dir(&poses_dir)?;
        create_dir(&calibration_dir)?;
        Ok(Self {
            raw_dir,
            poses_dir,
            calibration_dir,
            pose_gaps: true,
            files: Vec::new(),
        })
    }

    /// Whether `poses.txt` leaves out the frames [`kitti360_pose_omitted`] names (the default).
    pub fn with_pose_gaps(mut self, pose_gaps: bool) -> Self {
        self.pose_gaps = pose_gaps;
        self
    }

    /// The frames of a `frames`-scan drive that `finish` writes without a pose.
    pub fn omitted_frames(&self, frames: usize) -> Vec<usize> {
        if self.pose_gaps {
            (0..frames).filter(|&f| kitti360_pose_omitted(f)).collect()
        } else {
            Vec::new()
        }
    }

    /// `data_3d_raw/<drive>/`, where the dense ground truth goes.
    pub fn raw_dir(&self) -> &Path {
        &self.raw_dir
    }

    /// Writes `velodyne_points/data/FFFFFFFFFF.bin` (KITTI-360 raw scans have no labels).
    pub fn write_scan(&mut self, index: usize, scan: &SensorScan) -> Result<()> {
        let bin = self
            .raw_dir
            .join("velodyne_points")
            .join("data")
            .join(format!("{index:010}.bin"));
        write_file(&bin, &encode_points(&scan.points))?;
        self.files.push(bin);
        Ok(())
    }

    pub fn write_cloud(&mut self, stem: &str, cloud: &SensorScan) -> Result<()> {
        write_cloud_in(&self.raw_dir, stem, cloud, &mut self.files)
    }

    /// Writes timestamps, vehicle poses (leaving out the frames `kitti360_pose_omitted` names),
    /// camera-0 poses and the calibration files. `world_from_lidar` is in the simulation's frame.
    pub fn finish(
        mut self,
        world_from_lidar: &[Pose],
        timestamps_secs: &[f64],
    ) -> Result<Vec<PathBuf>> {
        let (year, month, day, hour, minute, second, nanos) = KITTI360_START;
        let start = chrono::NaiveDate::from_ymd_opt(year, month, day)
            .and_then(|date| date.and_hms_nano_opt(hour, minute, second, nanos))
            .ok_or_else(|| Error::invalid("bad KITTI-360 start time"))?;
        let mut stamps = String::with_capacity(timestamps_secs.len() * 30);
        for &t in timestamps_secs {
            let stamp = start + chrono::TimeDelta::nanoseconds((t * 1e9).round() as i64);
            let _ = writeln!(stamps, "{}", stamp.format("%Y-%m-%d %H:%M:%S%.9f"));
        }
        let stamps_path = self.raw_dir.join("velodyne_points").join("timestamps.txt");
        write_file(&stamps_path, stamps.as_bytes())?;

        let kitti_from_sim = kitti360_world_from_simulation();
        let velodyne_from_pose = invert(&kitti360_pose_from_velodyne()?, "pose_from_velodyne")?;
        let pose_from_camera = Pose::from_row_major_3x4(&KITTI360_POSE_FROM_CAMERAS[0]);
        let mut poses = String::with_capacity(world_from_lidar.len() * 160);
        let mut cameras = String::with_capacity(world_from_lidar.len() * 200);
        for (frame, lidar) in world_from_lidar.iter().enumerate() {
            if self.pose_gaps && kitti360_pose_omitted(frame) {
                continue;
            }
            let vehicle = kitti_from_sim.compose(lidar).compose(&velodyne_from_pose);
            let _ = write!(poses, "{frame} ");
            push_numbers(&mut poses, &vehicle.to_row_major_3x4(), |v| {
                format!("{v:.9}")
            });
            poses.push('\n');
            let camera: Matrix4<f64> = vehicle.compose(&pose_from_camera).matrix;
            let _ = write!(cameras, "{frame} ");
            let flat: Vec<f64> = (0..16).map(|i| camera[(i / 4, i % 4)]).collect();
            push_numbers(&mut cameras, &flat, |v| format!("{v:.9}"));
            cameras.push('\n');
        }
        let poses_path = self.poses_dir.join("poses.txt");
        write_file(&poses_path, poses.as_bytes())?;
        let cameras_path = self.poses_dir.join("cam0_to_world.txt");
        write_file(&cameras_path, cameras.as_bytes())?;

        let mut to_velo = String::new();
        push_numbers(&mut to_velo, &KITTI360_VELODYNE_FROM_CAMERA, |v| {
            format!("{v}")
        });
        to_velo.push('\n');
        let to_velo_path = self.calibration_dir.join("calib_cam_to_velo.txt");
        write_file(&to_velo_path, to_velo.as_bytes())?;
        let mut to_pose = String::new();
        for (k, values) in KITTI360_POSE_FROM_CAMERAS.iter().enumerate() {
            let _ = write!(to_pose, "image_{k:02}: ");
            push_numbers(&mut to_pose, values, |v| format!("{v}"));
            to_pose.push('\n');
        }
        let to_pose_path = self.calibration_dir.join("calib_cam_to_pose.txt");
        write_file(&to_pose_path, to_pose.as_bytes())?;
        self.files.extend([
            stamps_path,
            poses_path,
            cameras_path,
            to_velo_path,
            to_pose_path,
        ]);
        Ok(self.files)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_exponential_matches_printf() {
        assert_eq!(c_exponential(0.0, 6), "0.000000e+00");
        assert_eq!(c_exponential(0.1037359, 6), "1.037359e-01");
        assert_eq!(c_exponential(718.856, 12), "7.188560000000e+02");
        assert_eq!(c_exponential(-0.0120, 3), "-1.200e-02");
        assert_eq!(c_exponential(1.5e120, 2), "1.50e+120");
    }

    #[test]
    fn kitti360_velodyne_sits_above_the_vehicle_frame() {
        let pose_from_velodyne = kitti360_pose_from_velodyne().unwrap();
        let t = pose_from_velodyne.translation();
        // The pose frame's z points down: the LiDAR is 0.8-0.9 m above the IMU.
        assert!(t.z < -0.7 && t.z > -1.0, "{t:?}");
        let r = pose_from_velodyne.rotation_matrix();
        // Velodyne x forward, y left, z up vs. pose x forward, y right, z down: a roll of 180°.
        assert!(
            r[(0, 0)] > 0.99 && r[(1, 1)] < -0.99 && r[(2, 2)] < -0.99,
            "{r}"
        );
    }

    #[test]
    fn camera_calibrations_are_rotations() {
        for values in KITTI360_POSE_FROM_CAMERAS {
            let r = Pose::from_row_major_3x4(&values).rotation_matrix();
            assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-6);
            assert!((r.determinant() - 1.0).abs() < 1e-6);
        }
        assert!(kitti360_pose_omitted(0) && kitti360_pose_omitted(1) && kitti360_pose_omitted(13));
        assert!(!kitti360_pose_omitted(2) && !kitti360_pose_omitted(14));
    }
}
