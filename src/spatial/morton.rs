//! The Morton-order radix-tree index behind every exact nearest-neighbour *distance* query.
//!
//! A straightforward k-d tree (kiddo `ImmutableKdTree` + `query_batch`) spends most of its time
//! descending from the root for every query and building a median-split tree. Completion metrics
//! always query one whole cloud against another, so this index exploits spatial coherence instead:
//!
//! * **Build = a sort.** Points are quantised to 16 bits per axis over the cloud's bounding cube and
//!   radix-sorted by Morton (Z-order) code. The tree is the binary radix tree of the sorted codes:
//!   a node splits where the highest differing code bit flips, so every node is an octree-aligned
//!   region and its tight bounding box is compact. No median selection, no per-level passes.
//! * **Queries in blocks.** The query cloud gets the same index, and each of its leaves (at most
//!   16 points, close together) is searched as one block: a single traversal of the target tree,
//!   pruned by the distance between the block's box and each node's box against the block's
//!   worst best-so-far, and a 16-lane kernel that scans a target leaf for all queries at once
//!   (compiled for AVX2 when the CPU has it). A target leaf is scanned only if its box is nearer
//!   than the best-so-far of at least one lane.
//! * **Warm start.** Blocks are taken in Morton order, so each block first scans the target leaf
//!   that held the previous block's last answer; the traversal starts with a tight bound.
//! * **Both directions share the work.** [`chamfer_distances`] builds one index per cloud (the two
//!   builds run in parallel) and each index serves as the query order of the other direction.
//!
//! Exactness: squared distances are computed in `f32` from the stored `f32` coordinates, and a box
//! is pruned only when its computed distance is not smaller than the best computed point distance
//! of every query it could serve.
//! IEEE rounding is monotone, so a box's computed distance never exceeds the computed distance of
//! a point inside it; the result is exactly the minimum over all points of the computed `f32`
//! squared distance, whatever the traversal order (so results do not depend on thread count).
//! The found neighbour's distance is then recomputed in `f64`, which makes the value agree with
//! `f64` reference implementations (Open3D, scipy) to rounding in all but exact near-ties.

use rayon::prelude::*;

use super::{Neighbour, bounds, radix};
use crate::geometry::Point;

/// Points per leaf at most, and lanes of a query block. On the real 124k-point scans 16 was
/// fastest: 8 and 12 were 40% and 15% slower, 24 and 32 no faster.
const LEAF_SIZE: usize = 16;

/// Quantisation bits per axis of the Morton code (48-bit codes, four 12-bit radix passes).
/// Only the tree's shape depends on it, never the results.
const MORTON_BITS: u32 = 16;

/// Query leaves per parallel task. Each task restarts its warm start, so this trades scheduling
/// granularity against one cold search per task.
const LEAVES_PER_TASK: usize = 128;

/// A node of the radix tree. Internal nodes have `count == 0` and their children at `first` and
/// `first + 1`; leaves hold points `first..first + count` of the index's sorted arrays.
#[derive(Debug, Clone, Copy, Default)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    first: u32,
    count: u32,
}

/// A cloud sorted in Morton order with a radix tree over it, for exact nearest-neighbour queries.
#[derive(Debug, Clone)]
pub struct NeighbourIndex {
    /// Coordinates in Morton order, one array per axis so that leaf scans vectorise.
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    /// `order[k]` is the index in the input cloud of sorted point `k`.
    order: Vec<u32>,
    nodes: Vec<Node>,
    /// The leaf nodes in the order of the points they hold.
    leaves: Vec<u32>,
}

