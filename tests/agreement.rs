//! Agreement of the diffusion samples through the binary: `complete --agreement N` and
//! `--agreement-voxel`.

use crate::complete::{complete_first_scan, first_cloud};
use crate::util::*;

/// Agreement keeps less of the fill than the samples drew, less again when more samples must
/// agree, is recorded, is deterministic, and refuses what it cannot mean.
#[test]
fn agreement_keeps_the_fill_the_samples_share_and_refuses_what_cannot_be_meant() {
    let (dir, _, map) = ingested_and_mapped();
    let path = |name: &str| dir.path().join(name);
    let one_step = ["--steps", "1", "--samples", "3"];
    let with = |extra: &[&'static str]| [&one_step[..], extra].concat();
    let plain = complete_first_scan(&map, &path("plain.mcap"), &one_step);
    for key in ["agreement", "agreement_voxel"] {
        assert!(
            plain.get(key).is_none(),
            "{key} is left out without --agreement: {plain}"
        );
    }
    let once = complete_first_scan(&map, &path("once.mcap"), &with(&["--agreement", "1"]));
    assert_eq!(once["agreement"], "1");
    assert_eq!(once["agreement_voxel"], "0.1");
    complete_first_scan(&map, &path("two.mcap"), &with(&["--agreement", "2"]));
    let wide = complete_first_scan(
        &map,
        &path("wide.mcap"),
        &with(&["--agreement", "2", "--agreement-voxel", "0.3"]),
    );
    assert_eq!(wide["agreement_voxel"], "0.3");
    complete_first_scan(&map, &path("three.mcap"), &with(&["--agreement", "3"]));

    let points = |name: &str| first_cloud(&path(name), "/completion/points").data.len();
    // Every fill voxel once is less than every fill point; two or three samples agreeing keep
    // fewer voxels.
    assert!(points("once.mcap") < points("plain.mcap"));
    assert!(points("two.mcap") < points("once.mcap"));
    assert!(points("three.mcap") < points("two.mcap"));
    assert_ne!(points("wide.mcap"), points("two.mcap"));
    // The coarse channel is the samples as drawn, whatever the refiner was given.
    assert_eq!(
        first_cloud(&path("two.mcap"), "/completion/coarse").data,
        first_cloud(&path("plain.mcap"), "/completion/coarse").data
    );
    complete_first_scan(&map, &path("two-again.mcap"), &with(&["--agreement", "2"]));
    assert_eq!(
        std::fs::read(path("two.mcap")).unwrap(),
        std::fs::read(path("two-again.mcap")).unwrap(),
        "the same seed gives the same bytes"
    );

    let refused = path("refused");
    std::fs::create_dir_all(&refused).unwrap();
    let out = refused.join("x.mcap");
    for (flags, says) in [
        (&["--agreement", "3", "--samples", "2"][..], "--samples 2"),
        (&["--agreement", "1", "--no-diffusion"], "--no-diffusion"),
        (&["--agreement", "1", "--no-refine"], "--no-refine"),
        (
            &["--agreement", "1", "--refiner-input", "diffusion"],
            "--refiner-input",
        ),
        (&["--agreement-voxel", "0.2"], "--agreement"),
        (&["--agreement", "0"], "--agreement"),
        (
            &["--agreement", "2", "--agreement-voxel", "1.5"],
            "--agreement-voxel",
        ),
        (
            &["--agreement", "2", "--agreement-voxel", "0.005"],
            "--agreement-voxel",
        ),
    ] {
        let mut args = vec!["complete", s(&map), s(&out)];
        args.extend_from_slice(flags);
        let result = run(&args);
        assert_eq!(result.status.code(), Some(2), "{flags:?} is a usage error");
        let err = String::from_utf8_lossy(&result.stderr);
        assert!(err.contains(says), "{flags:?}: {err}");
    }
    // The embedded student pools 2 samples by default: 3 cannot agree, and nothing is written.
    let result = run(&["complete", s(&map), s(&out), "--agreement", "3"]);
    assert_eq!(result.status.code(), Some(1));
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("agreement of 3 samples needs 1 to 2"), "{err}");
    assert_only(&refused, &[]);
}

