//! Surface projection: each refined point is moved onto the plane of the completion around it,
//! where that neighbourhood is flat.
//!
//! The refiner places its points within centimetres of the surfaces, but scattered across
//! them: a halo a few centimetres thick around the road, the walls and the cars, which costs
//! precision at the 5–10 cm thresholds of the metrics and shows as fuzz in the bird's-eye views.
//! The completion's own points say where the surface is better than any one of them: the plane
//! through the mean of the points in a 3 × 3 × 3 block of cells around a point, normal to the
//! direction in which they spread least. Where they do not lie on a plane (vegetation, a pole,
//! an edge) the point stays where the refiner put it; so does a point farther from the plane
//! than [`MAX_SHIFT_CELLS`] cells, which belongs to another surface. The scan's own points are
//! never moved: they are measurements.
//!
//! It is a moving-least-squares step of degree one on a voxel grid rather than on k nearest
//! neighbours: one pass of hashed sums over the points and no neighbour search (about 0.1 s
//! for the half million points of a default completion on 2 cores), and on the validation
//! drives it scored as well as the k-nearest-neighbour planes (docs/surface-projection.md).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use crate::geometry::{Point, VoxelKey, voxel_at_point};
use crate::model::network::voxels::{VoxelLookup, kernel_offsets};

/// `--surface-cell`'s default, metres: the cell of the sums, so a point's plane is fitted to the
/// points of a 0.6 m block around it. Chosen on the simulated validation drives
/// (docs/surface-projection.md).
pub const DEFAULT_SURFACE_CELL: f32 = 0.2;

/// The largest `--surface-cell`, metres: a larger cell fits one plane to a block over 3 m wide
/// and may move a point by more than 1.5 m, which is no longer the refiner's halo.
pub const MAX_SURFACE_CELL: f32 = 1.0;

/// A neighbourhood is a plane when its least spread holds less than this share of the total
/// (`λ_min / (λ_1 + λ_2 + λ_3)` of the points' covariance).
const PLANARITY: f64 = 0.1;

/// Fewer points than this in a block fit no plane.
const MIN_POINTS: f64 = 8.0;

/// A point farther than this many cells from its plane is on another surface, and stays.
const MAX_SHIFT_CELLS: f64 = 1.5;

/// Sums of a cell's points: count, coordinates and their products (f64: the squares of
/// coordinates 50 m out would lose centimetres in f32).
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    count: f64,
    sum: Vector3<f64>,
    products: Matrix3<f64>,
}

impl Moments {
    fn add_point(&mut self, p: &Point) {
        let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        self.count += 1.0;
        self.sum += v;
        self.products += v * v.transpose();
    }

    fn add(&mut self, other: &Moments) {
        self.count += other.count;
        self.sum += other.sum;
        self.products += other.products;
    }

    /// The plane of these points, as (a point on it, its unit normal), when they are flat.
    fn plane(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        if self.count < MIN_POINTS {
            return None;
        }
        let mean = self.sum / self.count;
        let covariance = self.products / self.count - mean * mean.transpose();
        let eigen = SymmetricEigen::new(covariance);
        let total: f64 = eigen.eigenvalues.iter().map(|v| v.max(0.0)).sum();
        let (smallest, value) = eigen
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))?;
        if total.is_nan() || total <= 0.0 || value.max(0.0) / total >= PLANARITY {
            return None;
        }
        Some((mean, eigen.eigenvectors.column(smallest).into_owned()))
    }
}

/// Moves each of `points` onto the plane around it of `points` and `fixed` together (see the
/// module's doc), with cells of `cell` metres; `fixed` (the scan's points) shape the planes and
/// are not moved. Returns how many points moved. Deterministic: every sum runs in the input's
/// order.
pub fn project(points: &mut [Point], fixed: &[Point], cell: f32) -> usize {
    let mut cells = Cells::default();
    let point_cells: Vec<usize> = points.iter().map(|p| cells.add(p, cell)).collect();
    // Cells 0..moving hold a point to move; the scan's points may open more.
    let moving = cells.moments.len();
    for p in fixed {
        cells.add(p, cell);
    }
    let planes: Vec<Option<(Vector3<f64>, Vector3<f64>)>> = (0..moving)
        .into_par_iter()
        .map(|i| cells.block(cells.keys[i]).plane())
        .collect();
    let max_shift = MAX_SHIFT_CELLS * cell as f64;
    points
        .par_iter_mut()
        .zip(point_cells)
        .map(|(p, i)| {
            let Some((origin, normal)) = &planes[i] else {
                return 0;
            };
            let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let distance = (v - origin).dot(normal);
            if distance.abs() >= max_shift {
                return 0;
            }
            let on_plane = v - normal * distance;
            *p = [on_plane.x as f32, on_plane.y as f32, on_plane.z as f32];
            1
        })
        .sum()
}

