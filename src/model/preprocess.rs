//! Turning raw scans and ground truth into model inputs: range crops, farthest point sampling,
//! resampling to a fixed count, and LiDiff's training augmentations.

use rand::Rng;
use rand::seq::index;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::geometry::Point;

use super::config::ModelConfig;

/// Points of the input scan the model conditions on: `min_range < range < max_range`, `z > min_z`.
pub fn crop_scan(scan: &[Point], config: &ModelConfig) -> Vec<Point> {
    crop(scan, Some(config.min_range), config.max_range, config.min_z)
}

/// Ground-truth points the model is trained to produce: `range < max_range`, `z > min_z`.
pub fn crop_ground_truth(ground_truth: &[Point], config: &ModelConfig) -> Vec<Point> {
    crop(ground_truth, None, config.max_range, config.min_z)
}

/// Finite points with `min_range < range < max_range` (no lower bound for `None`) and
/// `z > min_z`.
pub fn crop(cloud: &[Point], min_range: Option<f32>, max_range: f32, min_z: f32) -> Vec<Point> {
    let hi = max_range * max_range;
    cloud
        .iter()
        .copied()
        .filter(|p| {
            let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
            p.iter().all(|v| v.is_finite())
                && min_range.is_none_or(|lo| r2 > lo * lo)
                && r2 < hi
                && p[2] > min_z
        })
        .collect()
}

/// Farthest point sampling: `count` points of `points`, each the farthest from those already
/// chosen, starting from a seeded random point. Returns all points when there are not more
/// than `count`. Spreads the samples evenly over space, unlike a random subset, which keeps the
/// LiDAR's dense near rings and loses the far ones.
///
/// Exact, and faster than a pass over every point per sample: the points are sorted into
/// spatially compact blocks (Morton order), and a block is skipped when the new sample cannot
/// be nearer to any of its points than they already are to the chosen ones (the squared
/// distance from the sample to the block's bounding box is at least the block's largest
/// nearest distance). Float subtraction, squares and sums are monotone, so the box bound holds
/// for the rounded distances too, and the result is the point-by-point algorithm's: ties go to
/// the lowest index, whatever the blocks and threads.
pub fn farthest_point_sample(points: &[Point], count: usize, rng: &mut ChaCha8Rng) -> Vec<Point> {
    let n = points.len();
    if n <= count {
        return points.to_vec();
    }
    if count == 0 {
        return Vec::new();
    }
    let mut current = rng.random_range(0..n);
    // Structure of arrays in Morton order, and squared distances compared as their bit
    // patterns: for non-negative floats the u32 order is the float order, and integer min/max
    // loops vectorise where float reductions would not.
    let order = morton_order(points);
    let xs: Vec<f32> = order.iter().map(|&i| points[i as usize][0]).collect();
    let ys: Vec<f32> = order.iter().map(|&i| points[i as usize][1]).collect();
    let zs: Vec<f32> = order.iter().map(|&i| points[i as usize][2]).collect();
    let mut nearest = vec![f32::INFINITY.to_bits(); n];
    let mut blocks: Vec<Block> = (0..n.div_ceil(BLOCK))
        .map(|b| Block::new(b * BLOCK, ((b + 1) * BLOCK).min(n), &xs, &ys, &zs))
        .collect();
    let mut groups: Vec<Block> = (0..blocks.len().div_ceil(GROUP))
        .map(|g| Block::group(g * GROUP..((g + 1) * GROUP).min(blocks.len()), &blocks))
        .collect();
    let mut chosen = Vec::with_capacity(count);
    let mut lowers = vec![false; blocks.len()];
    let mut touched = Vec::with_capacity(groups.len());
    for _ in 0..count {
        chosen.push(points[current]);
        let c = points[current];
        let mut work = 0;
        lowers.fill(false);
        touched.clear();
        for (g, group) in groups.iter().enumerate() {
            // No block of a group nearer than its farthest point can be lowered: each block's
            // box is at least as far, and its farthest point no farther.
            if box_distance_bits(group, c) >= group.farthest {
                continue;
            }
            let range = group.start..group.end;
            for (block, lower) in blocks[range.clone()].iter().zip(&mut lowers[range]) {
                *lower = box_distance_bits(block, c) < block.farthest;
                work += if *lower { block.end - block.start } else { 0 };
            }
            touched.push(g);
        }
        let lower = |block: &mut Block, near: &mut [u32]| {
            let r = block.start..block.end;
            block.lower(near, &xs[r.clone()], &ys[r.clone()], &zs[r], c);
        };
        // Early samples lower most blocks: split those over the threads; later ones lower a
        // few, where handing work to another thread costs more than doing it.
        if work >= PARALLEL_POINTS {
            blocks
                .iter_mut()
                .zip(nearest.chunks_mut(BLOCK))
                .zip(&lowers)
                .filter(|(_, lower)| **lower)
                .map(|(pair, _)| pair)
                .collect::<Vec<_>>()
                .into_par_iter()
                .for_each(|(block, near)| lower(block, near));
        } else {
            for &g in &touched {
                for b in (groups[g].start..groups[g].end).filter(|&b| lowers[b]) {
                    let near = &mut nearest[b * BLOCK..((b + 1) * BLOCK).min(n)];
                    lower(&mut blocks[b], near);
                }
            }
        }
        for &g in &touched {
            groups[g] = Block::group(groups[g].start..groups[g].end, &blocks);
        }
        match farthest_point(&groups, &blocks, &nearest, &order) {
            Some(i) if (i as usize) < n => current = i as usize,
            _ => break,
        }
    }
    chosen
}

