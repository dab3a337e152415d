//! `lidar-mcap simulate`: fixtures regenerate byte-identically; simulated sequences go through
//! ingest and map like real data; the map builder's guarantees on a sequence with moving objects.

use std::collections::HashSet;
use std::path::Path;

use foxglove::messages::{FrameTransform, PointCloud};
use lidar_mcap::geometry::Pose;
use prost::Message;

use crate::util::*;

fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn fixtures_regenerate_byte_identically() {
    let dir = tempdir();
    for (name, args) in [
        (
            "semantickitti-sim",
            [
                "--layout",
                "semantickitti",
                "--sequence",
                "00",
                "--frames",
                "4",
                "--azimuth-steps",
                "180",
                "--seed",
                "1",
            ],
        ),
        (
            "kitti360-sim",
            [
                "--layout",
                "kitti360",
                "--sequence",
                "0000",
                "--frames",
                "6",
                "--azimuth-steps",
                "180",
                "--seed",
                "2",
            ],
        ),
    ] {
        let out = dir.path().join(name);
        let mut all = vec!["simulate", s(&out)];
        all.extend_from_slice(&args);
        run_ok(&all);
        let want = files(&fixtures().join(name));
        let got = files(&out);
        assert_eq!(
            got.iter().map(|f| &f.0).collect::<Vec<_>>(),
            want.iter().map(|f| &f.0).collect::<Vec<_>>()
        );
        for (g, w) in got.iter().zip(&want) {
            assert!(
                g.1 == w.1,
                "{name}/{} differs from the committed fixture",
                g.0
            );
        }
    }
    // Refuses to mix with an earlier run's files.
    let err = run_err(&[
        "simulate",
        s(&dir.path().join("semantickitti-sim")),
        "--frames",
        "2",
    ]);
    assert!(err.contains("already has files"), "{err}");
}

fn decode_scans(path: &Path) -> Vec<(PointCloud, Pose)> {
    let msgs = messages(path);
    let clouds: Vec<_> = msgs
        .iter()
        .filter(|m| m.0 == "/velodyne/points")
        .map(|m| PointCloud::decode(&m.5[..]).unwrap())
        .collect();
    let tfs: Vec<_> = msgs
        .iter()
        .filter(|m| m.0 == "/tf")
        .map(|m| FrameTransform::decode(&m.5[..]).unwrap())
        .collect();
    clouds
        .into_iter()
        .zip(tfs)
        .map(|(c, tf)| {
            let t = tf.translation.unwrap();
            let q = tf.rotation.unwrap();
            let pose = Pose::from_translation_rotation(
                nalgebra::Vector3::new(t.x, t.y, t.z),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    q.w, q.x, q.y, q.z,
                )),
            );
            (c, pose)
        })
        .collect()
}

/// (xyz, semantic label) of a decoded cloud.
fn points_labels(c: &PointCloud) -> Vec<([f32; 3], u16)> {
    let stride = c.point_stride as usize;
    let off = c
        .fields
        .iter()
        .find(|f| f.name == "label")
        .map(|f| f.offset as usize);
    c.data
        .chunks_exact(stride)
        .map(|r| {
            let f = |o: usize| f32::from_le_bytes(r[o..o + 4].try_into().unwrap());
            (
                [f(0), f(4), f(8)],
                off.map(|o| u16::from_le_bytes([r[o], r[o + 1]]))
                    .unwrap_or(0),
            )
        })
        .collect()
}

