//! Farthest point sampling, exact: every completion and training step samples its scan with it
//! (2,500 of ~120,000 points for `lite`, 25,000 for a dense condition or `--no-diffusion`), so
//! its per-sample bookkeeping is a visible share of a one-step completion. Its loops are
//! compiled for the widest instruction set (`widest!`, as the inference path's per-element
//! passes): the same operations in the same order on each element, and Rust does not contract
//! `a * b + c` into a fused multiply-add, so the samples do not depend on the CPU.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::geometry::Point;
use crate::model::network::cpu::elementwise::widest;
use crate::spatial::radix;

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
///
/// Each sample tests every block's box in one pass over the boxes' columns, at the CPU's
/// vector width, and finds the next sample from the blocks' largest distances the same way:
/// a few hundred blocks cost less to test at once than a scalar walk of a coarser level of
/// boxes costs to skip.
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
    let mut cloud = Columns {
        x: Vec::with_capacity(n),
        y: Vec::with_capacity(n),
        z: Vec::with_capacity(n),
    };
    for &i in &order {
        let [x, y, z] = points[i as usize];
        cloud.x.push(x);
        cloud.y.push(y);
        cloud.z.push(z);
    }
    let mut boxes = Boxes::new(&cloud);
    let mut nearest = vec![f32::INFINITY.to_bits(); n];
    let mut lowered = vec![0u8; boxes.len()];
    let mut chosen = Vec::with_capacity(count);
    for _ in 0..count {
        let c = points[current];
        chosen.push(c);
        let work = mark(&boxes, c, &mut lowered);
        lower(&mut boxes.farthest, &mut nearest, &cloud, &lowered, c, work);
        match farthest_point(&boxes.farthest, &nearest, &order) {
            Some(i) if (i as usize) < n => current = i as usize,
            _ => break,
        }
    }
    chosen
}

/// Points per block: small enough that a sample skips most of a scene, large enough that the
/// box tests stay a small part of the work.
const BLOCK: usize = 512;

/// Points to lower in one sample above which the blocks are split over the threads: early
/// samples lower most blocks; later ones lower a few, where handing work to another thread
/// costs more than doing it.
const PARALLEL_POINTS: usize = 32_768;

/// Coordinates by axis, in Morton order.
struct Columns {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

/// The blocks of `BLOCK` Morton-ordered points (the last may be shorter), by column: each
/// block's bounding box and the largest nearest distance among its points (bits).
struct Boxes {
    min: [Vec<f32>; 3],
    max: [Vec<f32>; 3],
    farthest: Vec<u32>,
    /// Points in the last block.
    last: usize,
}

impl Boxes {
    fn new(cloud: &Columns) -> Self {
        let n = cloud.x.len();
        let blocks = n.div_ceil(BLOCK);
        let mut min = [(); 3].map(|_| Vec::with_capacity(blocks));
        let mut max = [(); 3].map(|_| Vec::with_capacity(blocks));
        for (a, values) in [&cloud.x, &cloud.y, &cloud.z].into_iter().enumerate() {
            for block in values.chunks(BLOCK) {
                let (lo, hi) = block
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                        (lo.min(v), hi.max(v))
                    });
                min[a].push(lo);
                max[a].push(hi);
            }
        }
        Self {
            min,
            max,
            farthest: vec![f32::INFINITY.to_bits(); blocks],
            last: n - (blocks - 1) * BLOCK,
        }
    }

    fn len(&self) -> usize {
        self.farthest.len()
    }
}

/// Sets `lowered[b]` to 1 where the sample `c` can lower a distance of block `b`: the squared
/// distance from `c` to its box (computed as a point's is, so that no point of the block has a
/// smaller rounded one) is below the block's farthest. Returns the points of those blocks.
fn mark(boxes: &Boxes, c: Point, lowered: &mut [u8]) -> usize {
    let marked = mark_blocks(
        [&boxes.min[0], &boxes.min[1], &boxes.min[2]],
        [&boxes.max[0], &boxes.max[1], &boxes.max[2]],
        &boxes.farthest,
        c,
        lowered,
    );
    let short = if lowered.last() == Some(&1) {
        BLOCK - boxes.last
    } else {
        0
    };
    marked * BLOCK - short
}

