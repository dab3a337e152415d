//! The occupancy stage through the binary: `complete`'s default after the refiner,
//! `--no-occupancy`, its flags and its record.

use crate::complete::{complete_first_scan, first_cloud};
use crate::map::xyz;
use crate::util::*;

/// The stage only adds points: the completion without it is the prefix of the one with it,
/// every added point is farther than the clearance from all of it, the record counts them and
/// names the network and fill, and the same seed gives the same bytes.
#[test]
fn the_occupancy_stage_adds_points_only_where_the_completion_has_none() {
    let (dir, _, map) = ingested_and_mapped();
    let (on, again, off) = (
        dir.path().join("on.mcap"),
        dir.path().join("again.mcap"),
        dir.path().join("off.mcap"),
    );
    let flags = [
        "--steps",
        "1",
        "--occupancy-threshold",
        "0.05",
        "--occupancy-clearance",
        "0.3",
    ];
    let meta = complete_first_scan(&map, &on, &flags);
    complete_first_scan(&map, &again, &flags);
    assert_eq!(
        std::fs::read(&on).unwrap(),
        std::fs::read(&again).unwrap(),
        "same seed, same bytes"
    );
    assert_eq!(meta["occupancy_threshold"], "0.05");
    assert_eq!(meta["occupancy_clearance"], "0.3");
    assert_eq!(meta["occupancy"], "lite-occupancy (embedded)", "{meta}");
    let meta_off = complete_first_scan(&map, &off, &["--steps", "1", "--no-occupancy"]);
    for key in [
        "occupancy",
        "occupancy_sha256",
        "occupancy_threshold",
        "occupancy_points",
    ] {
        assert!(meta_off.get(key).is_none(), "{key}: {meta_off}");
    }
    let with = xyz(&first_cloud(&on, "/completion/points"));
    let without = xyz(&first_cloud(&off, "/completion/points"));
    let added = &with[without.len()..];
    assert_eq!(with[..without.len()], without[..], "the stage only appends");
    assert!(!added.is_empty(), "a low threshold fills something");
    assert_eq!(meta["occupancy_points"], added.len().to_string(), "{meta}");
    let d2 = |a: &[f32; 3], b: &[f32; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>();
    for p in added {
        let nearest = without
            .iter()
            .map(|q| d2(p, q))
            .fold(f32::INFINITY, f32::min);
        assert!(
            nearest > 0.3f32.powi(2),
            "{p:?} is {} m from the completion",
            nearest.sqrt()
        );
    }
    // The sidecar's fill is the default.
    let default = dir.path().join("default.mcap");
    let meta = complete_first_scan(&map, &default, &["--steps", "1"]);
    assert_eq!(meta["occupancy_threshold"], "0.6", "{meta}");
}

/// The stage belongs to the refined diffusion completion: with --no-diffusion (the named
/// baseline) and --no-refine its flags are usage errors, and --no-refine writes no record of it.
#[test]
fn occupancy_flags_are_refused_without_the_diffusion_or_the_refiner() {
    let (dir, _, map) = ingested_and_mapped();
    let out_dir = dir.path().join("refused");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("x.mcap");
    for (base, flags) in [
        ("--no-diffusion", &["--occupancy-threshold", "0.5"][..]),
        ("--no-diffusion", &["--no-occupancy"]),
        ("--no-refine", &["--occupancy-clearance", "0.2"]),
        ("--no-occupancy", &["--occupancy-threshold", "0.5"]),
    ] {
        let mut args = vec!["complete", s(&map), s(&out), base];
        args.extend_from_slice(flags);
        let result = run(&args);
        assert_eq!(
            result.status.code(),
            Some(2),
            "{base} {flags:?} is a usage error"
        );
    }
    for bad in ["0", "1", "nan"] {
        let result = run(&["complete", s(&map), s(&out), "--occupancy-threshold", bad]);
        assert_eq!(result.status.code(), Some(2), "threshold {bad}");
    }
    assert_only(&out_dir, &[]);
    let coarse = dir.path().join("coarse.mcap");
    let meta = complete_first_scan(&map, &coarse, &["--steps", "1", "--no-refine"]);
    assert!(meta.get("occupancy").is_none(), "{meta}");
}
