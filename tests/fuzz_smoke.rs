//! A fuzz smoke pass on stable: every target of `fuzz/` (the same bodies, `lidar_mcap::fuzzing`)
//! over seeds made from the fixtures and seeded random mutations of them, for a few seconds
//! each. libFuzzer's coverage-guided runs (`bash fuzz/run.sh`) go much deeper; this keeps CI
//! exercising the parsers without a nightly sanitizer build.

use std::path::Path;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::util::{fixtures, run_ok, s};

/// Time per target.
const BUDGET: Duration = Duration::from_secs(3);

/// One random edit of the kinds that break parsers: a flipped bit, a boundary byte, a lying
/// 8-byte length, a cut, a duplicated or deleted span.
fn mutate(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    if bytes.is_empty() {
        bytes.push(rng.random());
        return;
    }
    let at = rng.random_range(0..bytes.len());
    match rng.random_range(0..6) {
        0 => bytes[at] ^= 1 << rng.random_range(0..8),
        1 => bytes[at] = [0x00, 0xff, 0x7f, 0x80, 0x01][rng.random_range(0..5)],
        2 => {
            let value: u64 = [1 << 60, u64::MAX, 1 << 32, 0][rng.random_range(0..4)];
            for (k, b) in value.to_le_bytes().iter().enumerate() {
                if let Some(slot) = bytes.get_mut(at + k) {
                    *slot = *b;
                }
            }
        }
        3 => bytes.truncate(at),
        4 => {
            let end = (at + rng.random_range(1..64)).min(bytes.len());
            let span = bytes[at..end].to_vec();
            bytes.splice(at..at, span);
        }
        _ => {
            let end = (at + rng.random_range(1..64)).min(bytes.len());
            bytes.drain(at..end);
        }
    }
}

fn seeds_for(target: &str, dir: &Path, map: &Path) -> Vec<Vec<u8>> {
    let read = |p: &Path| std::fs::read(p).unwrap();
    let sk = fixtures().join("semantickitti-sim/sequences/00");
    let k360 = fixtures().join("kitti360-sim");
    match target {
        "mcap_stream" | "mcap_summary" => vec![read(map)],
        "point_cloud" | "frame_transform" => {
            let schema = if target == "point_cloud" {
                "foxglove.PointCloud"
            } else {
                "foxglove.FrameTransform"
            };
            crate::util::messages(map)
                .into_iter()
                .filter(|m| m.1 == schema)
                .take(2)
                .map(|m| m.5)
                .collect()
        }
        "point_cloud2" => {
            use lidar_mcap::cloud::Cloud;
            use lidar_mcap::mcap_io::Coloring;
            use lidar_mcap::mcap_io::ros2::encode_point_cloud2;
            let cloud = Cloud {
                points: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
                intensity: Some(vec![0.5, 0.25]),
                labels: Some(vec![40, 10]),
            };
            vec![encode_point_cloud2(&cloud, "velodyne", 7, Coloring::Auto).unwrap()]
        }
        "tf_message" => {
            use lidar_mcap::geometry::Pose;
            use lidar_mcap::mcap_io::ros2::tf::encode_tf_message;
            use lidar_mcap::mcap_io::transform::DecodedTransform;
            let edge = |parent: &str, child: &str, stamp| DecodedTransform {
                parent: parent.into(),
                child: child.into(),
                timestamp_nanos: stamp,
                parent_from_child: Pose::identity(),
            };
            vec![
                encode_tf_message(&[
                    edge("map", "base_link", 5),
                    edge("base_link", "velodyne", 5),
                ])
                .unwrap(),
            ]
        }
        "kitti_binary" => vec![
            read(&sk.join("velodyne/000000.bin")),
            read(&sk.join("labels/000000.label")),
        ],
        "kitti_text" => {
            let drive = "2013_05_28_drive_0000_sync";
            let files = [
                sk.join("calib.txt"),
                sk.join("poses.txt"),
                sk.join("times.txt"),
                k360.join(format!(
                    "data_3d_raw/{drive}/velodyne_points/timestamps.txt"
                )),
                k360.join(format!("data_poses/{drive}/poses.txt")),
                k360.join("calibration/calib_cam_to_velo.txt"),
                k360.join("calibration/calib_cam_to_pose.txt"),
            ];
            files
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let mut seed = vec![i as u8];
                    seed.extend(read(f).into_iter().take(4096));
                    seed
                })
                .collect()
        }
        "model_loader" => {
            let teacher = dir.join("tiny.safetensors");
            if !teacher.exists() {
                run_ok(&[
                    "train",
                    s(map),
                    "-o",
                    s(&teacher),
                    "--preset",
                    "tiny",
                    "--steps",
                    "1",
                ]);
            }
            let sidecar = read(&teacher.with_extension("json"));
            let mut seed = (sidecar.len() as u32).to_le_bytes().to_vec();
            seed.extend(sidecar);
            seed.extend(read(&teacher));
            vec![seed]
        }
        other => panic!("no seeds for {other}"),
    }
}

#[test]
fn every_fuzz_target_survives_its_seeds_and_their_mutations() {
    let (dir, _scans, map) = crate::util::ingested_and_mapped();
    let mut report = Vec::new();
    for (name, target) in lidar_mcap::fuzzing::TARGETS {
        let seeds = seeds_for(name, dir.path(), &map);
        assert!(!seeds.is_empty(), "{name}: no seeds");
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let start = Instant::now();
        let mut runs = 0usize;
        while runs < seeds.len() || start.elapsed() < BUDGET {
            let mut input = seeds[runs % seeds.len()].clone();
            if runs >= seeds.len() {
                for _ in 0..rng.random_range(1..8) {
                    mutate(&mut input, &mut rng);
                }
            }
            let outcome = std::panic::catch_unwind(|| target(&input));
            assert!(
                outcome.is_ok(),
                "{name} panicked on a {}-byte input starting {:02x?}",
                input.len(),
                &input[..input.len().min(32)]
            );
            runs += 1;
        }
        report.push(format!("{name} {runs}"));
    }
    eprintln!("fuzz smoke runs: {}", report.join(", "));
}
