//! Exact nearest and k-nearest neighbours *with indices* in one cloud, for the model: the UNet's
//! condition lookup (nearest condition voxel and nearest scan point of every noisy point),
//! distillation's structural loss (nearest ground-truth point of every student point, the
//! K = 180 neighbourhoods whose covariance gives a point's curvature) and the refiner's Chamfer
//! loss and scan context.
//!
//! A thin layer over kiddo's `ImmutableKdTree` that gives the indices and squared distances the
//! model needs, and keeps the cloud so that a caller can read the neighbour's coordinates.
//! [`super::NeighbourIndex`] is faster for whole-cloud distances but has no k-NN query.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::geometry::Point;

/// A neighbour found by a query: index into the cloud the tree was built from, and squared
/// distance in metres².
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance_squared: f32,
}

/// A k-d tree over a finite cloud. Queries are exact; among points at exactly the same
/// distance, which one is returned depends only on the cloud, so results are reproducible.
#[derive(Debug)]
pub struct KdTree {
    /// `None` for an empty cloud (kiddo needs at least one point).
    tree: Option<ImmutableKdTree<f32, 3>>,
    points: Vec<Point>,
}

impl KdTree {
    /// # Panics
    /// For a cloud of more than `u32::MAX` points (kiddo's item index is a u32); scenes here
    /// have a few hundred thousand.
    pub fn new(cloud: &[Point]) -> Self {
        let tree = (!cloud.is_empty()).then(|| {
            ImmutableKdTree::new_from_slice(cloud)
                .unwrap_or_else(|e| panic!("k-d tree over {} points: {e:?}", cloud.len()))
        });
        Self {
            tree,
            points: cloud.to_vec(),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The cloud the tree was built from, in its input order (what [`Neighbour::index`] indexes).
    pub fn points(&self) -> &[Point] {
        &self.points
    }

    /// The nearest point to `query`; `None` for an empty tree.
    pub fn nearest(&self, query: Point) -> Option<Neighbour> {
        let found = self
            .tree
            .as_ref()?
            .query(&query)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        Some(Neighbour {
            index: found.item as usize,
            distance_squared: found.distance,
        })
    }

    /// The nearest point of every query (a parallel batch); all `None` for an empty tree.
    pub fn nearest_all(&self, queries: &[Point]) -> Vec<Option<Neighbour>> {
        let Some(tree) = &self.tree else {
            return vec![None; queries.len()];
        };
        tree.query_batch(queries)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute()
            .iter()
            .map(|found| {
                Some(Neighbour {
                    index: found.item as usize,
                    distance_squared: found.distance,
                })
            })
            .collect()
    }

    /// The `k` nearest points to `query`, nearest first (fewer when the cloud is smaller).
    pub fn k_nearest(&self, query: Point, k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (&self.tree, NonZero::new(k.min(self.len()))) else {
            return Vec::new();
        };
        tree.query(&query)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|found| Neighbour {
                index: found.item as usize,
                distance_squared: found.distance,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_cloud(n: usize, seed: u64) -> Vec<Point> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                // Quantised so that exact distance ties occur.
                [
                    (rng.random_range(-40..40) as f32) * 0.25,
                    (rng.random_range(-40..40) as f32) * 0.25,
                    (rng.random_range(-8..8) as f32) * 0.25,
                ]
            })
            .collect()
    }

    fn distance_squared(a: Point, b: Point) -> f32 {
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
    }

    /// The k smallest squared distances, sorted.
    fn brute_force(cloud: &[Point], q: Point, k: usize) -> Vec<f32> {
        let mut all: Vec<f32> = cloud.iter().map(|&p| distance_squared(p, q)).collect();
        all.sort_by(f32::total_cmp);
        all.truncate(k);
        all
    }

    /// Ties may go to any of the tied points, so compare distances, and check that every
    /// index is distinct and really at the distance reported.
    fn check(cloud: &[Point], q: Point, found: &[Neighbour], expected: &[f32]) {
        let distances: Vec<f32> = found.iter().map(|n| n.distance_squared).collect();
        assert_eq!(distances, expected, "query {q:?}");
        let mut indices: Vec<usize> = found.iter().map(|n| n.index).collect();
        for n in found {
            assert_eq!(distance_squared(cloud[n.index], q), n.distance_squared);
        }
        indices.sort_unstable();
        indices.dedup();
        assert_eq!(indices.len(), found.len(), "distinct neighbours");
    }

    #[test]
    fn nearest_and_k_nearest_match_brute_force_including_ties() {
        let cloud = random_cloud(3000, 1);
        let tree = KdTree::new(&cloud);
        assert_eq!(tree.len(), cloud.len());
        let queries = random_cloud(300, 2);
        let all = tree.nearest_all(&queries);
        for (i, &q) in queries.iter().enumerate() {
            let k = [1, 7, 180][i % 3];
            check(&cloud, q, &tree.k_nearest(q, k), &brute_force(&cloud, q, k));
            let nearest = tree.nearest(q).unwrap();
            check(&cloud, q, &[nearest], &brute_force(&cloud, q, 1));
            assert_eq!(all[i], Some(nearest), "batch and single query agree");
        }
    }

    #[test]
    fn small_and_empty_clouds() {
        let empty = KdTree::new(&[]);
        assert!(empty.is_empty());
        assert_eq!(empty.nearest([0.0; 3]), None);
        assert_eq!(empty.nearest_all(&[[0.0; 3]]), vec![None]);
        assert!(empty.k_nearest([0.0; 3], 5).is_empty());
        let cloud = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 0.0, 0.0]];
        let tree = KdTree::new(&cloud);
        let found = tree.k_nearest([0.9, 0.0, 0.0], 10);
        assert_eq!(
            found.iter().map(|n| n.index).collect::<Vec<_>>(),
            vec![1, 0, 2]
        );
        assert!(tree.k_nearest([0.0; 3], 0).is_empty());
    }
}
