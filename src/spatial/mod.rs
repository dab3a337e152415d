//! Neighbour search, one home for every query the project makes over a cloud.
//!
//! | query | index | used by |
//! | --- | --- | --- |
//! | exact nearest distance, whole cloud against whole cloud | [`NeighbourIndex`] (Morton radix tree, [`morton`]) | CD, precision/recall, F-score, EMD's inputs |
//! | nearest with index, a batch of queries | [`NeighbourIndex::nearest_of_sequence`], [`NeighbourIndex::nearest_all`] | the UNet's condition lookup (every forward) |
//! | nearest with index one at a time, k nearest with indices | [`KdTree`] (kiddo, [`kdtree`]) | the structural loss, the refiner's Chamfer loss and scan context |
//!
//! Two backends because the query shapes differ: the metrics and the condition lookup query a
//! whole batch at once, which the Morton index answers two to four times as fast as a k-d tree
//! (`lidar-mcap bench eval`, `bench model --only step`) because near queries share one
//! traversal; k-NN and single queries need kiddo's `ImmutableKdTree`. [`validate_cloud`] is the
//! one input check both share.

pub mod kdtree;
pub mod morton;
pub(crate) mod radix;

use crate::error::{Error, Result};
use crate::geometry::Point;

pub use kdtree::{KdTree, Neighbour};
pub use morton::NeighbourIndex;

/// Coordinates beyond this magnitude are rejected: squared distances between them could overflow
/// `f32`, and no LiDAR scan in metres comes near it.
pub const MAX_COORDINATE: f32 = 1.0e15;

/// Component-wise bounds of a non-empty cloud.
pub(crate) fn bounds(cloud: &[Point]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in cloud {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// Checks that `cloud` is non-empty and every coordinate is finite and below
/// [`MAX_COORDINATE`]; `what` names the cloud in the error ("prediction", "ground truth").
pub fn validate_cloud(cloud: &[Point], what: &str) -> Result<()> {
    if cloud.is_empty() {
        return Err(Error::invalid(format!(
            "{what}: empty cloud (no points to compare)"
        )));
    }
    if let Some((i, p)) = cloud
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|c| !c.is_finite() || c.abs() > MAX_COORDINATE))
    {
        return Err(Error::invalid(format!(
            "{what}: point {i} is {p:?}; coordinates must be finite and within ±{MAX_COORDINATE:e} m"
        )));
    }
    Ok(())
}

/// Exact nearest-neighbour distance (metres) from every point of `from` to the cloud `to`, in
/// the order of `from`. Errors on empty or non-finite clouds.
pub fn nearest_distances(from: &[Point], to: &[Point]) -> Result<Vec<f64>> {
    validate_cloud(from, "query cloud")?;
    validate_cloud(to, "target cloud")?;
    let (from_index, to_index) =
        rayon::join(|| NeighbourIndex::build(from), || NeighbourIndex::build(to));
    Ok(to_index.distances_from(&from_index))
}

/// Nearest-neighbour distances in both directions between two clouds.
#[derive(Debug, Clone)]
pub struct ChamferDistances {
    /// For every point of `a` (in input order), the distance to its nearest point of `b`.
    pub a_to_b: Vec<f64>,
    /// For every point of `b` (in input order), the distance to its nearest point of `a`.
    pub b_to_a: Vec<f64>,
}

impl ChamferDistances {
    /// `(mean(a→b) + mean(b→a)) / 2`, each mean over its own cloud's points.
    pub fn chamfer(&self) -> f64 {
        (mean(&self.a_to_b) + mean(&self.b_to_a)) / 2.0
    }
}

