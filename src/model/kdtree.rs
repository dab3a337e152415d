//! Exact nearest and k-nearest neighbours in one cloud, for distillation's structural loss: the
//! nearest ground-truth point of every student point, the nearest student point of every key
//! point, and the K = 180 neighbourhoods whose covariance gives a point's curvature.
//!
//! A bucketed k-d tree split at the median of the widest axis. It lives in `model/` rather than
//! reusing the metrics index so that the model module stays self-contained (it only needs a few
//! hundred thousand queries a step, where the simple tree is fast enough).

use std::collections::BinaryHeap;

use rayon::prelude::*;

use crate::geometry::Point;

/// Points per leaf at most.
const LEAF_SIZE: usize = 16;

#[derive(Debug, Clone, Copy)]
enum Node {
    /// Sorted points `start..end`.
    Leaf { start: u32, end: u32 },
    /// Points with `p[axis] <= value` are under `left`, those with `p[axis] >= value` under
    /// `right` (equal coordinates may be on either side, which the search allows for).
    Split {
        axis: u8,
        value: f32,
        left: u32,
        right: u32,
    },
}

/// A neighbour found by a query: index into the cloud the tree was built from, and squared
/// distance in metres².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance_squared: f32,
}

/// A k-d tree over a cloud. Ties in distance go to the lower index, so results do not depend on
/// the tree's shape or the thread count.
#[derive(Debug, Clone)]
pub struct KdTree {
    /// The cloud in tree order.
    sorted: Vec<Point>,
    /// `order[k]`: index in the input cloud of sorted point `k`.
    order: Vec<u32>,
    nodes: Vec<Node>,
}

/// A heap entry ordered by (distance, index): the heap's top is the worst neighbour kept.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate(f32, u32);

impl Eq for Candidate {}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

fn distance_squared(a: Point, b: Point) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

impl KdTree {
    /// Builds the tree. Non-finite points are kept but never returned as neighbours of a finite
    /// query (their distance is not finite).
    pub fn new(cloud: &[Point]) -> Self {
        let mut order: Vec<u32> = (0..cloud.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * cloud.len() / LEAF_SIZE + 1);
        if !cloud.is_empty() {
            build(cloud, &mut order, 0, &mut nodes);
        }
        let sorted = order.iter().map(|&i| cloud[i as usize]).collect();
        Self {
            sorted,
            order,
            nodes,
        }
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The nearest point to `query`; `None` for an empty tree.
    pub fn nearest(&self, query: Point) -> Option<Neighbour> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best = Candidate(f32::INFINITY, u32::MAX);
        self.search_nearest(0, query, &mut best);
        (best.1 != u32::MAX).then_some(Neighbour {
            index: best.1 as usize,
            distance_squared: best.0,
        })
    }

    /// The nearest point of every query, in parallel; `None` entries only for an empty tree.
    pub fn nearest_all(&self, queries: &[Point]) -> Vec<Option<Neighbour>> {
        queries.par_iter().map(|&q| self.nearest(q)).collect()
    }

    /// The `k` nearest points to `query`, nearest first (fewer when the cloud is smaller).
    pub fn k_nearest(&self, query: Point, k: usize) -> Vec<Neighbour> {
        let mut heap = BinaryHeap::with_capacity(k + 1);
        if k > 0 && !self.nodes.is_empty() {
            self.search_k(0, query, k, &mut heap);
        }
        heap.into_sorted_vec()
            .into_iter()
            .map(|c| Neighbour {
                index: c.1 as usize,
                distance_squared: c.0,
            })
            .collect()
    }