#[test]
fn simulated_sequence_ingests_registers_and_maps() {
    let dir = tempdir();
    let sim = dir.path().join("sim");
    run_ok(&[
        "simulate",
        s(&sim),
        "--frames",
        "6",
        "--seed",
        "3",
        "--dense-truth",
        "--dense-truth-spacing",
        "0.1",
    ]);
    let ingest = dir.path().join("sim.mcap");
    let out = run(&["ingest", "semantickitti", s(&sim), "-o", s(&ingest)]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.to_lowercase().contains("warn") && !stderr.contains("skipped"),
        "{stderr}"
    );

    let scans = decode_scans(&ingest);
    assert_eq!(scans.len(), 6);
    let labels: HashSet<u16> = scans
        .iter()
        .flat_map(|(c, _)| points_labels(c).into_iter().map(|p| p.1))
        .collect();
    for (class, id) in [
        ("road", 40),
        ("building", 50),
        ("car", 10),
        ("vegetation", 70),
        ("pole", 80),
    ] {
        assert!(labels.contains(&id), "no {class} ({id}) points: {labels:?}");
    }
    assert!(
        labels.contains(&252) || labels.contains(&254),
        "no moving class: {labels:?}"
    );

    // Registration: static building points of scan 1, moved by the poses into scan 0's world,
    // lie on scan 0's building surface.
    let world = |i: usize, class: u16| -> Vec<[f32; 3]> {
        points_labels(&scans[i].0)
            .into_iter()
            .filter(|(p, l)| *l == class && (p[0] * p[0] + p[1] * p[1]).sqrt() < 30.0)
            .map(|(p, _)| scans[i].1.transform_point(p))
            .collect()
    };
    let (a, b) = (world(0, 50), world(1, 50));
    let mut d = lidar_mcap::metrics::nearest_distances(&b, &a).unwrap();
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    assert!(median < 0.05, "median registration error {median} m");

    // Map: no moving point, one point per voxel, each scan's ground truth ⊂ map.
    let map = dir.path().join("map.mcap");
    run_ok(&["map", s(&ingest), s(&map)]);
    let msgs = messages(&map);
    let map_cloud =
        PointCloud::decode(&msgs.iter().find(|m| m.0 == "/map/points").unwrap().5[..]).unwrap();
    let map_pts = points_labels(&map_cloud);
    assert!(
        map_pts.iter().all(|(_, l)| *l > 1 && *l < 252),
        "moving or unlabeled point in the map"
    );
    let keys: HashSet<[i64; 3]> = map_pts
        .iter()
        .map(|(p, _)| p.map(|v| (v / 0.1).floor() as i64))
        .collect();
    assert_eq!(keys.len(), map_pts.len());
    let map_set: HashSet<[u32; 3]> = map_pts.iter().map(|(p, _)| p.map(f32::to_bits)).collect();
    let gts: Vec<_> = msgs
        .iter()
        .filter(|m| m.0 == "/ground_truth/points")
        .collect();
    assert_eq!(gts.len(), 6);
    for (i, gt) in gts.iter().enumerate() {
        let gt = PointCloud::decode(&gt.5[..]).unwrap();
        let pose = scans[i].1;
        let back: Vec<[f32; 3]> = points_labels(&gt)
            .into_iter()
            .map(|(p, _)| pose.transform_point(p))
            .collect();
        let map_pts_xyz: Vec<[f32; 3]> = map_pts.iter().map(|p| p.0).collect();
        let mut d = lidar_mcap::metrics::nearest_distances(&back, &map_pts_xyz).unwrap();
        d.sort_by(f64::total_cmp);
        // A round trip through f32 sensor coordinates moves points by float rounding only.
        assert!(
            d[d.len() - 1] < 1e-3,
            "scan {i}: ground-truth point {} m from the map",
            d[d.len() - 1]
        );
        let exact = back
            .iter()
            .filter(|p| map_set.contains(&p.map(f32::to_bits)))
            .count();
        assert!(
            exact * 10 >= back.len() * 5,
            "scan {i}: only {exact}/{} bit-exact",
            back.len()
        );
    }

    // Against the simulator's oracle (dense surface samples in the same world frame).
    let dense =
        lidar_mcap::dataset::read_scan_bin(&sim.join("sequences/00/dense_truth.bin")).unwrap();
    // The oracle covers surfaces within its radius (40 m) of the drive: compare the map there.
    let centers: Vec<_> = scans.iter().map(|(_, p)| p.translation()).collect();
    let map_xyz: Vec<[f32; 3]> = map_pts
        .iter()
        .map(|p| p.0)
        .filter(|p| {
            centers
                .iter()
                .any(|c| ((p[0] as f64 - c.x).powi(2) + (p[1] as f64 - c.y).powi(2)).sqrt() < 30.0)
        })
        .collect();
    let mut d = lidar_mcap::metrics::nearest_distances(&map_xyz, &dense.points).unwrap();
    let map_to_truth = d.iter().sum::<f64>() / d.len() as f64;
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    let cd = lidar_mcap::metrics::chamfer(&map_xyz, &dense.points).unwrap();
    eprintln!(
        "map vs dense truth within 30 m of the drive: map→truth mean {map_to_truth:.4} m, median {median:.4} m, CD {cd:.4} m ({} map points)",
        map_xyz.len()
    );
    assert!(
        median < 0.05,
        "map is {median} m (median) from the simulator's surfaces"
    );
}

#[test]
fn a_randomised_drive_keeps_the_poses_and_goes_through_ingest_and_map() {
    let dir = tempdir();
    let simulate = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "simulate",
            s(&out),
            "--frames",
            "3",
            "--azimuth-steps",
            "360",
            "--seed",
            "4",
        ];
        args.extend_from_slice(extra);
        run_ok(&args);
        files(&out)
    };
    let plain = simulate("plain", &[]);
    let randomised = simulate("randomised", &["--randomize"]);
    assert_eq!(randomised, simulate("again", &["--randomize"]), "seeded");
    let file = |set: &[(String, Vec<u8>)], name: &str| {
        set.iter()
            .find(|f| f.0.ends_with(name))
            .unwrap_or_else(|| panic!("no {name}"))
            .1
            .clone()
    };
    assert_eq!(file(&plain, "poses.txt"), file(&randomised, "poses.txt"));
    assert_eq!(file(&plain, "times.txt"), file(&randomised, "times.txt"));
    assert_ne!(file(&plain, "000001.bin"), file(&randomised, "000001.bin"));
    let ingest = dir.path().join("r.mcap");
    let map = dir.path().join("r-map.mcap");
    run_ok(&[
        "ingest",
        "semantickitti",
        s(&dir.path().join("randomised")),
        "-o",
        s(&ingest),
    ]);
    run_ok(&["map", s(&ingest), s(&map)]);
    assert_eq!(decode_scans(&ingest).len(), 3);
}