/// Points per block of [`farthest_point_sample`]: small enough that a sample skips most of a
/// scene, large enough that the box tests stay a small part of the work.
const BLOCK: usize = 512;

/// Blocks per group: a sample far from a group's box skips its blocks with one test.
const GROUP: usize = 16;

/// The next sample: the lowest original index among the points at the largest nearest
/// distance. Only the blocks holding that distance are scanned for the index, once per sample,
/// rather than every block each time it is lowered.
fn farthest_point(
    groups: &[Block],
    blocks: &[Block],
    nearest: &[u32],
    order: &[u32],
) -> Option<u32> {
    let far = groups.iter().map(|g| g.farthest).max()?;
    groups
        .iter()
        .filter(|g| g.farthest == far)
        .flat_map(|g| &blocks[g.start..g.end])
        .filter(|b| b.farthest == far)
        .filter_map(|b| {
            let r = b.start..b.end;
            nearest[r.clone()]
                .iter()
                .zip(&order[r])
                .filter(|(d, _)| **d == far)
                .map(|(_, &i)| i)
                .min()
        })
        .min()
}

/// Points to lower in one sample above which the blocks are split over the threads.
const PARALLEL_POINTS: usize = 32_768;

/// A run of Morton-ordered points: their bounding box, and the largest nearest distance
/// among them (bits).
#[derive(Debug, Clone, Copy)]
struct Block {
    start: usize,
    end: usize,
    min: Point,
    max: Point,
    farthest: u32,
}

impl Block {
    fn new(start: usize, end: usize, xs: &[f32], ys: &[f32], zs: &[f32]) -> Self {
        let mut min = [f32::INFINITY; 3];
        let mut max = [f32::NEG_INFINITY; 3];
        for i in start..end {
            for (a, v) in [xs[i], ys[i], zs[i]].into_iter().enumerate() {
                min[a] = min[a].min(v);
                max[a] = max[a].max(v);
            }
        }
        Self {
            start,
            end,
            min,
            max,
            farthest: f32::INFINITY.to_bits(),
        }
    }

    /// The group of `blocks[range]`: their bounding box, and the farthest point among them
    /// (`start..end` is then the range of blocks).
    fn group(range: std::ops::Range<usize>, blocks: &[Block]) -> Self {
        let members = &blocks[range.clone()];
        let mut min = [f32::INFINITY; 3];
        let mut max = [f32::NEG_INFINITY; 3];
        for b in members {
            for a in 0..3 {
                min[a] = min[a].min(b.min[a]);
                max[a] = max[a].max(b.max[a]);
            }
        }
        Self {
            start: range.start,
            end: range.end,
            min,
            max,
            farthest: members.iter().map(|b| b.farthest).max().unwrap_or(0),
        }
    }

