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