impl NeighbourIndex {
    /// Builds the index of `cloud`. Errors on an empty cloud, on non-finite coordinates and on
    /// coordinates beyond [`super::MAX_COORDINATE`], naming the first offending point.
    pub fn new(cloud: &[Point]) -> crate::Result<Self> {
        super::validate_cloud(cloud, "cloud")?;
        Ok(Self::build(cloud))
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Always false: an index is never built over an empty cloud.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The builder for an already validated, non-empty cloud.
    pub(crate) fn build(cloud: &[Point]) -> Self {
        let (lo, hi) = bounds(cloud);
        let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max);
        let cells = ((1u32 << MORTON_BITS) - 1) as f32;
        // The scale maps the bounding cube onto the quantisation grid; a single repeated point
        // (extent 0) gets scale 0 and code 0, which the count split below handles.
        let scale = if extent > 0.0 { cells / extent } else { 0.0 };
        let mut keyed: Vec<(u64, u32)> = cloud
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = |a: usize| (((p[a] - lo[a]) * scale) as u32).min(cells as u32);
                (morton_code(q(0), q(1), q(2)), i as u32)
            })
            .collect();
        radix::sort_by_key(&mut keyed, 3 * MORTON_BITS, |&(code, _)| code);

        let n = cloud.len();
        let mut index = NeighbourIndex {
            xs: Vec::with_capacity(n),
            ys: Vec::with_capacity(n),
            zs: Vec::with_capacity(n),
            order: Vec::with_capacity(n),
            nodes: Vec::with_capacity(2 * n / LEAF_SIZE * 2 + 1),
            leaves: Vec::with_capacity(n / LEAF_SIZE * 2 + 1),
        };
        for &(_, i) in &keyed {
            let p = cloud[i as usize];
            index.xs.push(p[0]);
            index.ys.push(p[1]);
            index.zs.push(p[2]);
            index.order.push(i);
        }
        let codes: Vec<u64> = keyed.iter().map(|&(c, _)| c).collect();
        index.nodes.push(Node::default());
        index.build_node(0, 0, n, &codes);
        index
    }

    /// Fills node `node` for sorted points `start..end` and returns its bounding box.
    fn build_node(
        &mut self,
        node: usize,
        start: usize,
        end: usize,
        codes: &[u64],
    ) -> ([f32; 3], [f32; 3]) {
        if end - start <= LEAF_SIZE {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            for k in start..end {
                let p = [self.xs[k], self.ys[k], self.zs[k]];
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
            self.nodes[node] = Node {
                lo,
                hi,
                first: start as u32,
                count: (end - start) as u32,
            };
            self.leaves.push(node as u32);
            return (lo, hi);
        }
        let split = split_point(&codes[start..end]) + start;
        let left = self.nodes.len();
        self.nodes.push(Node::default());
        self.nodes.push(Node::default());
        let (llo, lhi) = self.build_node(left, start, split, codes);
        let (rlo, rhi) = self.build_node(left + 1, split, end, codes);
        let lo = [llo[0].min(rlo[0]), llo[1].min(rlo[1]), llo[2].min(rlo[2])];
        let hi = [lhi[0].max(rhi[0]), lhi[1].max(rhi[1]), lhi[2].max(rhi[2])];
        self.nodes[node] = Node {
            lo,
            hi,
            first: left as u32,
            count: 0,
        };
        (lo, hi)
    }

    /// The x, y and z coordinates of the points of leaf `leaf_id`.
    #[inline(always)]
    fn leaf_coordinates(&self, leaf_id: u32) -> (&[f32], &[f32], &[f32]) {
        let leaf = &self.nodes[leaf_id as usize];
        let range = leaf.first as usize..(leaf.first + leaf.count) as usize;
        (
            &self.xs[range.clone()],
            &self.ys[range.clone()],
            &self.zs[range],
        )
    }

    /// Lowers the block's best squared distances with the points of leaf `leaf_id`: a 16-lane
    /// kernel over the block's queries, which the compiler vectorises.
    // The lanes index four arrays in lockstep; plain indices keep the vectorised loop obvious.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn scan_leaf<const LANES: usize>(&self, block: &mut QueryBlock, leaf_id: u32) {
        let (xs, ys, zs) = self.leaf_coordinates(leaf_id);
        let mut lowest = block.best;
        for ((&x, &y), &z) in xs.iter().zip(ys).zip(zs) {
            for i in 0..LANES {
                let (dx, dy, dz) = (block.x[i] - x, block.y[i] - y, block.z[i] - z);
                let d = dx * dx + dy * dy + dz * dz;
                lowest[i] = if d < lowest[i] { d } else { lowest[i] };
            }
        }
        for i in 0..LANES {
            if lowest[i] < block.best[i] {
                block.best[i] = lowest[i];
                block.best_leaf[i] = leaf_id;
            }
        }
    }

    /// The position in the sorted arrays of the point of leaf `leaf_id` with the smallest
    /// computed `f32` squared distance to `q` (the first such in the leaf), and that distance:
    /// the search's answer, which the distance and the nearest-point queries both read.
    #[inline(always)]
    fn leaf_best(&self, q: Point, leaf_id: u32) -> (usize, f32) {
        let first = self.nodes[leaf_id as usize].first as usize;
        let (xs, ys, zs) = self.leaf_coordinates(leaf_id);
        let mut best = f32::INFINITY;
        let mut best_k = 0;
        for (k, ((&x, &y), &z)) in xs.iter().zip(ys).zip(zs).enumerate() {
            let (dx, dy, dz) = (q[0] - x, q[1] - y, q[2] - z);
            let d = dx * dx + dy * dy + dz * dz;
            if d < best {
                best = d;
                best_k = k;
            }
        }
        (first + best_k, best)
    }

    /// The `f64` distance from `q` to the search's answer in leaf `leaf_id`, measured again in
    /// `f64`.
    #[inline(always)]
    fn leaf_min_f64(&self, q: Point, leaf_id: u32) -> f64 {
        let (k, _) = self.leaf_best(q, leaf_id);
        let (dx, dy, dz) = (
            self.xs[k] as f64 - q[0] as f64,
            self.ys[k] as f64 - q[1] as f64,
            self.zs[k] as f64 - q[2] as f64,
        );
        (dx * dx + dy * dy + dz * dz).sqrt()
    }

    /// Exact nearest-neighbour search for every query of `block` (whose box is `lo..hi`). `warm`
    /// is a leaf likely to be near (the previous block's answer), scanned first for a bound.
    #[inline(always)]
    fn search_block<const LANES: usize>(
        &self,
        block: &mut QueryBlock,
        lo: [f32; 3],
        hi: [f32; 3],
        warm: u32,
        stack: &mut Vec<(u32, f32)>,
    ) {
        block.best = [f32::INFINITY; LEAF_SIZE];
        block.best_leaf = [u32::MAX; LEAF_SIZE];
        if (warm as usize) < self.nodes.len() {
            self.scan_leaf::<LANES>(block, warm);
        }
        let mut bound = block.bound::<LANES>();
        stack.clear();
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            if n.count > 0 {
                if node != warm && block.can_improve::<LANES>(n) {
                    self.scan_leaf::<LANES>(block, node);
                    bound = block.bound::<LANES>();
                }
            } else {
                let (l, r) = (n.first, n.first + 1);
                let dl = box_box_distance2(lo, hi, &self.nodes[l as usize]);
                let dr = box_box_distance2(lo, hi, &self.nodes[r as usize]);
                let (near, dn, far, df) = if dl <= dr {
                    (l, dl, r, dr)
                } else {
                    (r, dr, l, dl)
                };
                if df < bound {
                    stack.push((far, df));
                }
                if dn < bound {
                    node = near;
                    continue;
                }
            }
            // Next pending subtree that can still hold something nearer for some query.
            loop {
                match stack.pop() {
                    None => return,
                    Some((candidate, d)) if d < bound => {
                        node = candidate;
                        break;
                    }
                    Some(_) => {}
                }
            }
        }
    }

    /// [`Self::search_runs`] compiled for AVX2: the 16-lane kernels become two 8-lane vectors
    /// instead of four 4-lane ones. Same results bit for bit (no fused multiply-add).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn search_runs_avx2<O, F: Fn(&Self, Point, u32) -> O>(
        &self,
        queries: &Queries,
        runs: &[Node],
        slots: &mut [O],
        answer: &F,
    ) {
        self.search_runs(queries, runs, slots, answer);
    }

    /// Searches the query runs `runs` (consecutive, close together) and writes `answer(query,
    /// leaf of its nearest point)` for each of their queries to `slots`, which covers exactly
    /// their queries. Each block starts from the leaf that held the previous block's last answer.
    #[inline(always)]
    fn search_runs<O, F: Fn(&Self, Point, u32) -> O>(
        &self,
        queries: &Queries,
        runs: &[Node],
        slots: &mut [O],
        answer: &F,
    ) {
        let mut block = QueryBlock::default();
        let mut stack = Vec::with_capacity(128);
        let mut warm = u32::MAX;
        let mut offset = 0;
        for run in runs {
            let first = run.first as usize;
            let count = run.count as usize;
            for i in 0..LEAF_SIZE {
                // Padding lanes repeat the first query so that they never loosen the bound.
                let k = first + if i < count { i } else { 0 };
                block.x[i] = queries.xs[k];
                block.y[i] = queries.ys[k];
                block.z[i] = queries.zs[k];
            }
            // Half-empty runs take the 8-lane kernel: half the work for a third of them.
            if count <= LEAF_SIZE / 2 {
                self.search_block::<{ LEAF_SIZE / 2 }>(
                    &mut block, run.lo, run.hi, warm, &mut stack,
                );
            } else {
                self.search_block::<LEAF_SIZE>(&mut block, run.lo, run.hi, warm, &mut stack);
            }
            for i in 0..count {
                let q = [block.x[i], block.y[i], block.z[i]];
                slots[offset + i] = answer(self, q, block.best_leaf[i]);
            }
            warm = block.best_leaf[count - 1];
            offset += count;
        }
    }

    /// `answer(query, leaf of its nearest point)` for every query, in the order of the runs:
    /// one block search per run, in parallel over tasks of consecutive runs.
    fn search_all<O, F>(&self, queries: &Queries, answer: F) -> Vec<O>
    where
        O: Copy + Default + Send,
        F: Fn(&Self, Point, u32) -> O + Sync,
    {
        let mut out = vec![O::default(); queries.xs.len()];
        // Split the output into the contiguous runs of queries each task covers.
        let mut tasks = Vec::new();
        let mut rest: &mut [O] = &mut out;
        for runs in queries.runs.chunks(LEAVES_PER_TASK) {
            let count: usize = runs.iter().map(|r| r.count as usize).sum();
            let (head, tail) = rest.split_at_mut(count);
            tasks.push((runs, head));
            rest = tail;
        }
        tasks.into_par_iter().for_each(|(runs, slots)| {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                unsafe { self.search_runs_avx2(queries, runs, slots, &answer) };
                return;
            }
            self.search_runs(queries, runs, slots, &answer);
        });
        out
    }

    /// Nearest-neighbour distances in `self` of the points of `queries`, in the sorted order of
    /// `queries`: one block search per leaf of `queries`.
    pub(crate) fn distances_in_query_order(&self, queries: &NeighbourIndex) -> Vec<f64> {
        self.search_all(&Queries::of_index(queries), |index, q, leaf| {
            index.leaf_min_f64(q, leaf)
        })
    }

    /// Nearest-neighbour distance in `self` of every point of `queries`, in the input order of
    /// the cloud `queries` was built from.
    pub fn distances_from(&self, queries: &NeighbourIndex) -> Vec<f64> {
        let sorted = self.distances_in_query_order(queries);
        let mut out = vec![0.0f64; queries.len()];
        for (d, &i) in sorted.iter().zip(&queries.order) {
            out[i as usize] = *d;
        }
        out
    }

    /// The nearest point of `self` to each query (its index in the cloud `self` was built
    /// from, and the squared distance), in the order of `queries`.
    ///
    /// The queries are searched in blocks of consecutive ones, so an order that keeps near
    /// queries together (voxels in Morton order) makes this fast; the answers do not depend on
    /// it. Among points at exactly the same computed distance, the one returned depends only on
    /// the two clouds and the order of `queries`.
    pub fn nearest_of_sequence(&self, queries: &[Point]) -> Vec<Neighbour> {
        self.search_all(&Queries::of_sequence(queries), |index, q, leaf| {
            index.leaf_nearest(q, leaf)
        })
    }

    /// [`Self::nearest_of_sequence`] for queries in any order: they are sorted into Morton
    /// order (an index of their own) first, and the answers put back in their order.
    pub fn nearest_all(&self, queries: &[Point]) -> Vec<Neighbour> {
        if queries.is_empty() {
            return Vec::new();
        }
        let sorted = NeighbourIndex::build(queries);
        let found = self.search_all(&Queries::of_index(&sorted), |index, q, leaf| {
            index.leaf_nearest(q, leaf)
        });
        let mut out = vec![Neighbour::default(); queries.len()];
        for (n, &i) in found.iter().zip(&sorted.order) {
            out[i as usize] = *n;
        }
        out
    }

    /// The search's answer in leaf `leaf_id` as a neighbour: its index in the input cloud and
    /// its squared distance.
    #[inline(always)]
    fn leaf_nearest(&self, q: Point, leaf_id: u32) -> Neighbour {
        let (k, distance_squared) = self.leaf_best(q, leaf_id);
        Neighbour {
            index: self.order[k] as usize,
            distance_squared,
        }
    }
}

