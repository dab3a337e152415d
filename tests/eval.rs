//! `lidar-mcap eval` and `metrics` through the binary.

use crate::map::real_map;
use crate::util::*;

#[test]
fn eval_raw_scan_baseline_json_csv_plot_and_channel() {
    let (dir, _ingest, map) = real_map();
    let plot = dir.path().join("cd.png");
    let csv = dir.path().join("cd.csv");
    let written = dir.path().join("eval.mcap");
    let out = run_ok(&[
        "eval",
        s(&map),
        "--prediction",
        "/velodyne/points",
        "--json",
        "--plot",
        s(&plot),
        "--csv",
        s(&csv),
        "--write",
        s(&written),
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let summary = &v["summary"];
    for key in [
        "cd",
        "jsd_bev",
        "jsd_3d",
        "emd",
        "iou_0.5",
        "iou_0.2",
        "iou_0.1",
        "precision",
        "recall",
        "fscore",
        "frames",
    ] {
        assert!(summary[key].is_number(), "summary.{key} missing: {summary}");
    }
    assert_eq!(summary["frames"], 6);
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6);
    assert_eq!(frames[0]["timestamp_ns"], 1_317_600_000_000_000_000u64);
    let cd = summary["cd"].as_f64().unwrap();
    assert!(cd > 0.05 && cd < 1.0, "raw-scan baseline CD {cd}");
    let mean: f64 = frames
        .iter()
        .map(|f| f["cd"].as_f64().unwrap())
        .sum::<f64>()
        / 6.0;
    assert!(
        (mean - cd).abs() < 1e-12,
        "summary CD is the mean over scans"
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 7);

    // The PNG decodes and is not blank.
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&plot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let px = &buf[..info.buffer_size()];
    let mut colours = std::collections::HashSet::new();
    for c in px.chunks(info.color_type.samples()) {
        colours.insert(c.to_vec());
    }
    assert!(
        info.width >= 800 && colours.len() > 20,
        "{}x{} with {} colours",
        info.width,
        info.height,
        colours.len()
    );

    // /eval/metrics: one JSON message per scan, at the scan's time.
    let msgs = messages(&written);
    let evals: Vec<_> = msgs.iter().filter(|m| m.0 == "/eval/metrics").collect();
    assert_eq!(evals.len(), 6);
    let first: serde_json::Value = serde_json::from_slice(&evals[0].5).unwrap();
    assert_eq!(first["cd"], frames[0]["cd"]);
    assert_eq!(evals[0].2, 1_317_600_000_000_000_000);
}

#[test]
fn eval_reports_missing_topics_and_metrics_rejects_bad_clouds() {
    let (dir, ingest, _map) = real_map();
    // An ingest has no ground truth: a clear error, not a zero.
    let err = run_err(&["eval", s(&ingest), "--prediction", "/velodyne/points"]);
    assert!(err.contains("no messages on /ground_truth/points"), "{err}");

    let a = dir.path().join("a.bin");
    let empty = dir.path().join("empty.bin");
    let nan = dir.path().join("nan.bin");
    let mut bytes = Vec::new();
    for i in 0..10 {
        for v in [i as f32, 1.0, 0.5, 0.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(&a, &bytes).unwrap();
    std::fs::write(&empty, b"").unwrap();
    bytes[16 * 3..16 * 3 + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&nan, &bytes).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&run_ok(&["metrics", s(&a), s(&a), "--json"])).unwrap();
    assert_eq!(v["cd"], 0.0);
    assert_eq!(v["iou_0.1"], 1.0);
    let err = run_err(&["metrics", s(&empty), s(&a), "--json"]);
    assert!(err.contains("empty"), "{err}");
    let err = run_err(&["metrics", s(&a), s(&nan), "--json"]);
    assert!(err.contains("point 3"), "{err}");
}

#[test]
fn several_predictions_each_give_the_numbers_of_a_single_run_and_the_unseen_metrics() {
    let (dir, _, map) = crate::util::ingested_and_mapped();
    let completed = dir.path().join("c.mcap");
    run_ok(&["complete", s(&map), s(&completed), "--steps", "1"]);
    let topics = [
        "/completion/points",
        "/velodyne/points",
        "/completion/coarse",
    ];
    let mut args = vec!["eval", s(&completed), "--json"];
    for t in topics {
        args.extend(["--prediction", t]);
    }
    let both: serde_json::Value = serde_json::from_str(&run_ok(&args)).unwrap();
    for t in topics {
        let single: serde_json::Value = serde_json::from_str(&run_ok(&[
            "eval",
            s(&completed),
            "--prediction",
            t,
            "--json",
        ]))
        .unwrap();
        assert_eq!(both["summaries"][t], single["summary"], "{t}");
        assert_eq!(both["frames_by_prediction"][t], single["frames"], "{t}");
    }
    assert_eq!(
        both["summary"], both["summaries"][topics[0]],
        "summary is the first's"
    );
    let raw = &both["summaries"]["/velodyne/points"];
    assert_eq!(
        raw["unseen_recall_0.2"], 0.0,
        "the scan never reaches what it did not see"
    );
    assert!(
        raw["unseen_precision_0.2"].is_null(),
        "the scan has no point off itself"
    );
    let share = raw["unseen_share"].as_f64().unwrap();
    assert!(share > 0.0 && share < 1.0, "{share}");
    let completion = &both["summaries"]["/completion/points"];
    assert!(completion["unseen_recall_0.5"].as_f64().unwrap() > 0.0);
    // One table, a row per prediction.
    let mut table_args = vec!["eval", s(&completed)];
    for t in topics {
        table_args.extend(["--prediction", t]);
    }
    let table = run_ok(&table_args);
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| /")).collect();
    assert_eq!(rows.len(), 3, "{table}");
    assert!(table.contains("unseen_recall_0.2"), "{table}");
    // --max-scans takes the first scans that every prediction has.
    let mut first = args.clone();
    first.extend(["--max-scans", "1"]);
    let one: serde_json::Value = serde_json::from_str(&run_ok(&first)).unwrap();
    for t in topics {
        assert_eq!(one["summaries"][t]["frames"], 1, "{t}");
        assert_eq!(
            one["frames_by_prediction"][t][0], both["frames_by_prediction"][t][0],
            "{t}"
        );
    }
    // Naming a scan topic the file does not have is an error.
    let err = run_err(&["eval", s(&completed), "--scan-topic", "/lidar_top"]);
    assert!(err.contains("--scan-topic /lidar_top"), "{err}");
}

#[test]
fn known_space_scores_what_the_ground_truths_scans_saw_and_needs_their_map_record() {
    let (dir, ingest, map) = real_map();
    let loo = dir.path().join("loo.mcap");
    run_ok(&["map", s(&ingest), s(&loo), "--leave-one-out"]);
    let eval = |file: &std::path::Path, extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "eval",
            s(file),
            "--prediction",
            "/velodyne/points",
            "--json",
        ];
        args.extend(extra);
        serde_json::from_str(&run_ok(&args)).unwrap()
    };
    // With `map`'s ground truth the scan's own beams count, and every return lies where its
    // beam stopped: all of the raw scan is known, and the known metrics are the plain ones.
    let own = eval(&map, &["--known-space"]);
    let summary = &own["summary"];
    assert_eq!(summary["known_share"], 1.0, "{summary}");
    assert_eq!(summary["known_cd"], summary["cd"]);
    assert_eq!(summary["known_precision"], summary["precision"]);
    assert_eq!(summary["known_fscore"], summary["fscore"]);
    // Leave-one-out: only the other five scans' beams, which miss part of this one's returns.
    let others = eval(&loo, &["--known-space"]);
    let frames = others["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6);
    for f in frames {
        let share = f["known_share"].as_f64().unwrap();
        assert!(share > 0.5 && share < 1.0, "{f}");
        assert!(f["known_precision"].as_f64().unwrap() >= f["precision"].as_f64().unwrap());
    }
    // --csv and --write carry the keys, and every key of /eval/metrics is in its schema.
    let (csv, written) = (dir.path().join("k.csv"), dir.path().join("k.mcap"));
    eval(
        &loo,
        &["--known-space", "--csv", s(&csv), "--write", s(&written)],
    );
    let header = std::fs::read_to_string(&csv).unwrap();
    let header = header.lines().next().unwrap();
    assert!(
        header.ends_with("known_share,known_cd,known_precision,known_fscore"),
        "{header}"
    );
    let schema: serde_json::Value =
        serde_json::from_str(lidar_mcap::stages::eval::METRICS_JSON_SCHEMA).unwrap();
    let eval_messages: Vec<_> = messages(&written)
        .into_iter()
        .filter(|m| m.0 == "/eval/metrics")
        .collect();
    assert_eq!(eval_messages.len(), 6);
    for m in &eval_messages {
        let frame: serde_json::Value = serde_json::from_slice(&m.5).unwrap();
        assert!(frame["known_cd"].is_number(), "{frame}");
        for key in frame.as_object().unwrap().keys() {
            assert!(
                schema["properties"].get(key).is_some(),
                "{key} is not in the schema"
            );
        }
    }
    // A wider margin counts more as reached.
    let wide = eval(&loo, &["--known-space", "--known-margin", "2"]);
    assert!(wide["summary"]["known_share"].as_f64() > others["summary"]["known_share"].as_f64());
    // Off by default; the margin alone is a usage error; a file without the map's record is
    // refused, naming why.
    assert!(eval(&loo, &[])["summary"].get("known_share").is_none());
    let usage = run(&["eval", s(&loo), "--known-margin", "1"]);
    assert_eq!(usage.status.code(), Some(2));
    let err = run_err(&["eval", s(&ingest), "--known-space"]);
    assert!(err.contains("no lidar-mcap.map record"), "{err}");
    // Another topic stamped like the scans (the completion) pairs with the same poses; the
    // record's counts of scans and points tell it from the map's scans.
    let completed = dir.path().join("c.mcap");
    run_ok(&["complete", s(&loo), s(&completed), "--no-diffusion"]);
    let err = run_err(&[
        "eval",
        s(&completed),
        "--known-space",
        "--scan-topic",
        "/completion/points",
    ]);
    assert!(err.contains("its map was built from 6 scans of"), "{err}");
    let completed = eval(&completed, &["--known-space"]);
    assert_eq!(completed["summary"]["frames"], 6);
}
