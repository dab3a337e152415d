//! The fill that several diffusion samples agree on.
//!
//! Pooled samples cover more of what the sensor missed than one sample does, and they also
//! pile up their strays: every sample hallucinates somewhere else. A surface that is really
//! there is drawn by most samples, a stray by one. So the pooled fill is binned into voxels, a
//! voxel is kept when enough *distinct* samples have a point in it or next to it (its 3×3×3
//! block), and it is given to the refiner once, as the centroid of its points. Counting distinct
//! samples, not points, is what makes it agreement: one sample that piles ten points into a
//! voxel is still one vote. (One point per voxel does not make many samples cheap: their
//! points seldom share a 0.1 m voxel, and at 8 samples the merge alone removes 7% of the
//! completion's points.)

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use crate::geometry::{Point, VoxelKey, voxel_at_point};
use crate::model::network::voxels::{VoxelKeyHasher, kernel_offsets};

/// The most samples agreement can tell apart (one bit each).
pub const MAX_AGREEMENT_SAMPLES: usize = 32;

/// Of a voxel: which samples have a point in it, and the sum and count of its points.
#[derive(Default, Clone, Copy)]
struct Votes {
    samples: u32,
    sum: [f64; 3],
    count: u32,
}

/// One point per voxel of edge `voxel` (the centroid of its points) for the voxels whose 3×3×3
/// block holds points of at least `min_samples` of the `fills` (one per diffusion sample), in
/// voxel order: which voxels are kept, and in what order, does not depend on the order of the
/// points within a sample (a centroid's last bit may).
/// `min_samples` 1 keeps every occupied voxel: the pooled fill, one point per voxel.
pub fn agreed_fill(fills: &[Vec<Point>], voxel: f32, min_samples: usize) -> Vec<Point> {
    assert!(
        fills.len() <= MAX_AGREEMENT_SAMPLES,
        "agreement counts at most {MAX_AGREEMENT_SAMPLES} samples"
    );
    let mut votes: HashMap<VoxelKey, Votes, BuildHasherDefault<VoxelKeyHasher>> =
        HashMap::default();
    for (k, fill) in fills.iter().enumerate() {
        for &p in fill {
            let cell = votes.entry(voxel_at_point(p, voxel)).or_default();
            cell.samples |= 1 << k;
            cell.count += 1;
            for (s, x) in cell.sum.iter_mut().zip(p) {
                *s += x as f64;
            }
        }
    }
    let offsets = kernel_offsets();
    let support = |key: &VoxelKey| {
        offsets
            .iter()
            .filter_map(|o| votes.get(&[key[0] + o[0], key[1] + o[1], key[2] + o[2]]))
            .fold(0u32, |seen, cell| seen | cell.samples)
            .count_ones() as usize
    };
    // Voxel order, not the map's, so the output is the same on every run.
    let mut kept: Vec<&VoxelKey> = votes
        .keys()
        .filter(|key| support(key) >= min_samples)
        .collect();
    kept.sort_unstable();
    kept.into_iter()
        .map(|key| {
            let cell = &votes[key];
            let n = cell.count as f64;
            [
                (cell.sum[0] / n) as f32,
                (cell.sum[1] / n) as f32,
                (cell.sum[2] / n) as f32,
            ]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: a point's voxel is kept when points of `min_samples` distinct samples lie
    /// in voxels at most one step away on every axis.
    fn brute_force(fills: &[Vec<Point>], voxel: f32, min_samples: usize) -> Vec<Point> {
        let key = |p: Point| voxel_at_point(p, voxel);
        let mut keys: Vec<VoxelKey> = fills.iter().flatten().map(|&p| key(p)).collect();
        keys.sort();
        keys.dedup();
        keys.into_iter()
            .filter(|k| {
                let near = |q: &Point| (0..3).all(|a| (key(*q)[a] - k[a]).abs() <= 1);
                fills.iter().filter(|f| f.iter().any(near)).count() >= min_samples
            })
            .map(|k| {
                let inside: Vec<Point> = fills
                    .iter()
                    .flatten()
                    .copied()
                    .filter(|&p| key(p) == k)
                    .collect();
                let n = inside.len() as f64;
                let mean = |a: usize| (inside.iter().map(|p| p[a] as f64).sum::<f64>() / n) as f32;
                [mean(0), mean(1), mean(2)]
            })
            .collect()
    }

    #[test]
    fn agreement_counts_distinct_samples_in_the_block_and_keeps_one_centroid_per_voxel() {
        // Sample 0 piles three points into one voxel: still one vote.
        let lone = vec![
            [5.01f32, 0.01, 0.01],
            [5.02, 0.02, 0.02],
            [5.03, 0.03, 0.03],
        ];
        let fills = vec![
            [lone.clone(), vec![[1.05, 1.05, 0.05]]].concat(),
            vec![[1.15, 1.05, 0.05], [-3.0, 0.0, 0.0]],
            vec![[1.25, 1.05, 0.05]],
        ];
        let two = agreed_fill(&fills, 0.1, 2);
        // The three voxels at x ≈ 1.05–1.25 each see two or three samples in their block;
        // the pile at x = 5 and the stray at x = −3 see one.
        assert_eq!(two.len(), 3);
        assert!(two.iter().all(|p| (p[0] - 1.15).abs() < 0.11));
        // Three samples: only the middle voxel has all three within one step.
        let three = agreed_fill(&fills, 0.1, 3);
        assert_eq!(three.len(), 1);
        assert!((three[0][0] - 1.15).abs() < 1e-6);
        // One keeps every occupied voxel, the pile as its centroid.
        let one = agreed_fill(&fills, 0.1, 1);
        assert_eq!(one.len(), 5);
        assert!(one.contains(&[5.02, 0.02, 0.02]));
    }

    #[test]
    fn agreement_matches_brute_force_on_random_samples() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for trial in 0..20 {
            let samples = 1 + trial % 5;
            let fills: Vec<Vec<Point>> = (0..samples)
                .map(|_| {
                    (0..40)
                        .map(|_| {
                            [
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-0.3..0.3),
                            ]
                        })
                        .collect()
                })
                .collect();
            for min_samples in 1..=samples {
                for voxel in [0.1f32, 0.25] {
                    let fast = agreed_fill(&fills, voxel, min_samples);
                    let slow = brute_force(&fills, voxel, min_samples);
                    assert_eq!(
                        fast.len(),
                        slow.len(),
                        "trial {trial}, {min_samples} of {samples}"
                    );
                    for (a, b) in fast.iter().zip(&slow) {
                        assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-5), "{a:?} vs {b:?}");
                    }
                }
            }
        }
    }
}