    fn search_nearest(&self, node: usize, q: Point, best: &mut Candidate) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                for k in start as usize..end as usize {
                    let c = Candidate(distance_squared(self.sorted[k], q), self.order[k]);
                    if c < *best {
                        *best = c;
                    }
                }
            }
            Node::Split {
                axis,
                value,
                left,
                right,
            } => {
                let diff = q[axis as usize] - value;
                let (near, far) = if diff < 0.0 {
                    (left, right)
                } else {
                    (right, left)
                };
                self.search_nearest(near as usize, q, best);
                // `<=` so that an equally distant point with a lower index is still found.
                if diff * diff <= best.0 {
                    self.search_nearest(far as usize, q, best);
                }
            }
        }
    }

    fn search_k(&self, node: usize, q: Point, k: usize, heap: &mut BinaryHeap<Candidate>) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                for s in start as usize..end as usize {
                    let c = Candidate(distance_squared(self.sorted[s], q), self.order[s]);
                    if !c.0.is_finite() {
                        continue;
                    }
                    if heap.len() < k {
                        heap.push(c);
                    } else if heap.peek().is_some_and(|top| c < *top) {
                        heap.pop();
                        heap.push(c);
                    }
                }
            }
            Node::Split {
                axis,
                value,
                left,
                right,
            } => {
                let diff = q[axis as usize] - value;
                let (near, far) = if diff < 0.0 {
                    (left, right)
                } else {
                    (right, left)
                };
                self.search_k(near as usize, q, k, heap);
                let bound = if heap.len() < k {
                    f32::INFINITY
                } else {
                    heap.peek().map_or(f32::INFINITY, |top| top.0)
                };
                if diff * diff <= bound {
                    self.search_k(far as usize, q, k, heap);
                }
            }
        }
    }
}

/// Builds the subtree of `order` (a slice of the whole order starting at `offset`) and returns
/// its node index.
fn build(cloud: &[Point], order: &mut [u32], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let id = nodes.len() as u32;
    if order.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf {
            start: offset as u32,
            end: (offset + order.len()) as u32,
        });
        return id;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for &i in order.iter() {
        let p = cloud[i as usize];
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| {
        cloud[a as usize][axis].total_cmp(&cloud[b as usize][axis])
    });
    let value = cloud[order[mid] as usize][axis];
    // Reserve this node, then fill in the children.
    nodes.push(Node::Leaf { start: 0, end: 0 });
    let (left_order, right_order) = order.split_at_mut(mid);
    let left = build(cloud, left_order, offset, nodes);
    let right = build(cloud, right_order, offset + mid, nodes);
    nodes[id as usize] = Node::Split {
        axis: axis as u8,
        value,
        left,
        right,
    };
    id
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

    fn brute_force(cloud: &[Point], q: Point, k: usize) -> Vec<Neighbour> {
        let mut all: Vec<Candidate> = cloud
            .iter()
            .enumerate()
            .map(|(i, &p)| Candidate(distance_squared(p, q), i as u32))
            .collect();
        all.sort();
        all.truncate(k);
        all.into_iter()
            .map(|c| Neighbour {
                index: c.1 as usize,
                distance_squared: c.0,
            })
            .collect()
    }

    #[test]
    fn nearest_and_k_nearest_match_brute_force_including_ties() {
        let cloud = random_cloud(3000, 1);
        let tree = KdTree::new(&cloud);
        assert_eq!(tree.len(), cloud.len());
        let queries = random_cloud(300, 2);
        for (i, &q) in queries.iter().enumerate() {
            let k = [1, 7, 180][i % 3];
            assert_eq!(
                tree.k_nearest(q, k),
                brute_force(&cloud, q, k),
                "query {q:?}"
            );
            assert_eq!(tree.nearest(q), brute_force(&cloud, q, 1).first().copied());
        }
        let all = tree.nearest_all(&queries);
        assert_eq!(all[5], tree.nearest(queries[5]));
    }

    #[test]
    fn small_and_empty_clouds() {
        let empty = KdTree::new(&[]);
        assert!(empty.is_empty());
        assert_eq!(empty.nearest([0.0; 3]), None);
        assert!(empty.k_nearest([0.0; 3], 5).is_empty());
        let cloud = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 0.0, 0.0]];
        let tree = KdTree::new(&cloud);
        let found = tree.k_nearest([0.9, 0.0, 0.0], 10);
        assert_eq!(
            found.iter().map(|n| n.index).collect::<Vec<_>>(),
            vec![1, 0, 2]
        );
    }
}
