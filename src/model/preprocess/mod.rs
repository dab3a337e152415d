//! Turning raw scans and ground truth into model inputs: range crops, farthest point sampling,
//! resampling to a fixed count, and LiDiff's training augmentations.

use rand::Rng;
use rand::seq::index;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::geometry::Point;

use super::config::ModelConfig;

mod farthest;
pub use farthest::farthest_point_sample;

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
