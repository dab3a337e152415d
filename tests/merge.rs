//! Sharded `complete` (`--scans A..B --new-channels-only`) and `merge`: the merged file is the
//! unsharded run's file, and every bad set of shards is refused with no output.

use std::path::{Path, PathBuf};

use crate::util::*;

/// `complete` flags shared by every run here: one step with the embedded refiner, so both
/// new channels (`/completion/points`, `/completion/coarse`) are sharded.
const FLAGS: [&str; 4] = ["--steps", "1", "--seed", "5"];

fn shard(map: &Path, out: &Path, range: &str, extra: &[&str]) {
    let mut args = vec![
        "complete",
        s(map),
        s(out),
        "--scans",
        range,
        "--new-channels-only",
    ];
    args.extend(FLAGS);
    args.extend(extra);
    run_ok(&args);
}

#[test]
fn merged_shards_are_the_unsharded_file_byte_for_byte() {
    let (dir, _, map) = ingested_and_mapped();
    let full = dir.path().join("full.mcap");
    let mut args = vec!["complete", s(&map), s(&full)];
    args.extend(FLAGS);
    run_ok(&args);

    let shards: Vec<PathBuf> = ["0..1", "1..3", "3.."]
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let p = dir.path().join(format!("shard-{k}.mcap"));
            shard(&map, &p, r, &[]);
            p
        })
        .collect();
    // A shard holds only its scans' new messages: nothing of the input.
    let first = messages(&shards[1]);
    assert_eq!(first.len(), 4, "2 scans × (points + coarse)");
    assert!(first.iter().all(|m| m.0.starts_with("/completion/")));
    let mut seqs: Vec<u32> = first.iter().map(|m| m.4).collect();
    seqs.dedup();
    assert_eq!(
        seqs,
        [1, 2],
        "sequence numbers are the scans' global indices"
    );
    let info = run_ok(&["info", "--json", s(&shards[1])]);
    assert!(info.contains("\"scan_range\": \"1..3\""), "{info}");
    assert!(info.contains("\"input_summary_sha256\""), "{info}");

    // Any order on the command line.
    let merged = dir.path().join("merged.mcap");
    run_ok(&[
        "merge",
        s(&map),
        s(&shards[2]),
        s(&shards[0]),
        s(&shards[1]),
        "-o",
        s(&merged),
    ]);
    assert_eq!(
        std::fs::read(&merged).unwrap(),
        std::fs::read(&full).unwrap(),
        "merge of 3 shards == unsharded complete, byte for byte"
    );

    // --scans without --new-channels-only: the whole input, the range completed, and those
    // messages equal the unsharded run's.
    let part = dir.path().join("part.mcap");
    let mut args = vec!["complete", s(&map), s(&part), "--scans", "1..3"];
    args.extend(FLAGS);
    run_ok(&args);
    let completions = |p: &Path| -> Vec<Message> {
        messages(p)
            .into_iter()
            .filter(|m| m.0.starts_with("/completion/"))
            .collect()
    };
    let full_ones: Vec<Message> = completions(&full)
        .into_iter()
        .filter(|m| (1..3).contains(&m.4))
        .collect();
    assert_eq!(completions(&part), full_ones);
    assert_eq!(
        messages(&part)
            .into_iter()
            .filter(|m| !m.0.starts_with("/completion/"))
            .collect::<Vec<_>>(),
        messages(&map),
        "every input message kept"
    );
    let info = run_ok(&["info", "--json", s(&part)]);
    assert!(info.contains("\"scan_range\": \"1..3\""), "{info}");

    // eval --scans evaluates only that share of the pairs.
    let all = run_ok(&["eval", s(&full), "--json"]);
    let some = run_ok(&["eval", s(&full), "--json", "--scans", "1..3"]);
    let frames = |j: &str| -> usize {
        let v: serde_json::Value = serde_json::from_str(j).unwrap();
        v["frames"].as_array().unwrap().len()
    };
    assert_eq!((frames(&all), frames(&some)), (4, 2), "{some}");
}

