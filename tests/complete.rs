//! `lidar-mcap complete` with the embedded default model: lossless pass-through, determinism,
//! clear errors on bad input.

use std::io::Write;
use std::path::Path;

use crate::util::*;

#[test]
fn completes_every_scan_keeps_every_record_and_is_deterministic() {
    let (dir, _, map) = ingested_and_mapped();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    for out in [&a, &b] {
        run_ok(&[
            "complete",
            s(&map),
            s(out),
            "--steps",
            "2",
            "--cfg",
            "1",
            "--seed",
            "3",
            "--no-refine",
        ]);
    }
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same seed, same bytes"
    );

    let input = messages(&map);
    let output = messages(&a);
    let copied: Vec<_> = output
        .iter()
        .filter(|m| m.0 != "/completion/points")
        .cloned()
        .collect();
    assert_eq!(
        copied, input,
        "every input message, byte-identical, with times and sequence numbers"
    );
    let scans: Vec<_> = input.iter().filter(|m| m.0 == "/velodyne/points").collect();
    let completions: Vec<_> = output
        .iter()
        .filter(|m| m.0 == "/completion/points")
        .collect();
    assert_eq!(completions.len(), scans.len());
    for (c, s) in completions.iter().zip(&scans) {
        assert_eq!(c.1, "foxglove.PointCloud");
        assert_eq!(c.2, s.2, "completion at the scan's log time");
        let cloud: foxglove::messages::PointCloud = prost::Message::decode(&c.5[..]).unwrap();
        let scan: foxglove::messages::PointCloud = prost::Message::decode(&s.5[..]).unwrap();
        assert_eq!(
            (cloud.frame_id.as_str(), cloud.timestamp),
            ("velodyne", scan.timestamp)
        );
        assert!(cloud.fields.iter().any(|f| f.name == "red"));
    }
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&a), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["steps"], "2");
    assert_eq!(meta["seed"], "3");
    assert_eq!(meta["timesteps"], "999,500");
    assert_eq!(meta["model_sha256"].as_str().unwrap().len(), 64);
    assert!(
        meta.get("refiner").is_none(),
        "--no-refine records no refiner"
    );
    assert!(
        !output.iter().any(|m| m.0 == "/completion/coarse"),
        "--no-refine writes no coarse channel"
    );
    assert!(
        json["metadata"]["lidar-mcap.map"].is_object(),
        "input metadata kept"
    );

    let c = dir.path().join("c.mcap");
    run_ok(&[
        "complete",
        s(&map),
        s(&c),
        "--steps",
        "2",
        "--cfg",
        "1",
        "--seed",
        "4",
        "--no-refine",
    ]);
    assert_ne!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&c).unwrap(),
        "another seed, another sample"
    );
}

