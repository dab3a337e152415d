//! `lidar-mcap ingest` and `info` on the shared real scans and the KITTI-360 fixture.

use std::path::Path;

use foxglove::messages::{FrameTransform, PointCloud};
use nalgebra::Matrix4;
use prost::Message;

use crate::util::*;

/// Parses "KEY: 12 numbers" or "12 numbers" into a 4x4, independently of the library.
fn matrix(numbers: &str) -> Matrix4<f64> {
    let v: Vec<f64> = numbers
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(v.len(), 12);
    let mut m = Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            m[(r, c)] = v[r * 4 + c];
        }
    }
    m
}

fn ingest_real(dir: &Path, extra: &[&str]) -> std::process::Output {
    let out = dir.join("real.mcap");
    let root = real_root();
    let mut args = vec![
        "ingest",
        "semantickitti",
        s(&root),
        "--sequence",
        "00",
        "--frames",
        "0..6",
        "-o",
        s(&out),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn real_scans_point_counts_labels_and_poses() {
    let dir = tempdir();
    let out = ingest_real(dir.path(), &["--allow-missing-labels"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let msgs = messages(&dir.path().join("real.mcap"));
    let seq = real_root().join("sequences/00");

    let clouds: Vec<_> = msgs.iter().filter(|m| m.0 == "/velodyne/points").collect();
    let tfs: Vec<_> = msgs.iter().filter(|m| m.0 == "/tf").collect();
    assert_eq!(clouds.len(), 6);
    assert_eq!(tfs.len(), 6);

    let calib = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
    let tr = matrix(
        calib
            .lines()
            .find(|l| l.starts_with("Tr:"))
            .unwrap()
            .trim_start_matches("Tr:"),
    );
    let poses = std::fs::read_to_string(seq.join("poses.txt")).unwrap();
    let poses: Vec<&str> = poses.lines().collect();

    for (i, (cloud_msg, tf_msg)) in clouds.iter().zip(&tfs).enumerate() {
        assert_eq!(cloud_msg.1, "foxglove.PointCloud");
        let cloud = PointCloud::decode(&cloud_msg.5[..]).unwrap();
        let bin = std::fs::read(seq.join(format!("velodyne/{i:06}.bin"))).unwrap();
        let n = bin.len() / 16;
        assert_eq!(
            cloud.data.len() / cloud.point_stride as usize,
            n,
            "scan {i}"
        );
        if i == 0 {
            assert_eq!(n, 124_668);
        }
        assert_eq!(cloud.frame_id, "velodyne");
        let pose = cloud.pose.as_ref().unwrap();
        assert!(pose.position.is_some(), "explicit zero position");
        // x,y,z,intensity bytes equal the .bin's.
        let stride = cloud.point_stride as usize;
        for k in [0usize, n / 2, n - 1] {
            assert_eq!(
                &cloud.data[k * stride..k * stride + 16],
                &bin[k * 16..k * 16 + 16]
            );
        }
        let names: Vec<&str> = cloud.fields.iter().map(|f| f.name.as_str()).collect();
        if i == 0 {
            assert_eq!(
                names,
                [
                    "x",
                    "y",
                    "z",
                    "intensity",
                    "label",
                    "instance",
                    "red",
                    "green",
                    "blue"
                ]
            );
            let raw = std::fs::read(seq.join("labels/000000.label")).unwrap();
            let off = cloud
                .fields
                .iter()
                .find(|f| f.name == "label")
                .unwrap()
                .offset as usize;
            let ioff = cloud
                .fields
                .iter()
                .find(|f| f.name == "instance")
                .unwrap()
                .offset as usize;
            for k in 0..n {
                let v = u32::from_le_bytes(raw[4 * k..4 * k + 4].try_into().unwrap());
                let rec = &cloud.data[k * stride..];
                assert_eq!(
                    u16::from_le_bytes([rec[off], rec[off + 1]]) as u32,
                    v & 0xFFFF
                );
                assert_eq!(
                    u16::from_le_bytes([rec[ioff], rec[ioff + 1]]) as u32,
                    v >> 16
                );
            }
        } else {
            assert_eq!(names, ["x", "y", "z", "intensity", "red", "green", "blue"]);
        }

        let tf = FrameTransform::decode(&tf_msg.5[..]).unwrap();
        assert_eq!(
            (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
            ("world", "velodyne")
        );
        assert_eq!(tf.timestamp, cloud.timestamp);
        assert_eq!(tf_msg.2, cloud_msg.2, "same log time");
        let expected = tr.try_inverse().unwrap() * matrix(poses[i]) * tr;
        let t = tf.translation.unwrap();
        for (got, want) in [
            (t.x, expected[(0, 3)]),
            (t.y, expected[(1, 3)]),
            (t.z, expected[(2, 3)]),
        ] {
            assert!(
                (got - want).abs() < 1e-9,
                "scan {i}: translation {got} vs {want}"
            );
        }
        let q = tf.rotation.unwrap();
        let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w, q.x, q.y, q.z,
        ));
        let diff = rot.to_rotation_matrix().matrix() - expected.fixed_view::<3, 3>(0, 0);
        assert!(
            diff.norm() < 1e-4,
            "scan {i}: rotation differs by {}",
            diff.norm()
        );
    }
    // times.txt second line: 1.037359e-01 s after the documented epoch.
    assert_eq!(clouds[1].2, 1_317_600_000_000_000_000 + 103_735_900);
}

#[test]
fn missing_labels_are_named_without_the_flag() {
    let dir = tempdir();
    let out = ingest_real(dir.path(), &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for f in 1..6 {
        assert!(err.contains(&format!("{f:06}.label")), "{err}");
    }
    assert!(err.contains("--allow-missing-labels"), "{err}");
    assert_only(dir.path(), &[]);
}

#[test]
fn ingest_is_byte_identical_across_runs_and_info_reads_the_summary() {
    let dir = tempdir();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    let root = real_root();
    // The same bytes whatever the thread count (scans encoded in parallel, chunks compressed
    // by 1, 3 or 8 zstd workers); a chunk size that splits every scan across chunks gives
    // other bytes, the same messages.
    let runs = [
        (&a, "1", "4194304"),
        (&b, "3", "4194304"),
        (&b, "8", "4194304"),
        (&b, "2", "1048576"),
    ];
    let ingest = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "ingest",
            "semantickitti",
            s(&root),
            "--frames",
            "0..3",
            "--allow-missing-labels",
            "-o",
            s(out),
        ];
        args.extend(extra);
        run_ok(&args);
        std::fs::read(out).unwrap()
    };
    let outputs: Vec<Vec<u8>> = runs
        .iter()
        .map(|(out, threads, chunk)| ingest(out, &["--threads", threads, "--chunk-size", chunk]))
        .collect();
    assert_eq!(outputs[0], outputs[1], "1 vs 3 threads");
    assert_eq!(outputs[0], outputs[2], "1 vs 8 threads");
    assert_ne!(outputs[0], outputs[3], "another chunk size");
    assert_eq!(
        messages(&a),
        messages(&b),
        "the same messages in other chunks"
    );
    ingest(&b, &[]);
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "default threads"
    );

    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&a), "--json"])).unwrap();
    assert_eq!(json["messages"], 6);
    let channels = json["channels"].as_array().unwrap();
    let topics: Vec<(&str, &str, u64)> = channels
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap(),
                c["schema"].as_str().unwrap(),
                c["messages"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        topics,
        [
            ("/velodyne/points", "foxglove.PointCloud", 3),
            ("/tf", "foxglove.FrameTransform", 3)
        ]
    );
    let meta = &json["metadata"]["lidar-mcap.dataset"];
    assert_eq!(meta["dataset"], "semantickitti");
    assert_eq!(meta["sequence"], "00");
    assert_eq!(meta["frame_range"], "0..3");
    assert_eq!(meta["scan_count"], "3");
    assert!(
        meta["calibration.Tr"]
            .as_str()
            .unwrap()
            .starts_with("4.276802385584e-4")
    );
    assert!(
        meta["tool_version"]
            .as_str()
            .unwrap()
            .starts_with("lidar-mcap ")
    );
    let text = run_ok(&["info", s(&a)]);
    assert!(
        text.contains("/velodyne/points") && text.contains("lidar-mcap.dataset"),
        "{text}"
    );
}

