//! `lidar-mcap complete` with the embedded default model: lossless pass-through, determinism,
//! clear errors on bad input.

use std::io::Write;

use crate::util::*;

/// Ingested + mapped simulated fixture (4 scans).
fn fixture_map(dir: &std::path::Path) -> std::path::PathBuf {
    let ingest = dir.join("sim.mcap");
    let map = dir.join("map.mcap");
    let root = fixtures().join("semantickitti-sim");
    run_ok(&[
        "ingest",
        "semantickitti",
        s(&root),
        "--sequence",
        "00",
        "-o",
        s(&ingest),
    ]);
    run_ok(&["map", s(&ingest), s(&map)]);
    map
}

#[test]
fn completes_every_scan_keeps_every_record_and_is_deterministic() {
    let dir = tempdir();
    let map = fixture_map(dir.path());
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
    ]);
    assert_ne!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&c).unwrap(),
        "another seed, another sample"
    );
}

/// The shipped default is the distilled student (models/lite-student.*), sampled with the
/// student's defaults when the user names neither steps nor guidance.
#[test]
fn the_embedded_default_is_the_distilled_student_at_8_steps_w_2() {
    let dir = tempdir();
    let map = fixture_map(dir.path());
    let out = dir.path().join("default.mcap");
    run_ok(&["complete", s(&map), s(&out), "--limit", "1"]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    let meta = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(meta["model"], "lite-student (embedded)");
    assert_eq!(meta["role"], "student");
    assert_eq!(meta["steps"], "8");
    assert_eq!(meta["timesteps"], "999,874,749,624,500,375,250,125");
    assert_eq!(meta["cfg_weight"], "2");
    assert_eq!(meta["scans"], "1");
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

    let map = fixture_map(dir.path());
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
        err.contains("is not a protobuf foxglove.PointCloud"),
        "{err}"
    );
    assert_only(&out_dir, &[]);
}