/// `train-refiner` on a `complete --no-refine` output, then `complete --refiner`: the refined
/// scene on /completion/points (6 points per coarse point), the coarse one on /completion/coarse
/// byte-identical to the unrefined run's /completion/points, every input message unchanged, the
/// refiner's name and hash in the metadata, and the same bytes for the same seed.
#[test]
fn a_refiner_trained_on_complete_outputs_refines_into_points_and_keeps_the_coarse_channel() {
    let (dir, _, map) = ingested_and_mapped();
    let coarse = dir.path().join("coarse.mcap");
    let common = ["--steps", "1", "--cfg", "1", "--seed", "3"];
    let mut args = vec!["complete", s(&map), s(&coarse), "--no-refine"];
    args.extend(common);
    run_ok(&args);
    let refiner = dir.path().join("refiner.safetensors");
    run_ok(&[
        "train-refiner",
        s(&coarse),
        "--refiner-input",
        "diffusion",
        "--preset",
        "tiny",
        "--steps",
        "4",
        "--checkpoint-every",
        "2",
        "-o",
        s(&refiner),
    ]);
    let csv = std::fs::read_to_string(dir.path().join("refiner.loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(dir.path().join("refiner.loss.png").is_file());
    // Resume to 6 steps; a diffusion checkpoint is no refiner.
    run_ok(&[
        "train-refiner",
        s(&coarse),
        "--refiner-input",
        "diffusion",
        "--preset",
        "tiny",
        "--steps",
        "6",
        "--resume",
        s(&refiner),
        "-o",
        s(&refiner),
    ]);
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("refiner.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["training"]["step"], 6);
    assert_eq!(sidecar["config"]["upsampling"], 6);

    let refined = dir.path().join("refined.mcap");
    let again = dir.path().join("again.mcap");
    // LiDiff's input (the coarse completion alone) and output (the refined points alone, none
    // carved, no occupancy fill), so that each coarse point has its 6 children.
    for out in [&refined, &again] {
        let mut args = vec!["complete", s(&map), s(out), "--refiner", s(&refiner)];
        args.extend([
            "--refiner-input",
            "diffusion",
            "--no-scan-points",
            "--keep-free-space",
            "--no-occupancy",
        ]);
        args.extend(common);
        run_ok(&args);
    }
    assert_eq!(
        std::fs::read(&refined).unwrap(),
        std::fs::read(&again).unwrap()
    );
    let input = messages(&map);
    let unrefined = messages(&coarse);
    let output = messages(&refined);
    let copied: Vec<_> = output
        .iter()
        .filter(|m| !m.0.starts_with("/completion/"))
        .cloned()
        .collect();
    assert_eq!(copied, input, "every input message, byte-identical");
    // Everything but the topic: schema, log and publish time, sequence, bytes.
    let on = |msgs: &[Message], topic: &str| {
        msgs.iter()
            .filter(|m| m.0 == topic)
            .map(|m| (m.1.clone(), m.2, m.3, m.4, m.5.clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        on(&output, "/completion/coarse"),
        on(&unrefined, "/completion/points"),
        "the coarse channel is the unrefined completion"
    );
    let points = on(&output, "/completion/points");
    assert_eq!(points.len(), 4);
    for (p, c) in points.iter().zip(on(&unrefined, "/completion/points")) {
        let p: foxglove::messages::PointCloud = prost::Message::decode(&p.4[..]).unwrap();
        let c: foxglove::messages::PointCloud = prost::Message::decode(&c.4[..]).unwrap();
        assert_eq!(
            p.data.len() / p.point_stride as usize,
            6 * (c.data.len() / c.point_stride as usize)
        );
        assert_eq!(
            (p.timestamp, p.frame_id.as_str()),
            (c.timestamp, "velodyne")
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&refined), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["refiner"], "refiner");
    assert_eq!(meta["refiner_sha256"].as_str().unwrap().len(), 64);
    assert_eq!(meta["upsampling"], "6");

    let err = run_err(&["complete", s(&map), s(&again), "--refiner", s(&map)]);
    assert!(err.contains("refiner"), "{err}");
    let err = run_err(&[
        "train-refiner",
        s(&map),
        "--preset",
        "tiny",
        "--steps",
        "2",
        "-o",
        s(&refiner),
    ]);
    assert!(err.contains("/completion/points"), "{err}");
}

/// The shipped default is the distilled student (models/lite-student.*), sampled with its
/// sidecar's defaults when the user names neither steps, samples nor guidance (2 samples of 4
/// steps, w = 2 at t ≤ 375), then refined by the shipped refiner (models/lite-refiner-anchored.*)
/// and carved.
#[test]
fn the_embedded_default_is_the_distilled_student_with_its_sidecar_sampling() {
    let (dir, _, map) = ingested_and_mapped();
    let out = dir.path().join("default.mcap");
    run_ok(&["complete", s(&map), s(&out), "--limit", "1"]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["model"], "lite-student (embedded)");
    assert_eq!(meta["role"], "student");
    assert_eq!(meta["steps"], "4");
    assert_eq!(meta["timesteps"], "999,749,500,250");
    assert_eq!(meta["cfg_weight"], "2");
    // Guided only at t ≤ 375 (its sidecar's interval): 250 of the 4 steps.
    assert_eq!(meta["guidance_interval"], "0..=375");
    assert_eq!(meta["guided_steps"], "1");
    assert_eq!(meta["samples"], "2");
    assert_eq!(meta["scans"], "1");
    assert_eq!(meta["refiner"], "lite-refiner-anchored (embedded)");
    assert_eq!(meta["free_space_margin"], "0.5");
    assert_eq!(meta["refiner_preset"], "lite");
    let msgs = messages(&out);
    let count = |topic: &str| msgs.iter().filter(|m| m.0 == topic).count();
    assert_eq!(
        (count("/completion/points"), count("/completion/coarse")),
        (1, 1)
    );
}

#[test]
fn bad_inputs_fail_cleanly_without_output() {
    let dir = tempdir();
    let out_dir = dir.path().join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("x.mcap");

    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, b"\x89MCAP0\r\nthis is not an mcap").unwrap();
    let err = run_err(&["complete", s(&garbage), s(&out)]);
    assert!(err.contains("garbage.mcap"), "{err}");

    let (_fixture, _, map) = ingested_and_mapped();
    let bytes = std::fs::read(&map).unwrap();
    let truncated = dir.path().join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = run_err(&["complete", s(&truncated), s(&out)]);
    assert!(err.contains("truncated.mcap"), "{err}");

    let err = run_err(&["complete", s(&map), s(&out), "--topic", "/lidar_top"]);
    assert!(err.contains("no messages on /lidar_top"), "{err}");

    // A JSON channel where the scans should be: a wrong schema, named.
    let wrong = dir.path().join("wrong.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&wrong).unwrap(),
        ))
        .unwrap();
        let schema = w.add_schema("lidar.Json", "jsonschema", b"{}").unwrap();
        let ch = w
            .add_channel(schema, "/velodyne/points", "json", &Default::default())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&header, b"{}").unwrap();
        w.finish().unwrap();
        w.into_inner().flush().unwrap();
    }
    let err = run_err(&["complete", s(&wrong), s(&out)]);
    assert!(
        err.contains(
            "is neither a protobuf foxglove.PointCloud nor a CDR sensor_msgs/msg/PointCloud2"
        ),
        "{err}"
    );
    assert_only(&out_dir, &[]);
}

#[test]
fn accumulate_puts_every_completion_into_one_world_voxel_map() {
    use std::collections::{HashMap, HashSet};

    use lidar_mcap::mcap_io::decode_cloud;
    use lidar_mcap::mcap_io::transform::decode_transform;

    let (dir, _, map) = ingested_and_mapped();
    let out = dir.path().join("acc.mcap");
    let stderr = run(&[
        "complete",
        s(&map),
        s(&out),
        "--steps",
        "1",
        "--no-refine",
        "--accumulate",
        "--map-voxel-size",
        "0.2",
    ]);
    assert!(
        stderr.status.success(),
        "{}",
        String::from_utf8_lossy(&stderr.stderr)
    );
    let msgs = messages(&out);
    // Each completion (sensor frame) moved by its scan's /tf pose, one voxel per 0.2 m cell,
    // points within the map's 3.5 m ego range left out: computed here from the messages alone.
    let poses: HashMap<u64, lidar_mcap::geometry::Pose> = msgs
        .iter()
        .filter(|m| m.0 == "/tf")
        .map(|m| {
            let tf = decode_transform(&m.5, "tf").unwrap();
            (tf.timestamp_nanos, tf.parent_from_child)
        })
        .collect();
    let mut expected = HashSet::new();
    let completions: Vec<_> = msgs
        .iter()
        .filter(|m| m.0 == "/completion/points")
        .collect();
    assert_eq!(completions.len(), 4);
    for m in &completions {
        let c = decode_cloud(&m.5, "completion").unwrap();
        let pose = poses[&c.timestamp_nanos];
        for p in &c.cloud.points {
            if lidar_mcap::geometry::norm(*p) <= 3.5 {
                continue;
            }
            expected.insert(lidar_mcap::geometry::voxel_at_point(
                pose.transform_point(*p),
                0.2,
            ));
        }
    }
    let map_msgs: Vec<_> = msgs.iter().filter(|m| m.0 == "/completion/map").collect();
    assert_eq!(map_msgs.len(), 1, "one message below 2M points");
    let accumulated = decode_cloud(&map_msgs[0].5, "map").unwrap();
    assert_eq!(accumulated.frame_id, "world");
    let got: HashSet<_> = accumulated
        .cloud
        .points
        .iter()
        .map(|p| lidar_mcap::geometry::voxel_at_point(*p, 0.2))
        .collect();
    assert_eq!(got.len(), accumulated.cloud.len(), "one point per voxel");
    assert_eq!(got, expected);
}

#[test]
fn no_diffusion_refines_the_scan_writes_no_coarse_channel_and_refuses_the_diffusion_flags() {
    let (dir, _, map) = ingested_and_mapped();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    for out in [&a, &b] {
        run_ok(&["complete", s(&map), s(out), "--no-diffusion", "--seed", "4"]);
    }
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same seed, same bytes"
    );
    let output = messages(&a);
    assert!(
        !output.iter().any(|m| m.0 == "/completion/coarse"),
        "no diffusion, no coarse channel"
    );
    let scans = output.iter().filter(|m| m.0 == "/velodyne/points").count();
    let completions = output
        .iter()
        .filter(|m| m.0 == "/completion/points")
        .count();
    assert_eq!((completions, scans > 0), (scans, true));
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&a), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["coarse_source"], "scan");
    assert_eq!(meta["refiner_input"], "scan");
    for key in [
        "model",
        "model_sha256",
        "role",
        "steps",
        "timesteps",
        "cfg_weight",
    ] {
        assert!(meta.get(key).is_none(), "{key} is left out: {meta}");
    }
    assert!(meta["refiner_sha256"].is_string());

    let out_dir = dir.path().join("refused");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("x.mcap");
    for flags in [
        &["--no-refine"][..],
        &["--model", "models/lite-teacher.safetensors"],
        &["--steps", "2"],
        &["--cfg", "1"],
        &["--guidance-interval", "all"],
        &["--solver", "ode"],
        &["--fill-max-distance", "0.5"],
    ] {
        let mut args = vec!["complete", s(&map), s(&out), "--no-diffusion"];
        args.extend_from_slice(flags);
        let result = run(&args);
        assert_eq!(result.status.code(), Some(2), "{flags:?} is a usage error");
        let err = String::from_utf8_lossy(&result.stderr);
        assert!(err.contains("--no-diffusion"), "{flags:?}: {err}");
    }
    assert_only(&out_dir, &[]);
}