/// `train-refiner --agreement N` trains on the fill `complete --agreement N` would give the
/// refiner: the samples are split as the completion record says, the weights differ from a run
/// on the pooled fill, the same seed gives the same bytes, the sidecar records the input (which
/// `complete` compares with its own, and `--resume` must match), and what cannot be meant is
/// refused.
#[test]
fn a_refiner_trains_on_the_agreed_fill() {
    let (dir, _, map) = ingested_and_mapped();
    let path = |name: &str| dir.path().join(name);
    let coarse = path("coarse.mcap");
    run_ok(&[
        "complete",
        s(&map),
        s(&coarse),
        "--limit",
        "2",
        "--steps",
        "1",
        "--samples",
        "3",
        "--no-refine",
        "--seed",
        "1",
    ]);
    // One tiny train-refiner run of one step on `input`, writing `out`.
    let train_refiner = |input: &std::path::Path, out: &std::path::Path, flags: &[&str]| {
        let mut args = vec![
            "train-refiner",
            s(input),
            "--preset",
            "tiny",
            "--steps",
            "1",
        ];
        args.extend_from_slice(flags);
        args.extend(["-o", s(out)]);
        run(&args)
    };
    let train = |out: &str, flags: &[&str]| {
        let out = path(out);
        let result = train_refiner(&coarse, &out, flags);
        let err = String::from_utf8_lossy(&result.stderr);
        assert!(result.status.success(), "{flags:?}: {err}");
        std::fs::read(out).unwrap()
    };
    let pooled = train("pooled.safetensors", &[]);
    let agreed = train("agreed.safetensors", &["--agreement", "2"]);
    let again = train("again.safetensors", &["--agreement", "2"]);
    assert_ne!(
        pooled, agreed,
        "--agreement changes what the refiner is given"
    );
    assert_eq!(agreed, again, "the same seed gives the same bytes");

    // The sidecar records the input; `complete` notes a run that gives the refiner another,
    // and a resumed run must compose the same.
    let trained_on = |name: &str| {
        let json = std::fs::read_to_string(path(name)).unwrap();
        serde_json::from_str::<serde_json::Value>(&json).unwrap()["trained_on"].clone()
    };
    assert_eq!(trained_on("pooled.json"), "--fill-distance 0.1");
    assert_eq!(
        trained_on("agreed.json"),
        "--fill-distance 0.1 --agreement 2 --agreement-voxel 0.1"
    );
    let refiner = path("agreed.safetensors");
    let complete = |out: &str, flags: &[&str]| {
        let out = path(out);
        let mut args = vec![
            "complete",
            s(&map),
            s(&out),
            "--limit",
            "1",
            "--steps",
            "1",
            "--samples",
            "3",
            "--refiner",
            s(&refiner),
        ];
        args.extend_from_slice(flags);
        let result = run(&args);
        assert!(result.status.success(), "{args:?}");
        String::from_utf8_lossy(&result.stderr).into_owned()
    };
    let err = complete("pooled-input.mcap", &[]);
    assert!(
        err.contains(
            "was trained on the input of `--fill-distance 0.1 --agreement 2 --agreement-voxel \
             0.1`; this run gives it that of `--fill-distance 0.1`"
        ),
        "{err}"
    );
    let err = complete("agreed-input.mcap", &["--agreement", "2"]);
    assert!(!err.contains("was trained on"), "{err}");
    let err = run_err(&[
        "train-refiner",
        s(&coarse),
        "--preset",
        "tiny",
        "--steps",
        "2",
        "--resume",
        s(&refiner),
        "-o",
        s(&refiner),
    ]);
    assert!(
        err.contains("this run composes that of `--fill-distance 0.1`"),
        "{err}"
    );

    let out = path("refused.safetensors");
    let refuse = |flags: &[&str]| train_refiner(&coarse, &out, flags);
    for (flags, says) in [
        (
            &["--agreement", "1", "--refiner-input", "diffusion"][..],
            "--refiner-input",
        ),
        (
            &["--agreement", "1", "--refiner-input", "scan"],
            "--refiner-input",
        ),
        (&["--agreement-voxel", "0.2"], "--agreement"),
        (&["--agreement", "0"], "--agreement"),
    ] {
        let result = refuse(flags);
        assert_eq!(result.status.code(), Some(2), "{flags:?} is a usage error");
        let err = String::from_utf8_lossy(&result.stderr);
        assert!(err.contains(says), "{flags:?}: {err}");
    }
    let result = refuse(&["--agreement", "4"]);
    assert_eq!(result.status.code(), Some(1));
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("agreement of 4 samples needs 1 to 3"), "{err}");
    // A file without a completion record cannot say how its samples are pooled.
    let result = train_refiner(&map, &out, &["--agreement", "1"]);
    assert_eq!(result.status.code(), Some(1));
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("lidar-mcap.completion"), "{err}");
    assert!(!out.exists(), "a refused run writes nothing");
}
