//! Jensen-Shannon distance between voxel histograms of two clouds, as the reference evaluation
//! computes it (LiDiff `histogram_metrics.py`, REFERENCE.md §4), on sparse voxel lists instead
//! of dense 200³ arrays.
//!
//! * The histogram is numpy's `histogramdd(points, bins=200, range=[[-50, 50]] * 3)`: bin `i` of
//!   an axis is `[-50 + 0.5 i, -50 + 0.5 (i + 1))`, a coordinate exactly at +50 goes in the last
//!   bin, and a point with any coordinate outside `[-50, 50]` is dropped. Bins are found by
//!   comparing against the exact bin edges, so coordinates a rounding error away from an edge
//!   land where numpy puts them.
//! * **BEV** ([`jsd_bev`], the number the papers report): counts clipped to 1 (occupancy),
//!   summed over z, normalised to a distribution over the 200 × 200 columns.
//! * **3-D** ([`jsd_3d`]): the reference's `bev=False` path, which neither clips nor sums:
//!   raw point counts per voxel, normalised over the 200³ voxels.
//! * The value is scipy's `jensenshannon(p, q)`: `sqrt((KL(p‖m) + KL(q‖m)) / 2)` with
//!   `m = (p + q) / 2` and natural logarithms, i.e. the JS *distance*, in `[0, sqrt(ln 2)]`.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::spatial::radix;

/// Half-width of the histogram cube, metres.
pub const HISTOGRAM_RANGE: f64 = 50.0;
/// Bins per axis (0.5 m bins over ±50 m).
pub const HISTOGRAM_BINS: u32 = 200;

/// The histogram bin of one coordinate, or `None` outside `[-50, 50]` (NaN included).
pub fn histogram_bin(coordinate: f32) -> Option<u32> {
    let x = coordinate as f64;
    if !(-HISTOGRAM_RANGE..=HISTOGRAM_RANGE).contains(&x) {
        return None;
    }
    let width = 2.0 * HISTOGRAM_RANGE / HISTOGRAM_BINS as f64;
    let edge = |i: u32| -HISTOGRAM_RANGE + width * i as f64;
    let last = HISTOGRAM_BINS - 1;
    // `x + 50` can round for tiny |x|; the comparisons with the exact edges settle it.
    let mut bin = (((x + HISTOGRAM_RANGE) / width).floor() as u32).min(last);
    if x < edge(bin) {
        bin -= 1;
    } else if bin < last && x >= edge(bin + 1) {
        bin += 1;
    }
    Some(bin)
}

/// Points per voxel of the reference histogram, sparse: `(voxel, count)` sorted by voxel, where
/// `voxel = (ix * 200 + iy) * 200 + iz`.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelHistogram {
    voxels: Vec<(u32, u32)>,
    /// Points that fell inside the cube.
    points: usize,
}

impl VoxelHistogram {
    /// The histogram of `cloud`. Errors when no point lies inside the ±50 m cube, where the
    /// distribution (and so the JSD) is undefined.
    pub fn new(cloud: &[Point], what: &str) -> Result<Self> {
        let mut keys: Vec<u64> = cloud
            .par_iter()
            .filter_map(|p| {
                let (x, y, z) = (
                    histogram_bin(p[0])?,
                    histogram_bin(p[1])?,
                    histogram_bin(p[2])?,
                );
                Some(((x * HISTOGRAM_BINS + y) * HISTOGRAM_BINS + z) as u64)
            })
            .collect();
        if keys.is_empty() {
            return Err(Error::invalid(format!(
                "{what}: none of its {} points lies within ±{HISTOGRAM_RANGE} m, so its histogram is empty",
                cloud.len()
            )));
        }
        let points = keys.len();
        radix::sort_by_key(&mut keys, 23, |&k| k);
        let mut voxels: Vec<(u32, u32)> = Vec::new();
        for key in keys {
            match voxels.last_mut() {
                Some((last, count)) if *last as u64 == key => *count += 1,
                _ => voxels.push((key as u32, 1)),
            }
        }
        Ok(Self { voxels, points })
    }

    /// Number of occupied voxels.
    pub fn occupied(&self) -> usize {
        self.voxels.len()
    }

    /// Number of points inside the cube.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The BEV distribution: occupied voxels per column over the occupied total, sorted by
    /// column `ix * 200 + iy`.
    fn bev_distribution(&self) -> Vec<(u32, f64)> {
        let mut columns: Vec<(u32, f64)> = Vec::new();
        for &(voxel, _) in &self.voxels {
            let column = voxel / HISTOGRAM_BINS;
            match columns.last_mut() {
                Some((last, count)) if *last == column => *count += 1.0,
                _ => columns.push((column, 1.0)),
            }
        }
        let total = self.voxels.len() as f64;
        columns.iter_mut().for_each(|(_, w)| *w /= total);
        columns
    }