#[test]
fn the_default_gives_the_refiner_the_scan_and_the_diffusion_where_the_scan_has_nothing() {
    let (dir, _, map) = ingested_and_mapped();
    let out = dir.path().join("c.mcap");
    run_ok(&["complete", s(&map), s(&out), "--steps", "1"]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["coarse_source"], "diffusion");
    assert_eq!(meta["refiner_input"], "scan+diffusion");
    assert_eq!(meta["coarse_topic"], "/completion/coarse");
    let fill: f64 = meta["fill_distance"].as_str().unwrap().parse().unwrap();
    assert!(fill > 0.0);
    assert!(meta.get("fill_max_distance").is_none(), "{meta}");
    // --fill-max-distance fills only near the scan: fewer points refined, and recorded; a
    // limit at or below --fill-distance would fill nothing and is a usage error.
    let (all, near) = (dir.path().join("all.mcap"), dir.path().join("near.mcap"));
    complete_first_scan(&map, &all, &["--steps", "1"]);
    let meta = complete_first_scan(&map, &near, &["--steps", "1", "--fill-max-distance", "0.3"]);
    assert_eq!(meta["fill_max_distance"], "0.3");
    let size = |out: &Path| first_cloud(out, "/completion/points").data.len();
    assert!(
        size(&near) < size(&all),
        "{} vs {}",
        size(&near),
        size(&all)
    );
    let bad = dir.path().join("bad.mcap");
    let result = run(&["complete", s(&map), s(&bad), "--fill-max-distance", "0.1"]);
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("--fill-distance"));
    assert!(!bad.exists());
}

