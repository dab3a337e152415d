//! Voxel-occupancy intersection-over-union between a completed scan and its ground truth.
//!
//! Definition (REFERENCE.md §4, with the reference code's defect 4 fixed): a voxel of edge `v`
//! is `floor(p / v)` per axis ([`crate::geometry::voxel_at_point`], computed in `f32`), taken
//! only from points with every coordinate in the *metric* range `[-range, range]` (50 m). With
//! `P` and `G` the occupied voxel sets of prediction and ground truth, `TP = |P ∩ G|`,
//! `FP = |P \ G|`, `FN = |G \ P|`, and `IoU = TP / (TP + FP + FN)`. A sequence's IoU is computed
//! from TP/FP/FN summed over its scans (not a mean of per-scan IoUs). The sets are sparse sorted
//! key lists, never dense 1000³ grids.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::{Point, voxel_at_point};
use crate::spatial::radix;

/// Occupied-voxel agreement counts of one scan, or summed over a sequence.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct VoxelCounts {
    /// Voxels occupied in both prediction and ground truth.
    pub true_positive: u64,
    /// Voxels occupied only in the prediction.
    pub false_positive: u64,
    /// Voxels occupied only in the ground truth.
    pub false_negative: u64,
}

impl VoxelCounts {
    /// `TP / (TP + FP + FN)`, or `None` when both sets are empty (IoU undefined, not 0 or 1).
    pub fn iou(&self) -> Option<f64> {
        let union = self.true_positive + self.false_positive + self.false_negative;
        (union > 0).then(|| self.true_positive as f64 / union as f64)
    }
}

impl std::ops::AddAssign for VoxelCounts {
    fn add_assign(&mut self, other: Self) {
        self.true_positive += other.true_positive;
        self.false_positive += other.false_positive;
        self.false_negative += other.false_negative;
    }
}

/// Most bits per axis of a packed voxel key (three axes in a `u64`).
const MAX_KEY_BITS: u32 = 21;

/// Sorted, unique packed keys of the voxels `cloud` occupies within `[-range, range]`. Keys
/// are only comparable between calls with the same `voxel_size` and `range`.
pub fn occupied_voxels(cloud: &[Point], voxel_size: f32, range: f32) -> Result<Vec<u64>> {
    if !(voxel_size > 0.0 && voxel_size.is_finite() && range > 0.0 && range.is_finite()) {
        return Err(Error::invalid(format!(
            "IoU voxel size {voxel_size} and range {range} must be positive and finite"
        )));
    }
    // Keys lie in [-range/v - 1, range/v + 1]; shift them to non-negative and pack each axis in
    // as few bits as the range needs, so that the radix sort makes as few passes as possible.
    let offset = (range / voxel_size).ceil() as i64 + 2;
    let bits = 64 - ((2 * offset) as u64).leading_zeros();
    if bits > MAX_KEY_BITS {
        return Err(Error::invalid(format!(
            "IoU voxel size {voxel_size} m is too small for range ±{range} m (more than 2^{MAX_KEY_BITS} voxels per axis)"
        )));
    }
    let mut keys: Vec<u64> = cloud
        .par_iter()
        .filter(|p| p.iter().all(|c| c.abs() <= range))
        .map(|&p| {
            let v = voxel_at_point(p, voxel_size);
            let axis = |a: usize| (v[a] as i64 + offset) as u64;
            (axis(0) << (2 * bits)) | (axis(1) << bits) | axis(2)
        })
        .collect();
    radix::sort_unique(&mut keys, 3 * bits);
    Ok(keys)
}

/// TP/FP/FN between two sorted unique key lists.
pub fn compare_voxels(pred: &[u64], gt: &[u64]) -> VoxelCounts {
    let (mut i, mut j, mut both) = (0, 0, 0u64);
    while i < pred.len() && j < gt.len() {
        match pred[i].cmp(&gt[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                both += 1;
                i += 1;
                j += 1;
            }
        }
    }
    VoxelCounts {
        true_positive: both,
        false_positive: pred.len() as u64 - both,
        false_negative: gt.len() as u64 - both,
    }
}

/// Voxel TP/FP/FN of a predicted cloud against ground truth, at voxel edge `voxel_size` over
/// `[-range, range]` metres. Errors on a non-positive voxel size or range.
pub fn iou_counts(
    pred: &[Point],
    gt: &[Point],
    voxel_size: f32,
    range: f32,
) -> Result<VoxelCounts> {
    let (p, g) = rayon::join(
        || occupied_voxels(pred, voxel_size, range),
        || occupied_voxels(gt, voxel_size, range),
    );
    Ok(compare_voxels(&p?, &g?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::HashSet;

    fn set(cloud: &[Point], v: f32, range: f32) -> HashSet<[i32; 3]> {
        cloud
            .iter()
            .filter(|p| p.iter().all(|c| c.abs() <= range))
            .map(|&p| voxel_at_point(p, v))
            .collect()
    }

    #[test]
    fn matches_hash_set_counts_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let gt: Vec<Point> = (0..5000)
            .map(|_| {
                [
                    rng.random_range(-60.0..60.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect();
        // The prediction: ground truth jittered, plus a few far points outside the range.
        let mut pred: Vec<Point> = gt
            .iter()
            .map(|p| [p[0] + rng.random_range(-0.1..0.1), p[1], p[2] + 0.05])
            .collect();
        pred.truncate(3000);
        pred.push([70.0, 0.0, 0.0]);
        for v in [0.5f32, 0.2, 0.1] {
            let counts = iou_counts(&pred, &gt, v, 50.0).unwrap();
            let (p, g) = (set(&pred, v, 50.0), set(&gt, v, 50.0));
            let tp = p.intersection(&g).count() as u64;
            assert_eq!(counts.true_positive, tp);
            assert_eq!(counts.false_positive, p.len() as u64 - tp);
            assert_eq!(counts.false_negative, g.len() as u64 - tp);
            let iou = counts.iou().unwrap();
            assert!(iou > 0.0 && iou < 1.0);
        }
    }

    #[test]
    fn range_is_metric_and_inclusive() {
        // Points at 49.9 m count; 50.1 m do not (the reference code's index-unit range cut
        // everything past 5 m at 0.1 m voxels).
        let pred: Vec<Point> = vec![[49.9, 0.0, 0.0], [50.1, 0.0, 0.0], [-50.0, 0.0, 0.0]];
        let counts = iou_counts(&pred, &pred, 0.1, 50.0).unwrap();
        assert_eq!(counts.true_positive, 2);
        assert_eq!(counts.iou(), Some(1.0));
    }

    #[test]
    fn sums_and_undefined_iou() {
        let mut total = VoxelCounts::default();
        assert_eq!(total.iou(), None);
        total += VoxelCounts {
            true_positive: 1,
            false_positive: 2,
            false_negative: 1,
        };
        total += VoxelCounts {
            true_positive: 3,
            false_positive: 0,
            false_negative: 1,
        };
        assert_eq!(total.iou(), Some(0.5));
        assert!(iou_counts(&[[0.0; 3]], &[[0.0; 3]], 0.0, 50.0).is_err());
        assert!(iou_counts(&[[0.0; 3]], &[[0.0; 3]], 1e-6, 50.0).is_err());
    }
}