/// The occupied cells, numbered in order of first appearance, and their sums.
#[derive(Default)]
struct Cells {
    index: VoxelLookup,
    keys: Vec<VoxelKey>,
    moments: Vec<Moments>,
}

impl Cells {
    /// Adds `p` to its cell's sums; returns the cell's number.
    fn add(&mut self, p: &Point, cell: f32) -> usize {
        let key = voxel_at_point(*p, cell);
        let i = *self.index.entry(key).or_insert_with(|| {
            self.keys.push(key);
            self.moments.push(Moments::default());
            self.keys.len() - 1
        });
        self.moments[i].add_point(p);
        i
    }

    /// The sums of the 3 × 3 × 3 cells centred on `key`, in a fixed order.
    fn block(&self, key: VoxelKey) -> Moments {
        let mut block = Moments::default();
        for [dx, dy, dz] in kernel_offsets() {
            if let Some(&i) = self.index.get(&[key[0] + dx, key[1] + dy, key[2] + dz]) {
                block.add(&self.moments[i]);
            }
        }
        block
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Points on the plane z = 0.1 x + 0.3 inside a 2 m square, lifted off it by `noise`.
    fn tilted_plane(n: usize, noise: f32, seed: u64) -> Vec<Point> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let (x, y) = (
                    rng.random_range(-1.0..1.0f32),
                    rng.random_range(-1.0..1.0f32),
                );
                let z = 0.1 * x + 0.3 + rng.random_range(-noise..noise);
                [x, y, z]
            })
            .collect()
    }

    fn off_plane(p: &Point) -> f32 {
        // Distance to z = 0.1 x + 0.3.
        (p[2] - 0.1 * p[0] - 0.3).abs() / (1.0f32 + 0.01).sqrt()
    }

    #[test]
    fn a_noisy_plane_is_flattened_and_its_area_kept() {
        let noisy = tilted_plane(20_000, 0.04, 1);
        let mut projected = noisy.clone();
        let moved = project(&mut projected, &[], DEFAULT_SURFACE_CELL);
        let mean_off = |c: &[Point]| c.iter().map(off_plane).sum::<f32>() / c.len() as f32;
        assert!(moved > 19_000, "{moved} of 20000 moved");
        assert!(
            mean_off(&projected) < 0.1 * mean_off(&noisy),
            "{} -> {}",
            mean_off(&noisy),
            mean_off(&projected)
        );
        // Projection moves a point along the normal only: its (x, y) changes by millimetres.
        for (a, b) in noisy.iter().zip(&projected) {
            assert!((a[0] - b[0]).abs() < 0.01 && (a[1] - b[1]).abs() < 0.01);
        }
    }

    #[test]
    fn points_that_do_not_lie_on_a_plane_stay() {
        // A 1 m ball of scattered points: no direction of least spread.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let ball: Vec<Point> = (0..5_000)
            .map(|_| [0, 1, 2].map(|_| rng.random_range(-0.5..0.5f32)))
            .collect();
        let mut projected = ball.clone();
        assert_eq!(project(&mut projected, &[], DEFAULT_SURFACE_CELL), 0);
        assert_eq!(projected, ball);
    }

    #[test]
    fn a_point_farther_from_the_plane_than_the_limit_stays() {
        // The flat plane z = 0.41 (cells of 0.2 m: it lies in the cell row 0.4-0.6 m).
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let support: Vec<Point> = (0..20_000)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0f32),
                    rng.random_range(-1.0..1.0f32),
                    0.41,
                ]
            })
            .collect();
        // Both points' blocks (cell rows 0.4-1.0 m) hold the plane: 0.25 m above it moves
        // (under 1.5 cells), 0.38 m above it stays.
        let mut points = vec![[0.0, 0.0, 0.66], [0.5, 0.0, 0.79]];
        let moved = project(&mut points, &support, DEFAULT_SURFACE_CELL);
        assert_eq!(moved, 1);
        assert!((points[0][2] - 0.41).abs() < 0.005, "{:?}", points[0]);
        assert_eq!(points[1], [0.5, 0.0, 0.79]);
    }

    #[test]
    fn projection_is_deterministic() {
        let noisy = tilted_plane(5_000, 0.05, 4);
        let run = || {
            let mut p = noisy.clone();
            project(&mut p[..2_500], &noisy[2_500..], DEFAULT_SURFACE_CELL);
            p
        };
        assert_eq!(run(), run());
    }
}
