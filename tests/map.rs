//! `lidar-mcap map` on the shared real scans (and, in `simulate.rs`, on simulated sequences with
//! moving objects).

use foxglove::messages::PointCloud;
use prost::Message;

use crate::util::*;

/// Ingest + map the real frames 0-5; returns (dir, ingest path, map path).
pub fn real_map() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempdir();
    let ingest = dir.path().join("real.mcap");
    let map = dir.path().join("map.mcap");
    let root = real_root();
    run_ok(&[
        "ingest",
        "semantickitti",
        s(&root),
        "--frames",
        "0..6",
        "--allow-missing-labels",
        "-o",
        s(&ingest),
    ]);
    run_ok(&["map", s(&ingest), s(&map)]);
    (dir, ingest, map)
}

pub fn xyz(cloud: &PointCloud) -> Vec<[f32; 3]> {
    let stride = cloud.point_stride as usize;
    cloud
        .data
        .chunks_exact(stride)
        .map(|r| {
            let f = |o: usize| f32::from_le_bytes(r[o..o + 4].try_into().unwrap());
            [f(0), f(4), f(8)]
        })
        .collect()
}

#[test]
fn real_map_copies_inputs_and_densifies_frame_zero() {
    let (_dir, ingest, map) = real_map();
    let input = messages(&ingest);
    let output = messages(&map);
    // Every input message is in the output, byte-identical, with its times and sequence number.
    let copied: Vec<_> = output
        .iter()
        .filter(|m| m.0 == "/velodyne/points" || m.0 == "/tf")
        .cloned()
        .collect();
    assert_eq!(copied, input);
    let gt: Vec<_> = output
        .iter()
        .filter(|m| m.0 == "/ground_truth/points")
        .collect();
    let maps: Vec<_> = output.iter().filter(|m| m.0 == "/map/points").collect();
    assert_eq!((gt.len(), maps.len()), (6, 1));

    let scan0 = PointCloud::decode(&input[0].5[..]).unwrap();
    let gt0 = PointCloud::decode(&gt[0].5[..]).unwrap();
    assert_eq!(gt0.frame_id, "velodyne");
    assert_eq!(gt0.timestamp, scan0.timestamp);
    let within = |pts: &[[f32; 3]]| {
        pts.iter()
            .filter(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() < 50.0)
            .count()
    };
    let (n_scan, n_gt) = (within(&xyz(&scan0)), within(&xyz(&gt0)));
    assert!(
        n_gt > n_scan,
        "ground truth of frame 0 has {n_gt} points within 50 m, the scan {n_scan}"
    );

    let map_cloud = PointCloud::decode(&maps[0].5[..]).unwrap();
    assert_eq!(map_cloud.frame_id, "world");
    let pts = xyz(&map_cloud);
    // LiDiff's first-point voxelisation of these 6 scans (refbench map_ref.py --voxel-mode first).
    assert_eq!(pts.len(), 188_064);
    let mut keys: Vec<[i64; 3]> = pts
        .iter()
        .map(|p| p.map(|v| (v / 0.1).floor() as i64))
        .collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), pts.len(), "one point per voxel");

    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&map), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.map"];
    assert_eq!(meta["map_points"], "188064");
    assert_eq!(meta["voxel_size"], "0.1");
    assert_eq!(meta["label_filter"], "1 < label < 252");
    assert_eq!(
        json["metadata"]["lidar-mcap.dataset"]["scan_count"], "6",
        "input metadata copied"
    );
}

#[test]
fn map_rejects_inputs_without_scans_and_leaves_nothing() {
    let dir = tempdir();
    let bogus = dir.path().join("bogus.mcap");
    std::fs::write(&bogus, b"not an mcap at all").unwrap();
    let err = run_err(&["map", s(&bogus), s(&dir.path().join("out.mcap"))]);
    assert!(err.contains("bogus.mcap"), "{err}");
    let (_d, ingest, _map) = real_map();
    let err = run_err(&[
        "map",
        s(&ingest),
        s(&dir.path().join("out.mcap")),
        "--topic",
        "/lidar_top",
    ]);
    assert!(err.contains("no messages on /lidar_top"), "{err}");
    // Truncated input: the CRC/structure check fails before anything is renamed into place.
    let bytes = std::fs::read(&ingest).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = run_err(&["map", s(&cut), s(&dir.path().join("out.mcap"))]);
    assert!(err.contains("cut.mcap"), "{err}");
    assert_only(dir.path(), &["bogus.mcap", "cut.mcap"]);
}

#[test]
fn leave_one_out_ground_truth_leaves_the_scan_out_and_keeps_the_map() {
    let (dir, ingest, plain) = real_map();
    let loo = dir.path().join("loo.mcap");
    run_ok(&["map", s(&ingest), s(&loo), "--leave-one-out"]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&loo), "--json"])).unwrap();
    assert_eq!(json["metadata"]["lidar-mcap.map"]["leave_one_out"], "true");
    let clouds = |path: &std::path::Path, topic: &str| -> Vec<Vec<u8>> {
        messages(path)
            .into_iter()
            .filter(|m| m.0 == topic)
            .map(|m| m.5)
            .collect()
    };
    assert_eq!(
        clouds(&loo, "/map/points"),
        clouds(&plain, "/map/points"),
        "/map/points is the plain map"
    );
    // Against the other scans' map the raw scan's precision is no longer ~1 by construction.
    let precision = |path: &std::path::Path| -> f64 {
        let v: serde_json::Value = serde_json::from_str(&run_ok(&[
            "eval",
            s(path),
            "--prediction",
            "/velodyne/points",
            "--json",
        ]))
        .unwrap();
        v["summary"]["precision"].as_f64().unwrap()
    };
    let (p_plain, p_loo) = (precision(&plain), precision(&loo));
    assert!(p_loo < p_plain - 0.02, "{p_loo} vs {p_plain}");
}

#[test]
fn min_scans_on_labelled_scans_warns_that_labels_decide_and_the_record_says_so() {
    let (dir, ingest, _) = real_map();
    let out = dir.path().join("min3.mcap");
    let result = run(&["map", s(&ingest), s(&out), "--min-scans", "3"]);
    assert!(result.status.success());
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(
        err.contains("warning:") && err.contains("--min-scans 3 is unused"),
        "{err}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    assert_eq!(json["metadata"]["lidar-mcap.map"]["voxel_filter"], "labels");
    // Without --min-scans there is nothing to warn about.
    let quiet = run(&["map", s(&ingest), s(&dir.path().join("plain.mcap"))]);
    assert!(!String::from_utf8_lossy(&quiet.stderr).contains("warning:"));
}
