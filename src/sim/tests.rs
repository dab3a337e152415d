//! End-to-end checks of the simulator against the real data and against itself: written files
//! are read back with a reader written here (not the project's ingest), so a wrong pose
//! convention in the writer cannot hide behind the same mistake in the reader.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};

use super::*;
use crate::geometry::Point;

const REAL_SCAN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/semantickitti-real/sequences/00/velodyne/000000.bin"
);

fn read_points(path: &Path) -> Vec<[f32; 4]> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(bytes.len() % 16, 0);
    bytes
        .chunks_exact(16)
        .map(|c| {
            let f =
                |k: usize| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]);
            [f(0), f(1), f(2), f(3)]
        })
        .collect()
}

fn read_labels(path: &Path) -> Vec<u32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn numbers(text: &str) -> Vec<f64> {
    text.split_whitespace()
        .map(|v| v.parse::<f64>().unwrap())
        .collect()
}

fn pose_of(values: &[f64]) -> Pose {
    let array: [f64; 12] = values[..12].try_into().unwrap();
    Pose::from_row_major_3x4(&array)
}

/// LiDAR poses of a written SemanticKITTI sequence: `Tr⁻¹·P·Tr` from calib.txt and poses.txt.
fn semantickitti_lidar_poses(sequence_dir: &Path) -> Vec<Pose> {
    let calib = std::fs::read_to_string(sequence_dir.join("calib.txt")).unwrap();
    let tr_line = calib.lines().find_map(|l| l.strip_prefix("Tr:")).unwrap();
    let tr = pose_of(&numbers(tr_line));
    let tr_inv = tr.inverse().unwrap();
    std::fs::read_to_string(sequence_dir.join("poses.txt"))
        .unwrap()
        .lines()
        .map(|line| tr_inv.compose(&pose_of(&numbers(line))).compose(&tr))
        .collect()
}

/// A uniform hash grid for nearest-neighbour queries in the tests.
struct Grid {
    cell: f32,
    cells: HashMap<[i32; 3], Vec<Point>>,
}

impl Grid {
    fn new(points: &[Point], cell: f32) -> Self {
        let mut cells: HashMap<[i32; 3], Vec<Point>> = HashMap::new();
        for &p in points {
            cells
                .entry(crate::geometry::voxel_at_point(p, cell))
                .or_default()
                .push(p);
        }
        Self { cell, cells }
    }

    /// Points within one cell's distance of `p` (from the 27 cells around it).
    fn near(&self, p: Point) -> Vec<Point> {
        let key = crate::geometry::voxel_at_point(p, self.cell);
        let mut out = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(points) = self.cells.get(&[key[0] + dx, key[1] + dy, key[2] + dz]) {
                        out.extend_from_slice(points);
                    }
                }
            }
        }
        out
    }

    fn nearest_distance(&self, p: Point) -> Option<f32> {
        self.near(p)
            .iter()
            .map(|q| crate::geometry::norm([q[0] - p[0], q[1] - p[1], q[2] - p[2]]))
            .min_by(f32::total_cmp)
    }

    /// Distance from `p` to the plane fitted to its 12 nearest neighbours (None if too few).
    fn plane_distance(&self, p: Point) -> Option<f32> {
        let mut near = self.near(p);
        let d2 = |q: &Point| (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
        near.sort_by(|a, b| d2(a).total_cmp(&d2(b)));
        near.truncate(12);
        if near.len() < 6 || d2(&near[near.len() - 1]) > self.cell * self.cell {
            return None;
        }
        let to_v = |q: &Point| Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]));
        let mean = near.iter().map(to_v).sum::<Vector3<f64>>() / near.len() as f64;
        let mut covariance = Matrix3::zeros();
        for q in &near {
            let v = to_v(q) - mean;
            covariance += v * v.transpose();
        }
        let eigen = covariance.symmetric_eigen();
        let (smallest, _) =
            eigen
                .eigenvalues
                .iter()
                .enumerate()
                .fold((0, f64::MAX), |best, (i, &value)| {
                    if value < best.1 { (i, value) } else { best }
                });
        let normal = eigen.eigenvectors.column(smallest).into_owned();
        Some(((to_v(&p) - mean).dot(&normal)).abs() as f32)
    }
}