/// Lowers the distances of the marked blocks to the sample `c` and refreshes their farthest,
/// over the threads when `work` points are to be lowered.
fn lower(
    farthest: &mut [u32],
    nearest: &mut [u32],
    cloud: &Columns,
    lowered: &[u8],
    c: Point,
    work: usize,
) {
    let run = |b: usize, far: &mut u32, near: &mut [u32]| {
        let r = b * BLOCK..b * BLOCK + near.len();
        *far = update(
            near,
            &cloud.x[r.clone()],
            &cloud.y[r.clone()],
            &cloud.z[r],
            c,
        );
    };
    let marked = farthest
        .iter_mut()
        .zip(nearest.chunks_mut(BLOCK))
        .enumerate()
        .filter(|(b, _)| lowered[*b] != 0);
    if work >= PARALLEL_POINTS {
        marked
            .collect::<Vec<_>>()
            .into_par_iter()
            .for_each(|(b, (far, near))| run(b, far, near));
    } else {
        marked.for_each(|(b, (far, near))| run(b, far, near));
    }
}

/// The next sample: the lowest original index among the points at the largest nearest
/// distance. Only the blocks holding that distance are scanned for the index.
fn farthest_point(farthest: &[u32], nearest: &[u32], order: &[u32]) -> Option<u32> {
    let far = largest(farthest)?;
    farthest
        .iter()
        .enumerate()
        .filter(|&(_, &f)| f == far)
        .map(|(b, _)| {
            let r = b * BLOCK..((b + 1) * BLOCK).min(nearest.len());
            lowest_at(&nearest[r.clone()], &order[r], far)
        })
        .min()
        .filter(|&i| i != u32::MAX)
}

/// Indices of `points` in Morton (Z-curve) order of a 2^8 grid over their bounding box; ties
/// in index order, so the order is a function of the points alone. Only the speed depends on
/// the order (any split into blocks gives the same samples); 256 cells an axis already make
/// blocks of 512 points compact, and 24-bit codes sort in two radix passes.
fn morton_order(points: &[Point]) -> Vec<u32> {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    let scale: [f32; 3] = [0, 1, 2].map(|a| 255.0 / (max[a] - min[a]).max(f32::MIN_POSITIVE));
    let spread = |v: u32| -> u64 {
        let mut x = v as u64 & 0xff;
        x = (x | (x << 8)) & 0x0000_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        (x | (x << 2)) & 0x0924_9249
    };
    let mut keyed: Vec<u64> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = [0, 1, 2].map(|a| (((p[a] - min[a]) * scale[a]) as u32).min(255));
            let code = spread(q[0]) | (spread(q[1]) << 1) | (spread(q[2]) << 2);
            (code << 32) | i as u64
        })
        .collect();
    // Stable by code over keys in index order: the order of sorting the whole keys.
    radix::sort_by_key(&mut keyed, 24, |&k| k >> 32);
    keyed.into_iter().map(|k| k as u32).collect()
}

widest! {
    /// Lowers each squared distance (as bits) in `nearest` to the distance from `c`; returns
    /// the largest.
    pub fn update(nearest: &mut [u32], x: &[f32], y: &[f32], z: &[f32], c: Point) -> u32 {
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
}

widest! {
    /// [`mark`]'s test of every block; returns how many it marks. Per axis, how far the sample
    /// lies outside the box (0 inside), as a point's distance is computed.
    pub fn mark_blocks(
        min: [&[f32]; 3],
        max: [&[f32]; 3],
        farthest: &[u32],
        c: Point,
        lowered: &mut [u8],
    ) -> usize {
        let n = lowered.len().min(farthest.len());
        let (lowered, farthest) = (&mut lowered[..n], &farthest[..n]);
        let [min_x, min_y, min_z] = min.map(|v| &v[..n]);
        let [max_x, max_y, max_z] = max.map(|v| &v[..n]);
        let mut marked = 0;
        for b in 0..n {
            let mut d = [0.0f32; 3];
            for (a, (lo, hi)) in [(min_x[b], max_x[b]), (min_y[b], max_y[b]), (min_z[b], max_z[b])]
                .into_iter()
                .enumerate()
            {
                d[a] = if c[a] < lo {
                    lo - c[a]
                } else if c[a] > hi {
                    c[a] - hi
                } else {
                    0.0
                };
            }
            let lower = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).to_bits() < farthest[b];
            lowered[b] = u8::from(lower);
            marked += usize::from(lower);
        }
        marked
    }
}