/// The queries of one search, structure of arrays, in runs of at most [`LEAF_SIZE`] near
/// each other (as [`Node`]s: their box and their range of the arrays).
struct Queries<'a> {
    xs: std::borrow::Cow<'a, [f32]>,
    ys: std::borrow::Cow<'a, [f32]>,
    zs: std::borrow::Cow<'a, [f32]>,
    runs: Vec<Node>,
}

impl<'a> Queries<'a> {
    /// The points of an index, in its sorted order, one run per leaf.
    fn of_index(index: &'a NeighbourIndex) -> Self {
        Self {
            xs: (&index.xs[..]).into(),
            ys: (&index.ys[..]).into(),
            zs: (&index.zs[..]).into(),
            runs: index
                .leaves
                .iter()
                .map(|&l| index.nodes[l as usize])
                .collect(),
        }
    }

    /// `points` in their own order, runs of [`LEAF_SIZE`] consecutive points.
    fn of_sequence(points: &[Point]) -> Self {
        let runs = points
            .chunks(LEAF_SIZE)
            .enumerate()
            .map(|(c, chunk)| {
                let (lo, hi) = bounds(chunk);
                Node {
                    lo,
                    hi,
                    first: (c * LEAF_SIZE) as u32,
                    count: chunk.len() as u32,
                }
            })
            .collect();
        let axis = |a: usize| points.iter().map(|p| p[a]).collect::<Vec<f32>>().into();
        Self {
            xs: axis(0),
            ys: axis(1),
            zs: axis(2),
            runs,
        }
    }
}