    /// The 3-D distribution: points per voxel over the points inside the cube.
    fn voxel_distribution(&self) -> Vec<(u32, f64)> {
        let total = self.points as f64;
        self.voxels
            .iter()
            .map(|&(v, c)| (v, c as f64 / total))
            .collect()
    }
}

/// Jensen-Shannon distance (natural log) between two sparse distributions sorted by key, each
/// summing to 1; scipy's `jensenshannon` on the dense vectors.
pub fn js_distance(p: &[(u32, f64)], q: &[(u32, f64)]) -> f64 {
    // `x ln(x / m)` summed separately for p and q, as scipy does.
    let term = |x: f64, m: f64| x * (x / m).ln();
    let (mut left, mut right) = (0.0f64, 0.0f64);
    let (mut i, mut j) = (0, 0);
    while i < p.len() || j < q.len() {
        let pk = p.get(i).map_or(u32::MAX, |e| e.0);
        let qk = q.get(j).map_or(u32::MAX, |e| e.0);
        if pk < qk || j == q.len() {
            // Only p has mass here: m = p / 2.
            left += term(p[i].1, p[i].1 / 2.0);
            i += 1;
        } else if qk < pk || i == p.len() {
            right += term(q[j].1, q[j].1 / 2.0);
            j += 1;
        } else {
            let m = (p[i].1 + q[j].1) / 2.0;
            left += term(p[i].1, m);
            right += term(q[j].1, m);
            i += 1;
            j += 1;
        }
    }
    ((left + right) / 2.0).max(0.0).sqrt()
}

/// BEV Jensen-Shannon distance between two histograms.
pub fn jsd_bev_of(a: &VoxelHistogram, b: &VoxelHistogram) -> f64 {
    js_distance(&a.bev_distribution(), &b.bev_distribution())
}

/// 3-D Jensen-Shannon distance between two histograms.
pub fn jsd_3d_of(a: &VoxelHistogram, b: &VoxelHistogram) -> f64 {
    js_distance(&a.voxel_distribution(), &b.voxel_distribution())
}

/// BEV Jensen-Shannon distance between two clouds (the papers' "JSD"). Symmetric. Errors when a
/// cloud has no point within ±50 m.
pub fn jsd_bev(a: &[Point], b: &[Point]) -> Result<f64> {
    Ok(jsd_bev_of(
        &VoxelHistogram::new(a, "first cloud")?,
        &VoxelHistogram::new(b, "second cloud")?,
    ))
}