#[test]
fn kitti360_fixture_poses_and_skipped_frames() {
    let dir = tempdir();
    let out = dir.path().join("k360.mcap");
    let root = fixtures().join("kitti360-mini");
    let res = run(&[
        "ingest",
        "kitti360",
        s(&root),
        "--sequence",
        "0000",
        "-o",
        s(&out),
    ]);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("skipped 2 frames without a pose: 0, 3"),
        "{err}"
    );

    let msgs = messages(&out);
    let clouds: Vec<_> = msgs.iter().filter(|m| m.0 == "/velodyne/points").collect();
    let tfs: Vec<_> = msgs.iter().filter(|m| m.0 == "/tf").collect();
    assert_eq!((clouds.len(), tfs.len()), (3, 3));

    let calib = root.join("calibration");
    let cam_to_velo =
        matrix(&std::fs::read_to_string(calib.join("calib_cam_to_velo.txt")).unwrap());
    let cam_to_pose_text = std::fs::read_to_string(calib.join("calib_cam_to_pose.txt")).unwrap();
    let cam_to_pose = matrix(
        cam_to_pose_text
            .lines()
            .next()
            .unwrap()
            .trim_start_matches("image_00:"),
    );
    let poses =
        std::fs::read_to_string(root.join("data_poses/2013_05_28_drive_0000_sync/poses.txt"))
            .unwrap();
    let stamps = [
        "2013-05-28 08:46:03.007565544",
        "2013-05-28 08:46:03.111286544",
        "2013-05-28 08:46:03.318728544",
    ];
    for ((line, tf_msg), stamp) in poses.lines().zip(&tfs).zip(stamps) {
        let (_, rest) = line.split_once(' ').unwrap();
        let expected = matrix(rest) * cam_to_pose * cam_to_velo.try_inverse().unwrap();
        let tf = FrameTransform::decode(&tf_msg.5[..]).unwrap();
        let t = tf.translation.unwrap();
        assert!((t.x - expected[(0, 3)]).abs() < 1e-9 && (t.y - expected[(1, 3)]).abs() < 1e-9);
        assert!((t.z - expected[(2, 3)]).abs() < 1e-9);
        let ns = lidar_mcap::dataset::kitti360::parse_timestamp(stamp).unwrap();
        assert_eq!(tf_msg.2, ns);
    }
    let _ = stamps;
}