fn median_f32(mut values: Vec<f32>) -> f32 {
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}

fn is_static(label: u32) -> bool {
    let semantic = (label & 0xFFFF) as u16;
    semantic != semantic::MOVING_CAR && semantic != semantic::MOVING_PERSON
}

/// Static points of a scan moved into the world by `world_from_lidar`.
fn static_world_points(
    points: &[[f32; 4]],
    labels: Option<&[u32]>,
    world_from_lidar: &Pose,
) -> Vec<Point> {
    points
        .iter()
        .enumerate()
        .filter(|(i, _)| labels.is_none_or(|labels| is_static(labels[*i])))
        .map(|(_, p)| world_from_lidar.transform_point([p[0], p[1], p[2]]))
        .collect()
}

/// Median point-to-plane distance of every 7th point of `b` to the surface sampled by `a`.
fn median_plane_distance(a: &[Point], b: &[Point]) -> f32 {
    let grid = Grid::new(a, 0.5);
    let distances: Vec<f32> = b
        .iter()
        .step_by(7)
        .filter_map(|&p| grid.plane_distance(p))
        .collect();
    assert!(
        distances.len() > 1000,
        "only {} overlapping points",
        distances.len()
    );
    median_f32(distances)
}

fn options(dir: &Path, frames: usize, seed: u64, azimuth_steps: usize) -> SimulateOptions {
    SimulateOptions {
        out_dir: dir.to_path_buf(),
        frames,
        seed,
        azimuth_steps,
        ..SimulateOptions::default()
    }
}

fn relative_files(root: &Path, files: &[PathBuf]) -> BTreeSet<PathBuf> {
    files
        .iter()
        .map(|f| f.strip_prefix(root).unwrap().to_path_buf())
        .collect()
}

#[test]
fn same_seed_gives_identical_bytes_and_other_seeds_differ() {
    let dirs: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let a = simulate(&options(dirs[0].path(), 3, 7, 256), &mut |_, _| {}).unwrap();
    let b = simulate(&options(dirs[1].path(), 3, 7, 256), &mut |_, _| {}).unwrap();
    let c = simulate(&options(dirs[2].path(), 3, 8, 256), &mut |_, _| {}).unwrap();
    assert_eq!(c.frames, 3);
    let files = relative_files(dirs[0].path(), &a.files);
    assert_eq!(files, relative_files(dirs[1].path(), &b.files));
    assert_eq!(files.len(), 3 * 2 + 3);
    for file in &files {
        let bytes_a = std::fs::read(dirs[0].path().join(file)).unwrap();
        let bytes_b = std::fs::read(dirs[1].path().join(file)).unwrap();
        assert!(
            bytes_a == bytes_b,
            "{} differs between two runs of seed 7",
            file.display()
        );
    }
    let scan = Path::new("sequences/00/velodyne/000001.bin");
    assert_ne!(
        std::fs::read(dirs[0].path().join(scan)).unwrap(),
        std::fs::read(dirs[2].path().join(scan)).unwrap()
    );
    let poses = Path::new("sequences/00/poses.txt");
    assert_ne!(
        std::fs::read(dirs[0].path().join(poses)).unwrap(),
        std::fs::read(dirs[2].path().join(poses)).unwrap()
    );
}