/// `complete MAP OUT --limit 1 FLAGS…`, then the output's completion record.
pub fn complete_first_scan(map: &Path, out: &Path, flags: &[&str]) -> serde_json::Value {
    let mut args = vec!["complete", s(map), s(out), "--limit", "1"];
    args.extend_from_slice(flags);
    run_ok(&args);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(out), "--json"])).unwrap();
    json["metadata"]["lidar-mcap.completion"].clone()
}

/// The first cloud on `topic` of an output.
pub fn first_cloud(out: &Path, topic: &str) -> foxglove::messages::PointCloud {
    let m = messages(out).into_iter().find(|m| m.0 == topic).unwrap();
    prost::Message::decode(&m.5[..]).unwrap()
}

/// `--guidance-interval` changes which steps run the unconditional forward, and is recorded;
/// `all` with the teacher's defaults is the sampler as it was (every step guided).
#[test]
fn the_guidance_interval_is_applied_and_recorded() {
    let (dir, _, map) = ingested_and_mapped();
    let mut runs = Vec::new();
    for (name, interval, guided) in [
        ("all", "all", "8"),
        ("low", "0..=250", "2"),
        ("none", "1000..=1000", "0"),
    ] {
        let out = dir.path().join(format!("{name}.mcap"));
        let meta = complete_first_scan(
            &map,
            &out,
            &["--steps", "8", "--guidance-interval", interval],
        );
        assert_eq!(meta["guidance_interval"], interval, "{meta}");
        assert_eq!(meta["guided_steps"], guided, "{meta}");
        runs.push(first_cloud(&out, "/completion/coarse").data);
    }
    assert_ne!(runs[0], runs[1], "guiding fewer steps changes the sample");
    // No guided step is the same as w = 1.
    let w1 = dir.path().join("w1.mcap");
    let meta = complete_first_scan(&map, &w1, &["--steps", "8", "--cfg", "1"]);
    assert_eq!(meta["guided_steps"], "0");
    assert_eq!(
        first_cloud(&w1, "/completion/coarse").data,
        runs[2],
        "an interval with no step in it samples at w = 1"
    );

    let bad = dir.path().join("bad.mcap");
    for interval in ["375..=0", "0..375", "x"] {
        let result = run(&[
            "complete",
            s(&map),
            s(&bad),
            "--guidance-interval",
            interval,
        ]);
        assert_eq!(result.status.code(), Some(2), "{interval} is a usage error");
    }
    assert!(!bad.exists());
}