/// Mean in `f64`, summed in index order so that the value does not depend on thread count.
pub(crate) fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// Both directions of nearest-neighbour distances, from one index per cloud built in parallel.
pub fn chamfer_distances(a: &[Point], b: &[Point]) -> Result<ChamferDistances> {
    validate_cloud(a, "first cloud")?;
    validate_cloud(b, "second cloud")?;
    let (a_index, b_index) = rayon::join(|| NeighbourIndex::build(a), || NeighbourIndex::build(b));
    let (a_to_b, b_to_a) = rayon::join(
        || b_index.distances_from(&a_index),
        || a_index.distances_from(&b_index),
    );
    Ok(ChamferDistances { a_to_b, b_to_a })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chamfer(a: &[Point], b: &[Point]) -> Result<f64> {
        Ok(chamfer_distances(a, b)?.chamfer())
    }
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute_force(from: &[Point], to: &[Point]) -> Vec<f64> {
        from.iter()
            .map(|p| {
                to.iter()
                    .map(|q| {
                        let d: f64 = (0..3).map(|a| (p[a] as f64 - q[a] as f64).powi(2)).sum();
                        d
                    })
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .collect()
    }

    fn random_cloud(rng: &mut ChaCha8Rng, n: usize, half_width: f32) -> Vec<Point> {
        (0..n)
            .map(|_| {
                [
                    rng.random_range(-half_width..half_width),
                    rng.random_range(-half_width..half_width),
                    rng.random_range(-half_width / 10.0..half_width / 10.0),
                ]
            })
            .collect()
    }

    fn assert_close(got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-6 * w.max(1e-3),
                "point {i}: got {g}, brute force {w}"
            );
        }
    }

    #[test]
    fn matches_brute_force_on_clouds_of_very_different_sizes_with_far_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut big = random_cloud(&mut rng, 6000, 20.0);
        let mut small = random_cloud(&mut rng, 150, 20.0);
        // Outliers tens of metres from everything: their distances must still be exact.
        big.push([80.0, -75.0, 30.0]);
        small.push([-60.0, 90.0, -40.0]);
        small.push([1000.0, 0.0, 0.0]);
        let both = chamfer_distances(&big, &small).unwrap();
        assert_close(&both.a_to_b, &brute_force(&big, &small));
        assert_close(&both.b_to_a, &brute_force(&small, &big));
        let far = both.b_to_a[small.len() - 1];
        assert!(far > 900.0, "outlier distance {far}");
        // Chamfer divides each direction by its own cloud's size.
        let bf_ab = brute_force(&big, &small);
        let bf_ba = brute_force(&small, &big);
        let want = (bf_ab.iter().sum::<f64>() / big.len() as f64
            + bf_ba.iter().sum::<f64>() / small.len() as f64)
            / 2.0;
        let got = chamfer(&big, &small).unwrap();
        assert!((got - want).abs() <= 1e-9 * want, "chamfer {got} vs {want}");
        assert!((chamfer(&small, &big).unwrap() - got).abs() <= 1e-12 * got);
    }

    #[test]
    fn handles_duplicates_single_points_and_clustered_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut dense: Vec<Point> = (0..500).map(|_| [1.0, 2.0, 3.0]).collect();
        dense.extend(random_cloud(&mut rng, 300, 0.01));
        let single = vec![[0.5f32, -0.5, 0.25]];
        assert_close(
            &nearest_distances(&dense, &single).unwrap(),
            &brute_force(&dense, &single),
        );
        assert_close(
            &nearest_distances(&single, &dense).unwrap(),
            &brute_force(&single, &dense),
        );
        let same = nearest_distances(&dense, &dense).unwrap();
        assert!(same.iter().all(|&d| d == 0.0));
    }

    #[test]
    fn lidar_like_rings_match_brute_force() {
        // Rings of points at growing range: dense near the sensor, sparse far away, like a scan.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let ring = |rng: &mut ChaCha8Rng, n: usize| -> Vec<Point> {
            (0..n)
                .map(|_| {
                    let r = 3.0 + 60.0 * rng.random::<f32>().powi(2);
                    let a = rng.random_range(0.0..std::f32::consts::TAU);
                    [
                        r * a.cos(),
                        r * a.sin(),
                        -1.7 + rng.random_range(-0.05..0.05),
                    ]
                })
                .collect()
        };
        let a = ring(&mut rng, 4000);
        let b = ring(&mut rng, 2500);
        let both = chamfer_distances(&a, &b).unwrap();
        assert_close(&both.a_to_b, &brute_force(&a, &b));
        assert_close(&both.b_to_a, &brute_force(&b, &a));
    }

    #[test]
    fn rejects_empty_and_non_finite_clouds() {
        let good = vec![[0.0f32, 0.0, 0.0]];
        assert!(
            chamfer(&[], &good)
                .unwrap_err()
                .to_string()
                .contains("empty")
        );
        let bad = vec![[0.0f32, f32::NAN, 0.0]];
        let message = chamfer(&good, &bad).unwrap_err().to_string();
        assert!(message.contains("point 0"), "{message}");
        assert!(nearest_distances(&good, &[[f32::INFINITY, 0.0, 0.0]]).is_err());
        assert!(NeighbourIndex::new(&[[2.0e15, 0.0, 0.0]]).is_err());
    }
}