widest! {
    pub fn largest(values: &[u32]) -> Option<u32> {
        values.iter().copied().max()
    }
}

widest! {
    /// The lowest `order` entry among the points whose distance is `far` (`u32::MAX` for none).
    pub fn lowest_at(nearest: &[u32], order: &[u32], far: u32) -> u32 {
        nearest
            .iter()
            .zip(order)
            .map(|(&d, &i)| if d == far { i } else { u32::MAX })
            .min()
            .unwrap_or(u32::MAX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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

    /// The point-by-point algorithm with a running nearest distance per point: O(n) a sample.
    fn incremental_fps(points: &[Point], count: usize, start: usize) -> Vec<Point> {
        let d2 = |a: Point, b: Point| {
            let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
            dx * dx + dy * dy + dz * dz
        };
        let mut nearest = vec![f32::INFINITY; points.len()];
        let mut chosen = vec![start];
        while chosen.len() < count {
            let c = points[*chosen.last().unwrap()];
            let mut best = 0;
            for (i, p) in points.iter().enumerate() {
                nearest[i] = nearest[i].min(d2(*p, c));
                if nearest[i] > nearest[best] {
                    best = i;
                }
            }
            chosen.push(best);
        }
        chosen.iter().map(|&i| points[i]).collect()
    }

    #[test]
    fn farthest_point_sampling_of_a_ringed_scan_matches_the_point_by_point_algorithm() {
        // Rings of a spinning sensor at centimetre-quantised coordinates (exact ties), more
        // points than the parallel threshold, and a short last block.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let points: Vec<Point> = (0..40_001)
            .map(|i| {
                let ring = (i % 32) as f32;
                let azimuth = rng.random_range(0.0..std::f32::consts::TAU);
                let range = 3.0 + ring * 1.5 + rng.random_range(0.0..0.3);
                let q = |v: f32| (v * 100.0).round() / 100.0;
                [
                    q(range * azimuth.cos()),
                    q(range * azimuth.sin()),
                    q(-1.7 + ring * 0.05),
                ]
            })
            .collect();
        for seed in [1, 2] {
            let start = ChaCha8Rng::seed_from_u64(seed).random_range(0..points.len());
            let fast = farthest_point_sample(&points, 700, &mut ChaCha8Rng::seed_from_u64(seed));
            assert_eq!(fast, incremental_fps(&points, 700, start), "seed {seed}");
        }
    }

    #[test]
    fn morton_order_is_the_sort_of_codes_then_indices() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let points: Vec<Point> = (0..5000)
            .map(|_| {
                [
                    rng.random_range(0..8) as f32,
                    rng.random_range(0..8) as f32,
                    0.0,
                ]
            })
            .collect();
        let order = morton_order(&points);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..5000).collect::<Vec<u32>>(), "a permutation");
        // Equal cells (many, on an 8 × 8 grid) keep index order.
        let cell = |i: u32| points[i as usize];
        assert!(
            order
                .windows(2)
                .all(|w| cell(w[0]) != cell(w[1]) || w[0] < w[1])
        );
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
    fn ties_go_to_the_lowest_index_when_it_is_last_in_morton_order() {
        // An integer lattice (many points at the largest distance) over three blocks, indexed
        // in reverse Morton order: the lowest index among the tied points lies in a later
        // block than the others.
        let lattice: Vec<Point> = (0..1500)
            .map(|i| [(i % 15) as f32, ((i / 15) % 10) as f32, (i / 150) as f32])
            .collect();
        let order = morton_order(&lattice);
        let points: Vec<Point> = order.iter().rev().map(|&i| lattice[i as usize]).collect();
        let reversed = morton_order(&points);
        assert_eq!(reversed, (0..1500).rev().collect::<Vec<u32>>());
        for seed in [11, 12] {
            let start = ChaCha8Rng::seed_from_u64(seed).random_range(0..points.len());
            let fast = farthest_point_sample(&points, 30, &mut ChaCha8Rng::seed_from_u64(seed));
            assert_eq!(fast, brute_force_fps(&points, 30, start), "seed {seed}");
        }
    }

    /// Each wide build of the sampler's loops against the baseline build, on blocks with the
    /// sample inside, beside and far from their boxes, and distances with ties.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_build_this_cpu_runs_gives_the_baselines_results() {
        use crate::model::network::cpu::Isa;
        let widest = Isa::widest();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut column = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n)
                .map(|_| (rng.random_range(lo..hi) * 4.0).round() / 4.0)
                .collect()
        };
        let (x, y, z) = (
            column(777, -9.0, 9.0),
            column(777, -9.0, 9.0),
            column(777, -2.0, 2.0),
        );
        let (lo, hi): (Vec<_>, Vec<_>) = (0..3)
            .map(|_| {
                let a = column(93, -9.0, 9.0);
                let b = a.iter().map(|v| v + 1.5).collect::<Vec<_>>();
                (a, b)
            })
            .unzip();
        let min = [&lo[0][..], &lo[1][..], &lo[2][..]];
        let max = [&hi[0][..], &hi[1][..], &hi[2][..]];
        let far: Vec<u32> = column(93, 0.0, 30.0).iter().map(|v| v.to_bits()).collect();
        let order: Vec<u32> = (0..777).rev().collect();
        // Distances so far, some below the new sample's (kept) and some above (lowered).
        let before: Vec<u32> = column(777, 0.0, 60.0).iter().map(|v| v.to_bits()).collect();
        for c in [[0.0, 0.0, 0.0], [2.25, -3.5, 0.5], [40.0, 40.0, 9.0]] {
            let mut near_base = before.clone();
            let base_far = update::baseline(&mut near_base, &x, &y, &z, c);
            let mut marks_base = vec![0u8; 93];
            let base_marked = mark_blocks::baseline(min, max, &far, c, &mut marks_base);
            let tie = near_base[500];
            let base_lowest = lowest_at::baseline(&near_base, &order, tie);
            for build in [Isa::Avx2, Isa::Avx512] {
                if widest == Isa::Baseline || (build == Isa::Avx512 && widest != Isa::Avx512) {
                    continue;
                }
                let (mut near, mut marks) = (before.clone(), vec![0u8; 93]);
                // SAFETY: `Isa::widest` detected the build's features on this CPU.
                let (f, m, l, g) = unsafe {
                    if build == Isa::Avx2 {
                        (
                            update::avx2(&mut near, &x, &y, &z, c),
                            mark_blocks::avx2(min, max, &far, c, &mut marks),
                            lowest_at::avx2(&near_base, &order, tie),
                            largest::avx2(&far),
                        )
                    } else {
                        (
                            update::avx512(&mut near, &x, &y, &z, c),
                            mark_blocks::avx512(min, max, &far, c, &mut marks),
                            lowest_at::avx512(&near_base, &order, tie),
                            largest::avx512(&far),
                        )
                    }
                };
                assert_eq!(
                    (f, &near),
                    (base_far, &near_base),
                    "{build:?} update at {c:?}"
                );
                assert_eq!(
                    (m, &marks),
                    (base_marked, &marks_base),
                    "{build:?} marks at {c:?}"
                );
                assert_eq!(l, base_lowest, "{build:?} lowest at {c:?}");
                assert_eq!(g, largest::baseline(&far), "{build:?} largest");
            }
            assert!(
                base_marked > 0 || c[0] == 40.0,
                "the test marks blocks at {c:?}"
            );
        }
    }
}