/// Free-space carving removes refined points, counts them, and `--keep-free-space` keeps them:
/// the carved scene is the kept one minus exactly the recorded points.
#[test]
fn free_space_carving_removes_and_counts_refined_points() {
    let (dir, _, map) = ingested_and_mapped();
    let (carved, kept) = (dir.path().join("carved.mcap"), dir.path().join("kept.mcap"));
    // The occupancy stage's fill depends on the points kept: left out of both runs.
    let flags = ["--free-space-margin", "0.1", "--no-occupancy"];
    let meta = complete_first_scan(&map, &carved, &flags);
    let removed: usize = meta["carved_points"].as_str().unwrap().parse().unwrap();
    assert!(
        removed > 0,
        "the simulated scan's completion has points in free space: {meta}"
    );
    let meta = complete_first_scan(&map, &kept, &["--keep-free-space", "--no-occupancy"]);
    assert!(meta.get("free_space_margin").is_none() && meta.get("carved_points").is_none());
    let points = |out: &Path| {
        let cloud = first_cloud(out, "/completion/points");
        cloud.data.len() / cloud.point_stride as usize
    };
    assert_eq!(points(&kept) - points(&carved), removed);
    let result = run(&[
        "complete",
        s(&map),
        s(&kept),
        "--no-refine",
        "--keep-free-space",
    ]);
    assert_eq!(result.status.code(), Some(2), "carving needs the refiner");
}

/// `--samples N` pools N diffusion samples into the coarse scene; the first is the one sample
/// of `--samples 1`, and the others differ from it.
#[test]
fn samples_pool_independent_diffusion_samples_the_first_being_the_single_one() {
    let (dir, _, map) = ingested_and_mapped();
    let coarse_of = |samples: &str| {
        let out = dir.path().join(format!("s{samples}.mcap"));
        let meta = complete_first_scan(&map, &out, &["--steps", "1", "--samples", samples]);
        assert_eq!(meta["samples"], samples);
        first_cloud(&out, "/completion/coarse")
    };
    let (one, two) = (coarse_of("1"), coarse_of("2"));
    assert_eq!(two.data.len(), 2 * one.data.len());
    let (first, second) = two.data.split_at(one.data.len());
    assert_eq!(first, &one.data[..], "sample 0 is the single sample");
    assert_ne!(second, first, "sample 1 has its own noise");
    let result = run(&[
        "complete",
        s(&map),
        s(&dir.path().join("x.mcap")),
        "--samples",
        "0",
    ]);
    assert_eq!(result.status.code(), Some(2));
}
