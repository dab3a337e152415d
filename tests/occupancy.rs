//! The occupancy stage through the binary: `complete`'s default after the refiner,
//! `--no-occupancy`, its flags and its record.

use crate::complete::{complete_first_scan, first_cloud};
use crate::map::xyz;
use crate::util::*;

/// With the prune off, the stage only adds points: the completion without it is the prefix of the one with it,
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
        "--occupancy-prune-threshold",
        "0",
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
    // The prune is off: its threshold says so, and it has no distance to report.
    assert_eq!(meta["occupancy_prune_threshold"], "0", "{meta}");
    assert!(meta.get("occupancy_prune_distance").is_none(), "{meta}");
    let meta_off = complete_first_scan(
        &map,
        &off,
        &["--steps", "1", "--no-occupancy", "--record-timing"],
    );
    assert!(meta_off.get("refine_seconds_per_scan_median").is_some());
    for key in [
        "occupancy",
        "occupancy_sha256",
        "occupancy_threshold",
        "occupancy_points",
        "occupancy_prune_threshold",
        "occupancy_prune_distance",
        "occupancy_pruned_points",
        "occupancy_seconds_per_scan_median",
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
    // The sidecar's fill is the default, and the stage's time is recorded apart from the
    // refiner's, within the run's.
    let default = dir.path().join("default.mcap");
    let meta = complete_first_scan(&map, &default, &["--steps", "1", "--record-timing"]);
    assert_eq!(meta["occupancy_threshold"], "0.6", "{meta}");
    let seconds = |key: &str| -> f64 {
        meta[key]
            .as_str()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{key}: {meta}"))
    };
    let (total, refine, stage) = (
        seconds("seconds_per_scan_median"),
        seconds("refine_seconds_per_scan_median"),
        seconds("occupancy_seconds_per_scan_median"),
    );
    assert!(stage > 0.0 && refine + stage <= total, "{meta}");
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
        ("--no-occupancy", &["--occupancy-prune-threshold", "0.01"]),
        ("--no-diffusion", &["--occupancy-prune-distance", "0.3"]),
        ("--no-refine", &["--occupancy-prune-threshold", "0.01"]),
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
    for (flag, bad) in [
        ("--occupancy-threshold", ["0", "1", "nan"]),
        ("--occupancy-prune-threshold", ["-0.1", "1", "nan"]),
    ] {
        for value in bad {
            // `flag=value`, so that a negative value reaches the parser as a value.
            let arg = format!("{flag}={value}");
            let result = run(&["complete", s(&map), s(&out), &arg]);
            assert_eq!(result.status.code(), Some(2), "{flag} {value}");
        }
    }
    // A slice cannot be both emptied and filled.
    let result = run(&[
        "complete",
        s(&map),
        s(&out),
        "--occupancy-threshold",
        "0.3",
        "--occupancy-prune-threshold",
        "0.3",
    ]);
    assert!(!result.status.success());
    assert!(
        String::from_utf8_lossy(&result.stderr).contains("prune threshold"),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert_only(&out_dir, &[]);
    let coarse = dir.path().join("coarse.mcap");
    let meta = complete_first_scan(&map, &coarse, &["--steps", "1", "--no-refine"]);
    assert!(meta.get("occupancy").is_none(), "{meta}");
}

/// The prune removes only completed points farther than its distance from the scan, keeps the
/// order of the rest, comes before the fill (which the record counts apart) and is recorded.
#[test]
fn the_prune_removes_completed_points_far_from_the_scan_only() {
    let (dir, _, map) = ingested_and_mapped();
    let (pruned, off) = (dir.path().join("pruned.mcap"), dir.path().join("off.mcap"));
    let meta = complete_first_scan(
        &map,
        &pruned,
        &[
            "--steps",
            "1",
            "--occupancy-threshold",
            "0.9",
            "--occupancy-prune-threshold",
            "0.5",
            "--occupancy-prune-distance",
            "0.3",
        ],
    );
    assert_eq!(meta["occupancy_prune_threshold"], "0.5", "{meta}");
    assert_eq!(meta["occupancy_prune_distance"], "0.3", "{meta}");
    complete_first_scan(&map, &off, &["--steps", "1", "--no-occupancy"]);
    let with = xyz(&first_cloud(&pruned, "/completion/points"));
    let without = xyz(&first_cloud(&off, "/completion/points"));
    let scan = xyz(&first_cloud(&map, "/velodyne/points"));
    let count = |key: &str| -> usize { meta[key].as_str().unwrap().parse().unwrap() };
    let kept = &with[..with.len() - count("occupancy_points")];
    // `kept` is `without` less some points, in order; those are the removed ones.
    let mut removed = Vec::new();
    let mut next = kept.iter().peekable();
    for p in &without {
        if next.peek() == Some(&p) {
            next.next();
        } else {
            removed.push(*p);
        }
    }
    assert!(
        next.next().is_none(),
        "the kept points are the completion's, in order"
    );
    assert!(!removed.is_empty(), "a prune at 0.5 removes something");
    assert_eq!(removed.len(), count("occupancy_pruned_points"), "{meta}");
    for p in &removed {
        let nearest = scan
            .iter()
            .map(|q| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f32>())
            .fold(f32::INFINITY, f32::min);
        assert!(
            nearest > 0.3f32.powi(2),
            "{p:?} is {} m from the scan",
            nearest.sqrt()
        );
    }
}