#[test]
fn a_default_scan_looks_like_the_real_one() {
    let dir = tempfile::tempdir().unwrap();
    let summary = simulate(
        &options(dir.path(), 1, 7, DEFAULT_AZIMUTH_STEPS),
        &mut |_, _| {},
    )
    .unwrap();
    let sequence = dir.path().join("sequences/00");
    let simulated = read_points(&sequence.join("velodyne/000000.bin"));
    let labels = read_labels(&sequence.join("labels/000000.label"));
    assert_eq!(simulated.len(), labels.len());
    assert_eq!(summary.points_per_scan_min, simulated.len());
    let real = read_points(Path::new(REAL_SCAN));
    assert_eq!(real.len(), 124_668);

    // Points per scan within ±30 % of the real scan.
    let ratio = simulated.len() as f64 / real.len() as f64;
    assert!(
        (0.7..=1.3).contains(&ratio),
        "{} simulated vs {} real points",
        simulated.len(),
        real.len()
    );

    // Range distribution: median and 90th percentile within a factor of 2, nothing beyond 120 m.
    let ranges = |points: &[[f32; 4]]| -> Vec<f32> {
        let mut r: Vec<f32> = points
            .iter()
            .map(|p| crate::geometry::norm([p[0], p[1], p[2]]))
            .collect();
        r.sort_by(f32::total_cmp);
        r
    };
    let (sim_ranges, real_ranges) = (ranges(&simulated), ranges(&real));
    for q in [0.5, 0.9] {
        let at = |r: &[f32]| r[(q * (r.len() - 1) as f64) as usize];
        let (s, r) = (at(&sim_ranges), at(&real_ranges));
        assert!(
            s > r / 2.0 && s < r * 2.0,
            "range quantile {q}: simulated {s} m, real {r} m"
        );
    }
    assert!(sim_ranges.last().copied().unwrap_or(0.0) <= 120.0 + 0.1);
    assert!(simulated.iter().all(|p| (0.0..=1.0).contains(&p[3])));

    // Beam structure: elevation angles cluster into exactly 64 narrow rings.
    let mut elevations: Vec<f64> = simulated
        .iter()
        .map(|p| {
            let r = f64::from(crate::geometry::norm([p[0], p[1], p[2]]));
            (f64::from(p[2]) / r).asin().to_degrees()
        })
        .collect();
    elevations.sort_by(f64::total_cmp);
    let mut rings = vec![(elevations[0], elevations[0])];
    for &e in &elevations[1..] {
        let last = rings.len() - 1;
        if e - rings[last].1 > 0.1 {
            rings.push((e, e));
        } else {
            rings[last].1 = e;
        }
    }
    assert_eq!(rings.len(), 64, "elevation clusters: {rings:?}");
    assert!(
        rings.iter().all(|(lo, hi)| hi - lo < 0.02),
        "rings too wide: {rings:?}"
    );
    assert!((rings[63].1 - 2.0).abs() < 0.05 && (rings[0].0 + 24.8).abs() < 0.05);

    // Labels: road, building, car, vegetation, pole and a moving class.
    let present: BTreeSet<u16> = labels.iter().map(|l| (l & 0xFFFF) as u16).collect();
    for label in [
        semantic::ROAD,
        semantic::BUILDING,
        semantic::CAR,
        semantic::VEGETATION,
        semantic::POLE,
    ] {
        assert!(
            present.contains(&label),
            "label {label} missing from {present:?}"
        );
    }
    assert!(present.contains(&semantic::MOVING_CAR) || present.contains(&semantic::MOVING_PERSON));
    // Things carry instance ids, stuff does not.
    for &l in &labels {
        let (semantic, instance) = ((l & 0xFFFF) as u16, l >> 16);
        match semantic {
            semantic::CAR | semantic::MOVING_CAR | semantic::MOVING_PERSON | semantic::PERSON => {
                assert!(instance > 0)
            }
            _ => assert_eq!(instance, 0, "label {semantic}"),
        }
    }
}

#[test]
fn consecutive_scans_registered_by_written_poses_overlap() {
    let dir = tempfile::tempdir().unwrap();
    simulate(&options(dir.path(), 3, 7, 1024), &mut |_, _| {}).unwrap();
    let sequence = dir.path().join("sequences/00");
    let poses = semantickitti_lidar_poses(&sequence);
    assert_eq!(poses.len(), 3);
    assert!((poses[0].matrix - nalgebra::Matrix4::identity()).norm() < 1e-6);
    let times: Vec<f64> = numbers(&std::fs::read_to_string(sequence.join("times.txt")).unwrap());
    assert_eq!(times.len(), 3);
    assert!(times[0] == 0.0 && times[1] > 0.09 && times[2] > times[1]);
    let scan = |i: usize| {
        let points = read_points(&sequence.join(format!("velodyne/{i:06}.bin")));
        let labels = read_labels(&sequence.join(format!("labels/{i:06}.label")));
        (points, labels)
    };
    let (p0, l0) = scan(0);
    let (p2, l2) = scan(2);
    // The ego vehicle moved: without the poses the scans would not line up.
    let travelled = (poses[2].translation() - poses[0].translation()).norm();
    assert!(travelled > 1.0, "travelled {travelled} m");
    let world0 = static_world_points(&p0, Some(&l0), &poses[0]);
    let world2 = static_world_points(&p2, Some(&l2), &poses[2]);
    let registered = median_plane_distance(&world0, &world2);
    assert!(
        registered < 0.03,
        "median point-to-plane distance {registered} m"
    );
    let unregistered =
        median_plane_distance(&world0, &static_world_points(&p2, Some(&l2), &poses[0]));
    assert!(
        unregistered > 3.0 * registered,
        "poses make no difference: {unregistered} vs {registered}"
    );
}

