//! Surface projection through the binary: `complete --surface-cell` (the default) and
//! `--no-surface-projection`.

use std::collections::HashSet;

use crate::complete::{complete_first_scan, first_cloud};
use crate::map::xyz;
use crate::util::*;

/// The refined points move onto the planes of the completion and come nearer the ground
/// truth; the scan's own points in the output are exactly those of the unprojected run; the
/// record names the cell, and only when the points were projected.
#[test]
fn surface_projection_moves_refined_points_toward_the_ground_truth_and_keeps_the_scan() {
    let (dir, _, map) = ingested_and_mapped();
    let (on, off) = (dir.path().join("on.mcap"), dir.path().join("off.mcap"));
    // The occupancy stage, which adds points where the completion has none, is left out: its
    // fill depends on where the refined points are.
    let on_meta = complete_first_scan(&map, &on, &["--no-occupancy"]);
    assert_eq!(on_meta["surface_cell"], "0.2");
    let meta = complete_first_scan(&map, &off, &["--no-surface-projection", "--no-occupancy"]);
    assert!(meta.get("surface_cell").is_none(), "{meta}");

    let (projected, refined) = (
        xyz(&first_cloud(&on, "/completion/points")),
        xyz(&first_cloud(&off, "/completion/points")),
    );
    assert_eq!(projected.len(), refined.len(), "projection removes nothing");
    let bits = |p: &[f32; 3]| p.map(f32::to_bits);
    let scan: HashSet<[u32; 3]> = xyz(&first_cloud(&on, "/velodyne/points"))
        .iter()
        .map(bits)
        .collect();
    let scan_points = |cloud: &[[f32; 3]]| -> Vec<[u32; 3]> {
        cloud
            .iter()
            .map(bits)
            .filter(|b| scan.contains(b))
            .collect()
    };
    assert_eq!(scan_points(&projected), scan_points(&refined));

    let moved: Vec<usize> = (0..refined.len())
        .filter(|&i| projected[i] != refined[i])
        .collect();
    assert!(
        moved.len() * 2 > refined.len() - scan_points(&refined).len(),
        "most refined points lie on planes: {} of {} moved",
        moved.len(),
        refined.len()
    );
    let truth = xyz(&first_cloud(&on, "/ground_truth/points"));
    let mean_distance = |cloud: &[[f32; 3]]| {
        let picked: Vec<[f32; 3]> = moved.iter().map(|&i| cloud[i]).collect();
        let d = lidar_mcap::spatial::nearest_distances(&picked, &truth).unwrap();
        d.iter().sum::<f64>() / d.len() as f64
    };
    let (before, after) = (mean_distance(&refined), mean_distance(&projected));
    assert!(
        after < 0.97 * before,
        "the moved points' mean distance to the ground truth: {before:.4} -> {after:.4} m"
    );
}

/// A cell out of range, a cell with `--no-surface-projection`, and projection without the
/// refiner are usage errors, and write nothing.
#[test]
fn surface_projection_flags_are_checked() {
    let (dir, _, map) = ingested_and_mapped();
    let out = dir.path().join("bad.mcap");
    for flags in [
        &["--surface-cell", "0"][..],
        &["--surface-cell", "1.5"],
        &["--surface-cell", "nan"],
        &["--surface-cell", "0.3", "--no-surface-projection"],
        &["--no-refine", "--surface-cell", "0.2"],
        &["--no-refine", "--no-surface-projection"],
    ] {
        let mut args = vec!["complete", s(&map), s(&out), "--limit", "1"];
        args.extend_from_slice(flags);
        let result = run(&args);
        assert_eq!(result.status.code(), Some(2), "{flags:?}");
        assert!(!out.exists(), "{flags:?} left an output");
    }
}