/// Writes a broken copy of the real sequence (frames 0-2) and checks ingest fails cleanly.
fn broken_real(break_it: impl FnOnce(&Path)) -> (tempfile::TempDir, String) {
    let dir = tempdir();
    let seq = dir.path().join("kitti/sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    std::fs::create_dir_all(seq.join("labels")).unwrap();
    let src = real_root().join("sequences/00");
    for f in 0..3 {
        std::fs::copy(
            src.join(format!("velodyne/{f:06}.bin")),
            seq.join(format!("velodyne/{f:06}.bin")),
        )
        .unwrap();
    }
    for f in ["calib.txt", "poses.txt", "times.txt"] {
        std::fs::copy(src.join(f), seq.join(f)).unwrap();
    }
    break_it(&seq);
    let out_dir = dir.path().join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("x.mcap");
    let root = dir.path().join("kitti");
    let err = run_err(&[
        "ingest",
        "semantickitti",
        s(&root),
        "--sequence",
        "00",
        "-o",
        s(&out),
    ]);
    assert_only(&out_dir, &[]);
    (dir, err)
}

#[test]
fn malformed_inputs_fail_with_file_and_problem() {
    let (_d, err) = broken_real(|seq| {
        let p = seq.join("velodyne/000001.bin");
        let mut b = std::fs::read(&p).unwrap();
        b.extend_from_slice(&[0, 0, 0]);
        std::fs::write(&p, b).unwrap();
    });
    assert!(
        err.contains("000001.bin: 1993683 bytes is not a multiple of 16"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| {
        let n = std::fs::metadata(seq.join("velodyne/000000.bin"))
            .unwrap()
            .len() as usize
            / 16;
        let labels = vec![0u8; 4 * (n - 1)];
        for f in 0..3 {
            std::fs::write(seq.join(format!("labels/{f:06}.label")), &labels).unwrap();
        }
    });
    assert!(
        err.contains("000000.label: 124667 labels, but the scan has 124668 points"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| {
        let p = seq.join("velodyne/000002.bin");
        let mut b = std::fs::read(&p).unwrap();
        b[16 * 7 + 4..16 * 7 + 8].copy_from_slice(&f32::INFINITY.to_le_bytes());
        std::fs::write(&p, b).unwrap();
    });
    assert!(
        err.contains("000002.bin: point 7 has a non-finite value"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| {
        std::fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap()
    });
    assert!(
        err.contains("poses.txt: 1 lines, but scan 000002.bin needs line 3"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| std::fs::write(seq.join("times.txt"), "0.0\n0.1\n").unwrap());
    assert!(
        err.contains("times.txt: 2 lines, but scan 000002.bin needs line 3"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| {
        let c = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
        std::fs::write(
            seq.join("calib.txt"),
            c.replace("Tr: 4.276802385584e-04", "Tr: nope"),
        )
        .unwrap();
    });
    assert!(
        err.contains("calib.txt:5: \"nope\" is not a finite number"),
        "{err}"
    );

    let (_d, err) = broken_real(|seq| std::fs::remove_dir_all(seq.join("velodyne")).unwrap());
    assert!(err.contains("missing velodyne folder"), "{err}");

    let dir = tempdir();
    let err = run_err(&[
        "ingest",
        "semantickitti",
        s(dir.path()),
        "--sequence",
        "07",
        "-o",
        s(&dir.path().join("x.mcap")),
    ]);
    assert!(err.contains("no such sequence folder"), "{err}");
    assert_only(dir.path(), &[]);
}

#[test]
fn an_empty_scan_is_skipped_with_a_warning_and_listed() {
    let dir = tempdir();
    let root = dir.path().join("sk");
    copy_tree(&fixtures().join("semantickitti-sim"), &root);
    let empty = root.join("sequences/00/velodyne/000001.bin");
    std::fs::File::create(&empty).unwrap();
    let out = dir.path().join("sk.mcap");
    let result = run(&[
        "ingest",
        "semantickitti",
        s(&root),
        "--sequence",
        "00",
        "-o",
        s(&out),
    ]);
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(
        err.contains("warning:") && err.contains("000001.bin is empty"),
        "{err}"
    );
    let scans = messages(&out)
        .iter()
        .filter(|m| m.0 == "/velodyne/points")
        .count();
    assert_eq!(scans, 3, "the 4 fixture scans less the empty one");
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    assert_eq!(
        json["metadata"]["lidar-mcap.dataset"]["skipped_frames"],
        "1"
    );
}