    /// Lowers the block's nearest distances (`near`, its slice) to the sample `c` and
    /// refreshes its farthest distance.
    fn lower(&mut self, near: &mut [u32], xs: &[f32], ys: &[f32], zs: &[f32], c: Point) {
        self.farthest = update(near, xs, ys, zs, c);
    }
}

/// Squared distance (bits) from `c` to the block's box, computed as a point's is, so that no
/// point of the block has a smaller rounded squared distance.
fn box_distance_bits(block: &Block, c: Point) -> u32 {
    let axis = |a: usize| {
        if c[a] < block.min[a] {
            block.min[a] - c[a]
        } else if c[a] > block.max[a] {
            c[a] - block.max[a]
        } else {
            0.0
        }
    };
    let (dx, dy, dz) = (axis(0), axis(1), axis(2));
    (dx * dx + dy * dy + dz * dz).to_bits()
}

/// Indices of `points` in Morton (Z-curve) order of a 2^10 grid over their bounding box; ties
/// in index order, so the order is a function of the points alone.
fn morton_order(points: &[Point]) -> Vec<u32> {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    let scale: [f32; 3] = [0, 1, 2].map(|a| 1023.0 / (max[a] - min[a]).max(f32::MIN_POSITIVE));
    let spread = |v: u32| -> u64 {
        let mut x = v as u64 & 0x3ff;
        x = (x | (x << 16)) & 0x0300_00ff;
        x = (x | (x << 8)) & 0x0300_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        (x | (x << 2)) & 0x0924_9249
    };
    let mut keyed: Vec<u64> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = [0, 1, 2].map(|a| (((p[a] - min[a]) * scale[a]) as u32).min(1023));
            let code = spread(q[0]) | (spread(q[1]) << 1) | (spread(q[2]) << 2);
            (code << 32) | i as u64
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|k| k as u32).collect()
}

/// Lowers each squared distance (as bits) in `nearest` to the distance from `c`; returns the
/// largest. The same arithmetic whichever instruction set runs it (no fused multiply-add), so
/// the samples do not depend on the CPU; AVX-512 or AVX2 where present make it several times
/// faster than the baseline's four lanes.
fn update(nearest: &mut [u32], x: &[f32], y: &[f32], z: &[f32], c: Point) -> u32 {
    #[inline(always)]
    fn body(nearest: &mut [u32], x: &[f32], y: &[f32], z: &[f32], c: Point) -> u32 {
        let n = nearest.len().min(x.len()).min(y.len()).min(z.len());
        let (nearest, x, y, z) = (&mut nearest[..n], &x[..n], &y[..n], &z[..n]);
        let mut farthest = 0u32;
        for i in 0..n {
            let (dx, dy, dz) = (x[i] - c[0], y[i] - c[1], z[i] - c[2]);
            let d2 = (dx * dx + dy * dy + dz * dz).to_bits();
            let d = nearest[i].min(d2);
            nearest[i] = d;
            farthest = farthest.max(d);
        }
        farthest
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx2")]
        fn avx512(n: &mut [u32], x: &[f32], y: &[f32], z: &[f32], c: Point) -> u32 {
            body(n, x, y, z, c)
        }
        #[target_feature(enable = "avx2")]
        fn avx2(n: &mut [u32], x: &[f32], y: &[f32], z: &[f32], c: Point) -> u32 {
            body(n, x, y, z, c)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F was detected on this CPU just above.
            return unsafe { avx512(nearest, x, y, z, c) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected on this CPU just above.
            return unsafe { avx2(nearest, x, y, z, c) };
        }
    }
    body(nearest, x, y, z, c)
}

/// A crop as the diffusion model sees it ([`condition_sample`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionSample {
    /// What the condition encoder sees: `condition_count` farthest-point samples of the crop
    /// (the whole crop when it has no more).
    pub condition: Vec<Point>,
    /// What the scene starts from: the crop's `scan_points` farthest-point sample drawn with
    /// the same generator state.
    pub anchor: Vec<Point>,
}