/// 3-D Jensen-Shannon distance between two clouds. Symmetric. Errors when a cloud has no point
/// within ±50 m.
pub fn jsd_3d(a: &[Point], b: &[Point]) -> Result<f64> {
    Ok(jsd_3d_of(
        &VoxelHistogram::new(a, "first cloud")?,
        &VoxelHistogram::new(b, "second cloud")?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::BTreeMap;

    #[test]
    fn bins_follow_numpy_edges() {
        assert_eq!(histogram_bin(-50.0), Some(0));
        assert_eq!(histogram_bin(-49.5), Some(1));
        assert_eq!(histogram_bin(-49.500004), Some(0));
        assert_eq!(histogram_bin(0.0), Some(100));
        assert_eq!(histogram_bin(-1e-30), Some(99));
        assert_eq!(histogram_bin(1e-30), Some(100));
        assert_eq!(histogram_bin(49.99), Some(199));
        assert_eq!(histogram_bin(50.0), Some(199));
        assert_eq!(histogram_bin(50.000004), None);
        assert_eq!(histogram_bin(-50.000004), None);
        assert_eq!(histogram_bin(f32::NAN), None);
    }

    /// Dense reference: the same formula over every bin of both distributions.
    fn dense_js(p: &BTreeMap<u32, f64>, q: &BTreeMap<u32, f64>) -> f64 {
        let keys: std::collections::BTreeSet<u32> = p.keys().chain(q.keys()).copied().collect();
        let rel = |x: f64, m: f64| if x > 0.0 { x * (x / m).ln() } else { 0.0 };
        let (mut l, mut r) = (0.0, 0.0);
        for k in keys {
            let (x, y) = (
                p.get(&k).copied().unwrap_or(0.0),
                q.get(&k).copied().unwrap_or(0.0),
            );
            let m = (x + y) / 2.0;
            l += rel(x, m);
            r += rel(y, m);
        }
        ((l + r) / 2.0).sqrt()
    }

    fn dense_histograms(cloud: &[Point]) -> (BTreeMap<u32, f64>, BTreeMap<u32, f64>) {
        let mut counts: BTreeMap<u32, f64> = BTreeMap::new();
        for p in cloud {
            if let (Some(x), Some(y), Some(z)) = (
                histogram_bin(p[0]),
                histogram_bin(p[1]),
                histogram_bin(p[2]),
            ) {
                *counts.entry((x * 200 + y) * 200 + z).or_default() += 1.0;
            }
        }
        let total: f64 = counts.values().sum();
        let mut bev: BTreeMap<u32, f64> = BTreeMap::new();
        for k in counts.keys() {
            *bev.entry(k / 200).or_default() += 1.0;
        }
        let occupied = counts.len() as f64;
        bev.values_mut().for_each(|v| *v /= occupied);
        counts.values_mut().for_each(|v| *v /= total);
        (bev, counts)
    }

    #[test]
    fn matches_a_dense_computation_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let cloud = |rng: &mut ChaCha8Rng, n: usize, spread: f32| -> Vec<Point> {
            (0..n)
                .map(|_| {
                    [
                        rng.random_range(-spread..spread),
                        rng.random_range(-spread..spread),
                        rng.random_range(-3.0..3.0),
                    ]
                })
                .collect()
        };
        let a = cloud(&mut rng, 20000, 60.0);
        let b = cloud(&mut rng, 700, 20.0);
        let (bev_a, vox_a) = dense_histograms(&a);
        let (bev_b, vox_b) = dense_histograms(&b);
        let bev = jsd_bev(&a, &b).unwrap();
        let vox = jsd_3d(&a, &b).unwrap();
        assert!((bev - dense_js(&bev_a, &bev_b)).abs() < 1e-12, "{bev}");
        assert!((vox - dense_js(&vox_a, &vox_b)).abs() < 1e-12, "{vox}");
        assert!((jsd_bev(&b, &a).unwrap() - bev).abs() < 1e-12);
        assert!(bev > 0.1 && bev < (2.0f64.ln()).sqrt());
    }

    #[test]
    fn identical_and_disjoint_clouds_give_the_extremes() {
        let a: Vec<Point> = vec![[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [2.1, 2.1, 2.7]];
        assert_eq!(jsd_bev(&a, &a).unwrap(), 0.0);
        assert_eq!(jsd_3d(&a, &a).unwrap(), 0.0);
        let b: Vec<Point> = vec![[-10.0, -10.0, 0.0]];
        assert!((jsd_bev(&a, &b).unwrap() - 2.0f64.ln().sqrt()).abs() < 1e-12);
    }

    #[test]
    fn clipping_counts_occupancy_per_column_in_bev_but_not_in_3d() {
        // Ten points in one voxel vs one point there: same BEV, same normalised 3-D histogram.
        let many: Vec<Point> = (0..10).map(|_| [0.1, 0.1, 0.1]).collect();
        let one: Vec<Point> = vec![[0.1, 0.1, 0.1]];
        assert_eq!(jsd_bev(&many, &one).unwrap(), 0.0);
        // Two voxels in one column: BEV counts the column twice, 3-D weighs by points.
        let a: Vec<Point> = vec![
            [0.1, 0.1, 0.1],
            [0.1, 0.1, 1.1],
            [0.1, 0.1, 1.1],
            [5.1, 0.1, 0.1],
        ];
        let b: Vec<Point> = vec![[0.1, 0.1, 0.1], [5.1, 0.1, 0.1]];
        let p = [(100 * 200 + 100, 2.0 / 3.0), (110 * 200 + 100, 1.0 / 3.0)];
        let q = [(100 * 200 + 100, 0.5), (110 * 200 + 100, 0.5)];
        assert!((jsd_bev(&a, &b).unwrap() - js_distance(&p, &q)).abs() < 1e-15);
        assert!(jsd_3d(&a, &b).unwrap() > 0.0);
    }

    #[test]
    fn a_cloud_outside_the_cube_is_an_error_not_a_zero() {
        let far: Vec<Point> = vec![[60.0, 0.0, 0.0], [0.0, 0.0, -51.0]];
        let near: Vec<Point> = vec![[1.0, 0.0, 0.0]];
        let message = jsd_bev(&near, &far).unwrap_err().to_string();
        assert!(message.contains("none of its 2 points"), "{message}");
        assert!(jsd_3d(&far, &near).is_err());
    }
}