/// The queries of one run, padded to [`LEAF_SIZE`] lanes, with the best
/// squared distance found so far and the leaf it came from.
#[derive(Debug, Clone, Copy)]
struct QueryBlock {
    x: [f32; LEAF_SIZE],
    y: [f32; LEAF_SIZE],
    z: [f32; LEAF_SIZE],
    best: [f32; LEAF_SIZE],
    best_leaf: [u32; LEAF_SIZE],
}

impl Default for QueryBlock {
    fn default() -> Self {
        Self {
            x: [0.0; LEAF_SIZE],
            y: [0.0; LEAF_SIZE],
            z: [0.0; LEAF_SIZE],
            best: [f32::INFINITY; LEAF_SIZE],
            best_leaf: [u32::MAX; LEAF_SIZE],
        }
    }
}

impl QueryBlock {
    /// The largest best distance of the block: a subtree farther than this from the block's box
    /// cannot improve any of its queries.
    #[inline(always)]
    fn bound<const LANES: usize>(&self) -> f32 {
        self.best[..LANES]
            .iter()
            .fold(0.0f32, |m, &d| if d > m { d } else { m })
    }

    /// Whether the box of `node` is nearer to some query than that query's best so far. The
    /// block's bound prunes by the block's box; this per-lane test skips most leaves the bound
    /// lets through, at the cost of one box distance per lane instead of one per point.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn can_improve<const LANES: usize>(&self, node: &Node) -> bool {
        let mut d = [0.0f32; LANES];
        for (axis, q) in [&self.x, &self.y, &self.z].into_iter().enumerate() {
            let (lo, hi) = (node.lo[axis], node.hi[axis]);
            for i in 0..LANES {
                let (below, above) = (lo - q[i], q[i] - hi);
                let t = if below > above { below } else { above };
                let t = if t > 0.0 { t } else { 0.0 };
                d[i] += t * t;
            }
        }
        let mut any = false;
        for i in 0..LANES {
            any |= d[i] < self.best[i];
        }
        any
    }
}