#[test]
fn kitti360_layout_poses_agree_on_world_points() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SimulateOptions {
        layout: Layout::Kitti360,
        sequence: "0000".into(),
        ..options(dir.path(), 16, 3, 1024)
    };
    let summary = simulate(&opts, &mut |_, _| {}).unwrap();
    assert_eq!(summary.frames_without_pose, vec![0, 1, 13]);
    let drive = "2013_05_28_drive_0000_sync";
    let raw = dir
        .path()
        .join("data_3d_raw")
        .join(drive)
        .join("velodyne_points");
    let stamps = std::fs::read_to_string(raw.join("timestamps.txt")).unwrap();
    let stamps: Vec<&str> = stamps.lines().collect();
    assert_eq!(stamps.len(), 16);
    assert_eq!(stamps[0], "2013-05-28 08:46:02.903844544");
    assert!(stamps[1].starts_with("2013-05-28 08:46:03.0") && stamps[1].len() == 29);
    assert!(raw.join("data/0000000015.bin").exists());

    let calibration = dir.path().join("calibration");
    let cam_to_velo = pose_of(&numbers(
        &std::fs::read_to_string(calibration.join("calib_cam_to_velo.txt")).unwrap(),
    ));
    let cam_to_pose_text =
        std::fs::read_to_string(calibration.join("calib_cam_to_pose.txt")).unwrap();
    let image_00 = cam_to_pose_text
        .lines()
        .find_map(|l| l.strip_prefix("image_00:"))
        .unwrap();
    let pose_from_velo = pose_of(&numbers(image_00)).compose(&cam_to_velo.inverse().unwrap());
    let poses_text =
        std::fs::read_to_string(dir.path().join("data_poses").join(drive).join("poses.txt"))
            .unwrap();
    let mut world_from_velo = HashMap::new();
    for line in poses_text.lines() {
        let values = numbers(line);
        assert_eq!(values.len(), 13);
        world_from_velo.insert(
            values[0] as usize,
            pose_of(&values[1..]).compose(&pose_from_velo),
        );
    }
    let frames: BTreeSet<usize> = world_from_velo.keys().copied().collect();
    assert_eq!(frames, (2..16).filter(|&f| f != 13).collect());
    let cam0_text = std::fs::read_to_string(
        dir.path()
            .join("data_poses")
            .join(drive)
            .join("cam0_to_world.txt"),
    )
    .unwrap();
    assert_eq!(cam0_text.lines().count(), frames.len());
    assert!(
        cam0_text
            .lines()
            .all(|l| l.split_whitespace().count() == 17)
    );

    // The velodyne's up axis points up in the world, at the mounting height above the road.
    let first = &world_from_velo[&2];
    assert!(first.rotation_matrix()[(2, 2)] > 0.99);
    let (a, b) = (2, 12);
    let points = |f: usize| read_points(&raw.join(format!("data/{f:010}.bin")));
    let world_a = static_world_points(&points(a), None, &world_from_velo[&a]);
    let world_b = static_world_points(&points(b), None, &world_from_velo[&b]);
    // No labels in KITTI-360: moving actors stay in, so allow a little more than for SemanticKITTI.
    let registered = median_plane_distance(&world_a, &world_b);
    assert!(
        registered < 0.04,
        "median point-to-plane distance {registered} m"
    );
    assert!(
        std::fs::read_dir(raw.parent().unwrap())
            .unwrap()
            .all(|e| e.unwrap().file_name() != "labels")
    );
}