/// On an input of many chunks a shard reads only the chunks that hold its scans (it starts at
/// the chunk of its first scan, found through the summary's indexes); the merge is still the
/// unsharded file.
#[test]
fn shards_of_a_many_chunk_input_merge_into_the_unsharded_file() {
    let dir = tempdir();
    let input = dir.path().join("chunky.mcap");
    ingest_fixture(&input, &["--chunk-size", "1024"]);
    let info: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--json", s(&input)])).unwrap();
    assert!(
        info["chunks"].as_u64().unwrap() >= 4,
        "a chunk per scan at least: {info}"
    );
    let flags = ["--steps", "1", "--no-refine", "--seed", "2"];
    let full = dir.path().join("full.mcap");
    let mut args = vec!["complete", s(&input), s(&full)];
    args.extend(flags);
    run_ok(&args);
    let mut merge = vec!["merge".to_string(), s(&input).to_string()];
    for (k, range) in ["0..1", "1..2", "2..3", "3.."].iter().enumerate() {
        let shard = dir.path().join(format!("s{k}.mcap"));
        let mut args = vec![
            "complete",
            s(&input),
            s(&shard),
            "--scans",
            range,
            "--new-channels-only",
        ];
        args.extend(flags);
        run_ok(&args);
        merge.push(s(&shard).to_string());
    }
    let merged = dir.path().join("merged.mcap");
    merge.extend(["-o".to_string(), s(&merged).to_string()]);
    run_ok(&merge.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(
        std::fs::read(&merged).unwrap(),
        std::fs::read(&full).unwrap()
    );
}

#[test]
fn bad_shard_sets_are_refused_with_no_output() {
    let (dir, ingest, map) = ingested_and_mapped();
    let p = |name: &str| dir.path().join(name);
    shard(&map, &p("a.mcap"), "0..2", &[]);
    shard(&map, &p("b.mcap"), "2..4", &[]);
    shard(&map, &p("c.mcap"), "1..3", &[]);
    shard(&map, &p("unrefined.mcap"), "2..4", &["--no-refine"]);
    let full = p("full.mcap");
    let mut args = vec!["complete", s(&map), s(&full)];
    args.extend(FLAGS);
    run_ok(&args);
    // Another input: the same scans ingested without the map's channels.
    shard(&ingest, &p("of-ingest.mcap"), "0..2", &[]);
    // A corrupt shard: one byte flipped inside its first chunk.
    let mut bytes = std::fs::read(p("b.mcap")).unwrap();
    let at = bytes.len() / 3;
    bytes[at] ^= 0xff;
    std::fs::write(p("corrupt.mcap"), &bytes).unwrap();

    let out = p("out.mcap");
    let cases: [(&[&str], &str); 6] = [
        (&["a.mcap", "c.mcap", "b.mcap"], "overlap on scans 1..2"),
        (&["a.mcap"], "no shard covers scans 2..4"),
        (&["a.mcap", "of-ingest.mcap"], "was made from another input"),
        (&["a.mcap", "full.mcap"], "has no lidar-mcap.shard record"),
        (&["a.mcap", "corrupt.mcap"], "b.mcap"),
        (
            &["a.mcap", "unrefined.mcap"],
            "different settings (carved_points, coarse_topic, fill_distance, free_space_margin, includes_scan, occupancy, occupancy_clearance, occupancy_points, occupancy_prune_distance, occupancy_prune_threshold, occupancy_pruned_points, occupancy_sha256, occupancy_threshold, refiner",
        ),
    ];
    for (names, why) in cases {
        let mut args = vec!["merge".to_string(), s(&map).to_string()];
        args.extend(names.iter().map(|n| s(&p(n)).to_string()));
        args.extend(["-o".into(), s(&out).into()]);
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let err = run_err(&argv);
        let why = if names.contains(&"corrupt.mcap") {
            "corrupt.mcap: not a readable MCAP file"
        } else {
            why
        };
        assert!(err.contains(why), "{names:?}: {err}");
        assert!(err.contains("no output written"), "{names:?}: {err}");
        assert!(!out.exists(), "{names:?} left an output");
    }
    // A shard as the output is refused before anything is written, and is left as it was.
    let before = std::fs::read(p("b.mcap")).unwrap();
    let err = run_err(&[
        "merge",
        s(&map),
        s(&p("a.mcap")),
        s(&p("b.mcap")),
        "-o",
        s(&p("b.mcap")),
    ]);
    assert!(
        err.contains("is also an input") || err.contains("input"),
        "{err}"
    );
    assert_eq!(std::fs::read(p("b.mcap")).unwrap(), before);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // --allow-gaps merges what there is and records which scans were completed.
    run_ok(&[
        "merge",
        s(&map),
        s(&p("b.mcap")),
        "--allow-gaps",
        "-o",
        s(&out),
    ]);
    let info = run_ok(&["info", "--json", s(&out)]);
    assert!(info.contains("\"scan_range\": \"2..4\""), "{info}");
    assert!(info.contains("\"scans\": \"2\""), "{info}");
    // eval --scans selects by the ground truth's index: scans 2 and 3 here, though the file
    // has completions of 2..4 only; over 0..4, scans 0 and 1 have no prediction.
    let frames = |args: &[&str]| -> (usize, serde_json::Value) {
        let mut argv = vec!["eval", s(&out), "--json", "--emd-points", "64"];
        argv.extend(args);
        let v: serde_json::Value = serde_json::from_str(&run_ok(&argv)).unwrap();
        (
            v["frames"].as_array().unwrap().len(),
            v["summary"]["no_prediction"].clone(),
        )
    };
    assert_eq!(frames(&["--scans", "2..4"]), (2, serde_json::json!(0)));
    assert_eq!(frames(&["--scans", "0..4"]), (2, serde_json::json!(2)));
    assert_eq!(frames(&["--scans", "1..3"]), (1, serde_json::json!(1)));
    // A range holding no scan is refused rather than written as an empty shard.
    let err = run_err(&[
        "complete",
        s(&map),
        s(&p("none.mcap")),
        "--scans",
        "4..",
        "--new-channels-only",
    ]);
    assert!(err.contains("none of the 4 scans"), "{err}");
    // Shards with and without --record-timing are two runs.
    shard(&map, &p("timed.mcap"), "2..4", &["--record-timing"]);
    let err = run_err(&[
        "merge",
        s(&map),
        s(&p("a.mcap")),
        s(&p("timed.mcap")),
        "-o",
        s(&p("t.mcap")),
    ]);
    assert!(err.contains("--record-timing"), "{err}");
    // A shard of an accumulating run cannot exist: its map needs every scan.
    let err = run_err(&[
        "complete",
        s(&map),
        s(&p("acc.mcap")),
        "--scans",
        "0..2",
        "--new-channels-only",
        "--accumulate",
    ]);
    assert!(err.contains("cannot be used with"), "{err}");
}