/// Squared distance between the box `lo..hi` and the box of `node` (0 where they overlap).
#[inline(always)]
fn box_box_distance2(lo: [f32; 3], hi: [f32; 3], node: &Node) -> f32 {
    let mut d = 0.0f32;
    for a in 0..3 {
        // The gap between the intervals, or 0 where they overlap (both differences <= 0).
        let (above, below) = (node.lo[a] - hi[a], lo[a] - node.hi[a]);
        let t = if above > below { above } else { below };
        let t = if t > 0.0 { t } else { 0.0 };
        d += t * t;
    }
    d
}

/// Index within `codes` (sorted, at least two) where the node splits: where the highest bit
/// that differs between the first and last code flips, or the middle when all codes are equal.
fn split_point(codes: &[u64]) -> usize {
    let (first, last) = (codes[0], codes[codes.len() - 1]);
    if first == last {
        return codes.len() / 2;
    }
    let bit = 63 - (first ^ last).leading_zeros();
    codes.partition_point(|c| (c >> bit) & 1 == 0)
}

/// Interleaves the low 16 bits of three coordinates into a 48-bit Morton code.
pub(crate) fn morton_code(x: u32, y: u32, z: u32) -> u64 {
    fn spread(v: u32) -> u64 {
        let mut v = (v as u64) & 0xffff;
        v = (v | (v << 16)) & 0x0000_ff00_00ff;
        v = (v | (v << 8)) & 0x00f0_0f00_f00f;
        v = (v | (v << 4)) & 0x0c30_c30c_30c3;
        v = (v | (v << 2)) & 0x2492_4924_9249;
        v
    }
    spread(x) | (spread(y) << 1) | (spread(z) << 2)
}

#[cfg(test)]
mod tests;