#[test]
fn dense_truth_contains_the_static_surfaces_the_scans_see() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SimulateOptions {
        dense_truth: true,
        dense_truth_spacing: 0.1,
        dense_truth_radius: 25.0,
        ..options(dir.path(), 2, 7, 512)
    };
    let summary = simulate(&opts, &mut |_, _| {}).unwrap();
    let sequence = dir.path().join("sequences/00");
    let truth = read_points(&sequence.join("dense_truth.bin"));
    let truth_labels = read_labels(&sequence.join("dense_truth.label"));
    assert_eq!(summary.dense_truth_points, Some(truth.len()));
    assert_eq!(truth.len(), truth_labels.len());
    assert!(truth_labels.iter().all(|&l| is_static(l)));
    let truth_points: Vec<Point> = truth.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let grid = Grid::new(&truth_points, 0.5);
    // Scan 0's static points within the truth's radius lie on the truth's surfaces.
    let poses = semantickitti_lidar_poses(&sequence);
    let points = read_points(&sequence.join("velodyne/000000.bin"));
    let labels = read_labels(&sequence.join("labels/000000.label"));
    let near: Vec<Point> = static_world_points(&points, Some(&labels), &poses[0])
        .into_iter()
        .filter(|p| (p[0] * p[0] + p[1] * p[1]).sqrt() < 20.0)
        .collect();
    assert!(near.len() > 1000);
    let distances: Vec<f32> = near
        .iter()
        .map(|&p| grid.nearest_distance(p).unwrap_or(f32::MAX))
        .collect();
    let covered = distances.iter().filter(|&&d| d < 0.12).count() as f64 / distances.len() as f64;
    assert!(
        covered > 0.97,
        "only {:.1} % of scan points are on the dense truth",
        100.0 * covered
    );
    // And the truth is not just everything: it is far smaller than sampling the whole scene.
    assert!(truth.len() < 2_000_000, "{} points", truth.len());
}

#[test]
fn bad_options_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    assert!(simulate(&options(dir.path(), 0, 7, 64), &mut |_, _| {}).is_err());
    assert!(simulate(&options(dir.path(), 1, 7, 0), &mut |_, _| {}).is_err());
    let bad_sequence = SimulateOptions {
        sequence: "0a".into(),
        ..options(dir.path(), 1, 7, 64)
    };
    assert!(simulate(&bad_sequence, &mut |_, _| {}).is_err());
    let mut calls = Vec::new();
    simulate(&options(dir.path(), 2, 7, 64), &mut |done, total| {
        calls.push((done, total))
    })
    .unwrap();
    assert_eq!(calls, vec![(1, 2), (2, 2)]);
}

#[test]
fn a_randomised_drive_is_seeded_keeps_its_poses_and_adds_clutter() {
    let domain = domain::Domain::draw(7);
    let plain = Simulation::new(7, 2, 256, 0.1).unwrap();
    let randomised = Simulation::in_domain(7, 2, 256, 0.1, Some(&domain)).unwrap();
    let again = Simulation::in_domain(7, 2, 256, 0.1, Some(&domain)).unwrap();
    // The same drive through a busier world: same poses and times, more parts, other scans.
    assert_eq!(plain.world_from_lidar(), randomised.world_from_lidar());
    assert_eq!(plain.timestamps_secs(), randomised.timestamps_secs());
    assert!(randomised.scene_parts() > plain.scene_parts() + 50);
    let scan = randomised.scan(1).unwrap();
    assert_eq!(scan, again.scan(1).unwrap());
    assert_ne!(scan, plain.scan(1).unwrap());
    let labels: BTreeSet<u32> = scan.labels.iter().map(|l| l & 0xFFFF).collect();
    assert!(labels.contains(&u32::from(semantic::ROAD)));
    // simulate --randomize writes the randomised drive; without it, the plain one.
    let dirs: Vec<tempfile::TempDir> = (0..2).map(|_| tempfile::tempdir().unwrap()).collect();
    let mut opts = options(dirs[0].path(), 2, 7, 256);
    opts.randomize = true;
    simulate(&opts, &mut |_, _| {}).unwrap();
    simulate(&options(dirs[1].path(), 2, 7, 256), &mut |_, _| {}).unwrap();
    let file = Path::new("sequences/00/velodyne/000001.bin");
    let written = read_points(&dirs[0].path().join(file));
    assert_eq!(written, scan.points);
    assert_eq!(
        read_points(&dirs[1].path().join(file)),
        plain.scan(1).unwrap().points
    );
}