/// The condition's and the anchor's samples of a crop. When the crop has more points than the
/// condition, the anchor is the condition's first `scan_points`, since a prefix of a
/// farthest-point sample is the smaller sample: it costs nothing. `rng` advances as the
/// condition's sample alone advances it, so a model without a dense condition draws exactly
/// what it drew before dense conditions existed.
pub fn condition_sample(
    cropped: &[Point],
    config: &ModelConfig,
    rng: &mut ChaCha8Rng,
) -> ConditionSample {
    let mut before = rng.clone();
    let condition = farthest_point_sample(cropped, config.condition_count(), rng);
    let anchor = if cropped.len() > config.condition_count() {
        condition[..condition.len().min(config.scan_points)].to_vec()
    } else {
        farthest_point_sample(cropped, config.scan_points, &mut before)
    };
    ConditionSample { condition, anchor }
}

/// Exactly `count` points: a random subset when there are more, otherwise whole copies of the
/// cloud followed by a random subset for the remainder. Empty input gives empty output.
pub fn resample_to_count(points: &[Point], count: usize, rng: &mut ChaCha8Rng) -> Vec<Point> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(count);
    for _ in 0..count / n {
        out.extend_from_slice(points);
    }
    let rest = count - out.len();
    if rest > 0 {
        out.extend(index::sample(rng, n, rest).iter().map(|i| points[i]));
    }
    out
}

/// The scan repeated to `count` points in order (LiDiff's "pseudo-dense" start before noise).
pub fn repeat_to_count(points: &[Point], count: usize) -> Vec<Point> {
    if points.is_empty() {
        return Vec::new();
    }
    points.iter().cycle().take(count).copied().collect()
}

/// One random linear map applied to a scan and its ground truth alike: LiDiff's rotation about
/// z, small rotation perturbation (σ 0.06 rad, clipped at 0.18), scale in [0.95, 1.05] and
/// random flips of x and y.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Augmentation {
    /// Row-major 3×3 matrix, applied as `m · p`.
    pub matrix: [[f32; 3]; 3],
}

impl Augmentation {
    pub fn identity() -> Self {
        Self {
            matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// Draws the four augmentations in a fixed order from `rng`.
    pub fn random(rng: &mut ChaCha8Rng) -> Self {
        let yaw = rng.random_range(0.0..std::f64::consts::TAU);
        let normal = Normal::new(0.0, 0.06).unwrap_or_else(|_| unreachable!("valid sigma"));
        let mut perturb = [0.0f64; 3];
        for angle in &mut perturb {
            let value: f64 = normal.sample(rng);
            *angle = value.clamp(-0.18, 0.18);
        }
        let scale = rng.random_range(0.95..1.05);
        let flip_x = if rng.random_bool(0.5) { -1.0 } else { 1.0 };
        let flip_y = if rng.random_bool(0.5) { -1.0 } else { 1.0 };
        let m = mat_mul(
            &rotation_z(yaw),
            &mat_mul(
                &rotation_z(perturb[2]),
                &mat_mul(&rotation_y(perturb[1]), &rotation_x(perturb[0])),
            ),
        );
        let flips = [flip_x, flip_y, 1.0];
        let mut matrix = [[0.0f32; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                matrix[r][c] = (scale * flips[r] * m[r][c]) as f32;
            }
        }
        Self { matrix }
    }

    pub fn apply(&self, p: Point) -> Point {
        let m = &self.matrix;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2],
        ]
    }

    pub fn apply_all(&self, points: &[Point]) -> Vec<Point> {
        points.iter().map(|&p| self.apply(p)).collect()
    }
}

type Mat3 = [[f64; 3]; 3];

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

fn rotation_x(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rotation_y(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rotation_z(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::Preset;
    use rand::SeedableRng;

    fn brute_force_fps(points: &[Point], count: usize, start: usize) -> Vec<Point> {
        let d2 = |a: Point, b: Point| (0..3).map(|i| (a[i] - b[i]) * (a[i] - b[i])).sum::<f32>();
        let mut chosen = vec![start];
        while chosen.len() < count {
            let next = (0..points.len())
                .max_by(|&i, &j| {
                    let di = chosen
                        .iter()
                        .map(|&c| d2(points[i], points[c]))
                        .fold(f32::INFINITY, f32::min);
                    let dj = chosen
                        .iter()
                        .map(|&c| d2(points[j], points[c]))
                        .fold(f32::INFINITY, f32::min);
                    di.total_cmp(&dj).then(j.cmp(&i))
                })
                .unwrap();
            chosen.push(next);
        }
        chosen.iter().map(|&i| points[i]).collect()
    }

    #[test]
    fn farthest_point_sampling_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points: Vec<Point> = (0..500)
            .map(|_| {
                [
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-1.0..1.0),
                ]
            })
            .collect();
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let start = ChaCha8Rng::seed_from_u64(9).random_range(0..points.len());
        let fast = farthest_point_sample(&points, 40, &mut a);
        assert_eq!(fast, brute_force_fps(&points, 40, start));
    }

    #[test]
    fn farthest_point_sampling_over_many_chunks_with_ties_matches_brute_force() {
        // Quantised coordinates make exact distance ties, across chunk borders too.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let points: Vec<Point> = (0..40_000)
            .map(|_| {
                [
                    rng.random_range(-20..20) as f32,
                    rng.random_range(-20..20) as f32,
                    rng.random_range(-2..2) as f32,
                ]
            })
            .collect();
        let mut a = ChaCha8Rng::seed_from_u64(5);
        let start = ChaCha8Rng::seed_from_u64(5).random_range(0..points.len());
        let fast = farthest_point_sample(&points, 25, &mut a);
        assert_eq!(fast, brute_force_fps(&points, 25, start));
        // A prefix of a larger sample is the smaller one: the anchor of a denser condition
        // (`condition_sample`) is the sample the scene would start from alone.
        let more = farthest_point_sample(&points, 300, &mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(&more[..25], &fast[..]);
    }

    #[test]
    fn resample_repeats_or_subsets_to_the_exact_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let points: Vec<Point> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let more = resample_to_count(&points, 25, &mut rng);
        assert_eq!(more.len(), 25);
        assert_eq!(&more[..10], &points[..]);
        let fewer = resample_to_count(&points, 4, &mut rng);
        assert_eq!(fewer.len(), 4);
        assert!(fewer.iter().all(|p| points.contains(p)));
        assert!(resample_to_count(&[], 4, &mut rng).is_empty());
    }

    #[test]
    fn crops_drop_ego_far_and_low_points() {
        let config = ModelConfig::preset(Preset::Lite);
        let scan = vec![
            [1.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [60.0, 0.0, 0.0],
            [10.0, 0.0, -5.0],
        ];
        assert_eq!(crop_scan(&scan, &config), vec![[10.0, 0.0, 0.0]]);
        assert_eq!(
            crop_ground_truth(&scan, &config),
            vec![[1.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
        );
    }

    #[test]
    fn augmentation_is_a_scaled_rotation_and_seeded() {
        let a = Augmentation::random(&mut ChaCha8Rng::seed_from_u64(5));
        let b = Augmentation::random(&mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(a, b);
        let m = a.matrix;
        // Columns are orthogonal with equal norms in [0.95, 1.05].
        let col = |c: usize| [m[0][c], m[1][c], m[2][c]];
        let dot = |x: [f32; 3], y: [f32; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
        for c in 0..3 {
            let n = dot(col(c), col(c)).sqrt();
            assert!((0.95..=1.05).contains(&n), "{n}");
            assert!(dot(col(c), col((c + 1) % 3)).abs() < 1e-5);
        }
    }
}
