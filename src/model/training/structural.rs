//! ScoreLiDAR's structural loss (paper §4.2): a scene-wise term that pulls every student point
//! to its nearest ground-truth point, and a point-wise term that compares the pairwise-distance
//! matrices of key points, chosen on the ground truth by curvature and matched to their nearest
//! student points.
//!
//! Both terms are computed on the CPU in `f64` as a value and its exact gradient with respect to
//! the student's points (nearest-neighbour assignments are piecewise constant, so they carry no
//! gradient). The distiller feeds the gradient into the network through a surrogate, so the
//! `n × n` matrices are never materialised: memory stays O(n) and time O(n²), and there is no
//! `√0` at the diagonal to guard in an autodiff graph. The public research code compared the
//! clouds by array index; here every correspondence is a nearest neighbour.

use std::fmt;
use std::str::FromStr;

use nalgebra::Matrix3;
use rand::seq::index;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;

use crate::model::kdtree::KdTree;
use crate::model::preprocess::farthest_point_sample;

/// How the point-wise loss picks its key points on the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum KeypointMode {
    /// A uniform random subset (the paper's "random selection" ablation).
    Random,
    /// Farthest point sampling of the random candidates ("farthest selection").
    Farthest,
    /// The candidates of highest curvature `λ_min / Σλ` (ScoreLiDAR's choice).
    #[default]
    Curvature,
}

impl KeypointMode {
    pub fn name(self) -> &'static str {
        match self {
            KeypointMode::Random => "random",
            KeypointMode::Farthest => "farthest",
            KeypointMode::Curvature => "curvature",
        }
    }
}

impl fmt::Display for KeypointMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for KeypointMode {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "random" => Ok(KeypointMode::Random),
            "farthest" => Ok(KeypointMode::Farthest),
            "curvature" => Ok(KeypointMode::Curvature),
            other => Err(Error::invalid(format!(
                "unknown key-point mode {other:?} (expected random, farthest or curvature)"
            ))),
        }
    }
}

/// How many key points to take and how.
///
/// From `M` ground-truth points, `min(round(fraction·M), ceil(max / keep))` random candidates
/// are drawn (the paper's 1/10; the cap only skips candidates that could never be kept), and
/// `n = min(round(keep · candidates), max)` of them become key points (the paper's top 1/3 by
/// curvature, so n = M/30). Every mode yields the same `n`, so the ablations compare selection
/// rules, not counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeypointSelection {
    pub mode: KeypointMode,
    /// Fraction of the ground truth drawn as candidates (paper: 0.1).
    pub fraction: f32,
    /// Fraction of the candidates kept (paper: 1/3).
    pub keep: f32,
    /// Neighbourhood size of the curvature (paper: K = 180).
    pub neighbours: usize,
    /// Upper bound on the key points (memory and O(n²) time).
    pub max: usize,
}

impl KeypointSelection {
    /// ScoreLiDAR's settings with at most `max` key points.
    pub fn paper(max: usize) -> Self {
        Self {
            mode: KeypointMode::Curvature,
            fraction: 0.1,
            keep: 1.0 / 3.0,
            neighbours: 180,
            max,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let unit = |v: f32| v.is_finite() && v > 0.0 && v <= 1.0;
        if !unit(self.fraction) || !unit(self.keep) {
            return Err(Error::invalid(format!(
                "key-point fraction and curvature keep must be in (0, 1], got {} and {}",
                self.fraction, self.keep
            )));
        }
        if self.neighbours < 3 {
            return Err(Error::invalid(format!(
                "curvature needs at least 3 neighbours, got {}",
                self.neighbours
            )));
        }
        Ok(())
    }

    /// (candidates, key points) for a ground truth of `points` points.
    pub fn counts(&self, points: usize) -> (usize, usize) {
        if points == 0 || self.max == 0 {
            return (0, 0);
        }
        let useful = (self.max as f64 / self.keep as f64).ceil() as usize;
        let candidates = ((self.fraction as f64 * points as f64).round() as usize)
            .clamp(1, points)
            .min(useful.max(1));
        let keypoints = ((self.keep as f64 * candidates as f64).round() as usize)
            .clamp(1, candidates)
            .min(self.max);
        (candidates, keypoints)
    }
}

/// Curvature `λ_min / (λ_1 + λ_2 + λ_3)` of every point of `points` from the covariance of its
/// `k` nearest neighbours (the point itself included): 0 on a plane, up to 1/3 where the
/// neighbourhood is isotropic; corners and edges score high.
pub fn curvature(points: &[Point], k: usize) -> Vec<f32> {
    let tree = KdTree::new(points);
    curvature_in(points, &tree, points, k)
}

/// Curvature of each query from its `k` nearest neighbours in `cloud` (whose tree is `tree`).
pub fn curvature_in(cloud: &[Point], tree: &KdTree, queries: &[Point], k: usize) -> Vec<f32> {
    queries
        .par_iter()
        .map(|&q| {
            let neighbours = tree.k_nearest(q, k);
            if neighbours.len() < 3 {
                return 0.0;
            }
            let count = neighbours.len() as f64;
            let mut mean = [0.0f64; 3];
            for n in &neighbours {
                let p = cloud[n.index];
                for a in 0..3 {
                    mean[a] += p[a] as f64 / count;
                }
            }
            let mut covariance = Matrix3::<f64>::zeros();
            for n in &neighbours {
                let p = cloud[n.index];
                let d = [0, 1, 2].map(|a| p[a] as f64 - mean[a]);
                for r in 0..3 {
                    for c in 0..3 {
                        covariance[(r, c)] += d[r] * d[c] / count;
                    }
                }
            }
            let eigenvalues = covariance.symmetric_eigenvalues();
            let total = eigenvalues.sum();
            if total <= f64::EPSILON {
                // All neighbours coincide: no shape, no curvature.
                return 0.0;
            }
            (eigenvalues.min().max(0.0) / total) as f32
        })
        .collect()
}

/// Key points of `ground_truth` (see [`KeypointSelection`]). Every point returned is a
/// ground-truth point; the same `rng` state gives the same key points.
pub fn select_keypoints(
    ground_truth: &[Point],
    selection: &KeypointSelection,
    rng: &mut ChaCha8Rng,
) -> Vec<Point> {
    let tree = KdTree::new(ground_truth);
    select_keypoints_in(ground_truth, &tree, selection, rng)
}

/// [`select_keypoints`] with the ground truth's tree already built.
pub fn select_keypoints_in(
    ground_truth: &[Point],
    tree: &KdTree,
    selection: &KeypointSelection,
    rng: &mut ChaCha8Rng,
) -> Vec<Point> {
    let (candidates, keypoints) = selection.counts(ground_truth.len());
    if keypoints == 0 {
        return Vec::new();
    }
    let candidates: Vec<Point> = index::sample(rng, ground_truth.len(), candidates)
        .iter()
        .map(|i| ground_truth[i])
        .collect();
    match selection.mode {
        KeypointMode::Random => candidates[..keypoints].to_vec(),
        KeypointMode::Farthest => farthest_point_sample(&candidates, keypoints, rng),
        KeypointMode::Curvature => {
            let scores = curvature_in(ground_truth, tree, &candidates, selection.neighbours);
            let mut ranked: Vec<usize> = (0..candidates.len()).collect();
            ranked.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
            ranked[..keypoints].iter().map(|&i| candidates[i]).collect()
        }
    }
}

/// A loss value and its gradient with respect to the student's points, `[x, y, z]` per point.
#[derive(Debug, Clone, PartialEq)]
pub struct LossGradient {
    pub value: f64,
    pub gradient: Vec<f32>,
}

/// Scene-wise loss `(1/N) Σ_i min_p ||x_i − p||²` over the student points `x_i` and the ground
/// truth (`tree` built on `ground_truth`); gradient `2 (x_i − nn_i) / N`.
pub fn scene_wise_loss(student: &[Point], ground_truth: &[Point], tree: &KdTree) -> LossGradient {
    let n = student.len();
    if n == 0 || tree.is_empty() {
        return LossGradient {
            value: 0.0,
            gradient: vec![0.0; n * 3],
        };
    }
    let per_point: Vec<(f64, [f32; 3])> = student
        .par_iter()
        .map(|&x| match tree.nearest(x) {
            Some(found) => {
                let p = ground_truth[found.index];
                let d = [0, 1, 2].map(|a| x[a] as f64 - p[a] as f64);
                let scale = 2.0 / n as f64;
                (
                    d.iter().map(|v| v * v).sum::<f64>(),
                    d.map(|v| (scale * v) as f32),
                )
            }
            None => (0.0, [0.0; 3]),
        })
        .collect();
    LossGradient {
        value: per_point.iter().map(|v| v.0).sum::<f64>() / n as f64,
        gradient: per_point.iter().flat_map(|v| v.1).collect(),
    }
}

/// `(1/n²) Σ_ij (d_ij − D_ij)²`: the mean squared difference of the pairwise Euclidean
/// distance matrices of `student_keypoints` (`d`) and `ground_truth_keypoints` (`D`), with its
/// gradient with respect to the student key points, `(4/n²) Σ_j (d_ij − D_ij)(a_i − a_j)/d_ij`
/// (pairs at distance 0, i.e. key points matched to the same student point, contribute none).
pub fn distance_matrix_loss(
    student_keypoints: &[Point],
    ground_truth_keypoints: &[Point],
) -> Result<LossGradient> {
    let n = student_keypoints.len();
    if ground_truth_keypoints.len() != n {
        return Err(Error::invalid(format!(
            "distance matrices need as many student as ground-truth key points, got {n} and {}",
            ground_truth_keypoints.len()
        )));
    }
    if n == 0 {
        return Ok(LossGradient {
            value: 0.0,
            gradient: Vec::new(),
        });
    }
    let to_f64 = |p: &Point| [p[0] as f64, p[1] as f64, p[2] as f64];
    let a: Vec<[f64; 3]> = student_keypoints.iter().map(to_f64).collect();
    let b: Vec<[f64; 3]> = ground_truth_keypoints.iter().map(to_f64).collect();
    let norm = |u: &[f64; 3], v: &[f64; 3]| {
        let d = [u[0] - v[0], u[1] - v[1], u[2] - v[2]];
        ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), d)
    };
    let scale = 4.0 / (n as f64 * n as f64);
    let rows: Vec<(f64, [f32; 3])> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut sum = 0.0;
            let mut gradient = [0.0f64; 3];
            for j in 0..n {
                let (d, diff) = norm(&a[i], &a[j]);
                let (target, _) = norm(&b[i], &b[j]);
                let error = d - target;
                sum += error * error;
                if d > 0.0 {
                    for axis in 0..3 {
                        gradient[axis] += error * diff[axis] / d;
                    }
                }
            }
            (sum, gradient.map(|g| (scale * g) as f32))
        })
        .collect();
    Ok(LossGradient {
        value: rows.iter().map(|r| r.0).sum::<f64>() / (n as f64 * n as f64),
        gradient: rows.iter().flat_map(|r| r.1).collect(),
    })
}

/// Point-wise loss: each ground-truth key point is matched to its nearest student point, and
/// [`distance_matrix_loss`] compares the two sets. The gradient is scattered back onto the
/// student points (a point matched by several key points sums their gradients).
pub fn point_wise_loss(
    student: &[Point],
    ground_truth_keypoints: &[Point],
) -> Result<LossGradient> {
    let mut gradient = vec![0.0f32; student.len() * 3];
    if student.is_empty() || ground_truth_keypoints.is_empty() {
        return Ok(LossGradient {
            value: 0.0,
            gradient,
        });
    }
    let tree = KdTree::new(student);
    let matched: Vec<usize> = tree
        .nearest_all(ground_truth_keypoints)
        .into_iter()
        .map(|found| found.map_or(0, |n| n.index))
        .collect();
    let student_keypoints: Vec<Point> = matched.iter().map(|&m| student[m]).collect();
    let loss = distance_matrix_loss(&student_keypoints, ground_truth_keypoints)?;
    for (&m, g) in matched.iter().zip(loss.gradient.chunks_exact(3)) {
        for axis in 0..3 {
            gradient[m * 3 + axis] += g[axis];
        }
    }
    Ok(LossGradient {
        value: loss.value,
        gradient,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn grid_plane(n: usize, spacing: f32) -> Vec<Point> {
        let mut out = Vec::new();
        for i in 0..n {
            for j in 0..n {
                out.push([i as f32 * spacing, j as f32 * spacing, 0.0]);
            }
        }
        out
    }

    /// Three faces of a cube meeting at the origin, sampled on a grid.
    fn cube_corner(n: usize, spacing: f32) -> Vec<Point> {
        let mut out = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (u, v) = (i as f32 * spacing, j as f32 * spacing);
                out.push([u, v, 0.0]);
                if j > 0 {
                    out.push([u, 0.0, v]);
                }
                if i > 0 && j > 0 {
                    out.push([0.0, u, v]);
                }
            }
        }
        out
    }

    #[test]
    fn curvature_is_zero_on_a_plane_and_positive_at_a_corner() {
        let plane = grid_plane(30, 0.1);
        let on_plane = curvature(&plane, 180);
        assert!(
            on_plane.iter().all(|&c| c.abs() < 1e-6),
            "{:?}",
            &on_plane[..5]
        );
        // A tilted plane too (the eigen-decomposition must not rely on axis alignment).
        let tilted: Vec<Point> = plane
            .iter()
            .map(|p| [p[0], 0.6 * p[1], 0.8 * p[1] + 0.3 * p[0]])
            .collect();
        assert!(curvature(&tilted, 180).iter().all(|&c| c < 1e-4));

        let corner = cube_corner(20, 0.1);
        let scores = curvature(&corner, 180);
        let at_corner = scores[0];
        assert_eq!(corner[0], [0.0, 0.0, 0.0]);
        // Three orthogonal quarter discs of radius r: variance 0.087 r² along each axis,
        // covariance −0.027 r², so λ = 0.033, 0.114, 0.114 (r²) and λ_min/Σλ ≈ 0.126.
        assert!(
            (0.11..0.15).contains(&at_corner),
            "corner curvature {at_corner}"
        );
        // A point in the middle of a face, farther than the neighbourhood reaches from the
        // other faces, is flat.
        let middle = corner.iter().position(|p| *p == [1.5, 1.5, 0.0]).unwrap();
        assert!(scores[middle] < 1e-6, "face curvature {}", scores[middle]);
        assert!(
            scores
                .iter()
                .all(|&c| (0.0..=1.0 / 3.0 + 1e-6).contains(&c))
        );
    }

    /// A 4 m ground plane with a 1 m cube standing on it.
    fn ground_with_a_box() -> Vec<Point> {
        let mut out = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                out.push([i as f32 * 0.1 - 1.5, j as f32 * 0.1 - 1.5, 0.0]);
            }
        }
        for a in 0..10 {
            for b in 1..=10 {
                let (u, v) = (a as f32 * 0.1, b as f32 * 0.1);
                out.push([u, 0.0, v]);
                out.push([u, 1.0, v]);
                out.push([0.0, u, v]);
                out.push([1.0, u, v]);
                out.push([u, v - 0.05, 1.0]);
            }
        }
        out
    }

    #[test]
    fn curvature_key_points_lie_on_edges_and_corners() {
        let gt = ground_with_a_box();
        let mut selection = KeypointSelection::paper(10_000);
        selection.neighbours = 30;
        let (candidates, n) = selection.counts(gt.len());
        assert_eq!(candidates, (gt.len() as f64 * 0.1).round() as usize);
        assert_eq!(n, (candidates as f64 / 3.0).round() as usize);

        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let keypoints = select_keypoints(&gt, &selection, &mut rng);
        assert_eq!(keypoints.len(), n);
        assert!(keypoints.iter().all(|k| gt.contains(k)));
        // Reproducible from the seed.
        let again = select_keypoints(&gt, &selection, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(keypoints, again);

        // Each key point scores at least as high as every candidate left out: compare with the
        // candidates drawn from the same seed.
        let tree = KdTree::new(&gt);
        let drawn: Vec<Point> =
            index::sample(&mut ChaCha8Rng::seed_from_u64(3), gt.len(), candidates)
                .iter()
                .map(|i| gt[i])
                .collect();
        let scores = curvature_in(&gt, &tree, &drawn, 30);
        let kept_min = keypoints
            .iter()
            .map(|k| scores[drawn.iter().position(|d| d == k).unwrap()])
            .fold(f32::INFINITY, f32::min);
        let left_max = drawn
            .iter()
            .zip(&scores)
            .filter(|(d, _)| !keypoints.contains(d))
            .map(|(_, &s)| s)
            .fold(0.0f32, f32::max);
        assert!(
            kept_min >= left_max,
            "kept {kept_min} < left out {left_max}"
        );
        // Near the box's edges, not on the open ground.
        let near_box = |p: &Point| (-0.35..=1.35).contains(&p[0]) && (-0.35..=1.35).contains(&p[1]);
        let share = keypoints.iter().filter(|p| near_box(p)).count() as f64 / n as f64;
        let ground_share = gt.iter().filter(|p| near_box(p)).count() as f64 / gt.len() as f64;
        assert!(
            share > 0.9 && share > 2.0 * ground_share,
            "{share} of the key points near the box, {ground_share} of the ground truth"
        );
    }

    #[test]
    fn every_mode_selects_the_same_count_and_the_cap_holds() {
        let gt = ground_with_a_box();
        for mode in [
            KeypointMode::Random,
            KeypointMode::Farthest,
            KeypointMode::Curvature,
        ] {
            let mut selection = KeypointSelection::paper(50);
            selection.mode = mode;
            selection.neighbours = 20;
            let keypoints = select_keypoints(&gt, &selection, &mut ChaCha8Rng::seed_from_u64(1));
            assert_eq!(keypoints.len(), 50, "{mode}");
            assert!(keypoints.iter().all(|k| gt.contains(k)));
            assert_eq!(mode.name().parse::<KeypointMode>().unwrap(), mode);
        }
        assert!("corners".parse::<KeypointMode>().is_err());
        // Farthest spreads the points: its closest pair is farther apart than random's.
        let closest_pair = |points: &[Point]| {
            let mut best = f32::INFINITY;
            for i in 0..points.len() {
                for j in 0..i {
                    best = best.min(
                        (0..3)
                            .map(|a| (points[i][a] - points[j][a]).powi(2))
                            .sum::<f32>(),
                    );
                }
            }
            best
        };
        let pick = |mode| {
            let mut selection = KeypointSelection::paper(50);
            selection.mode = mode;
            select_keypoints(&gt, &selection, &mut ChaCha8Rng::seed_from_u64(1))
        };
        assert!(
            closest_pair(&pick(KeypointMode::Farthest)) > closest_pair(&pick(KeypointMode::Random))
        );
        assert_eq!(KeypointSelection::paper(50).counts(0), (0, 0));
        assert!(
            select_keypoints(
                &[],
                &KeypointSelection::paper(5),
                &mut ChaCha8Rng::seed_from_u64(1)
            )
            .is_empty()
        );
    }

    fn random_points(n: usize, seed: u64) -> Vec<Point> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect()
    }

    /// The loss as defined: build both n × n matrices, then the mean squared difference.
    fn brute_force_distance_matrix_loss(a: &[Point], b: &[Point]) -> f64 {
        let matrix = |p: &[Point]| -> Vec<Vec<f64>> {
            p.iter()
                .map(|u| {
                    p.iter()
                        .map(|v| {
                            (0..3)
                                .map(|k| (u[k] as f64 - v[k] as f64).powi(2))
                                .sum::<f64>()
                                .sqrt()
                        })
                        .collect()
                })
                .collect()
        };
        let (da, db) = (matrix(a), matrix(b));
        let n = a.len() as f64;
        da.iter()
            .flatten()
            .zip(db.iter().flatten())
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            / (n * n)
    }

    #[test]
    fn distance_matrix_loss_matches_brute_force_value_and_gradient() {
        let a = random_points(60, 1);
        let b = random_points(60, 2);
        let loss = distance_matrix_loss(&a, &b).unwrap();
        let brute = brute_force_distance_matrix_loss(&a, &b);
        assert!(
            (loss.value - brute).abs() < 1e-9 * brute.max(1.0),
            "{} vs {brute}",
            loss.value
        );
        // Gradient against central differences of the brute-force loss.
        let h = 1e-3f32;
        for (i, axis) in [(0, 0), (7, 1), (33, 2), (59, 0)] {
            let (mut plus, mut minus) = (a.clone(), a.clone());
            plus[i][axis] += h;
            minus[i][axis] -= h;
            let numeric = (brute_force_distance_matrix_loss(&plus, &b)
                - brute_force_distance_matrix_loss(&minus, &b))
                / (plus[i][axis] as f64 - minus[i][axis] as f64);
            let analytic = loss.gradient[i * 3 + axis] as f64;
            assert!(
                (numeric - analytic).abs() < 1e-3 * (1.0 + analytic.abs()),
                "point {i} axis {axis}: {analytic} vs {numeric}"
            );
        }
        // Equal configurations up to a rigid motion have zero loss.
        let moved: Vec<Point> = a
            .iter()
            .map(|p| [-p[1] + 3.0, p[0] - 1.0, p[2] + 0.5])
            .collect();
        assert!(distance_matrix_loss(&a, &moved).unwrap().value < 1e-9);
        assert!(distance_matrix_loss(&a, &b[..10]).is_err());
    }

    #[test]
    fn scene_wise_loss_is_the_mean_squared_nearest_distance() {
        let gt = random_points(500, 3);
        let student = random_points(200, 4);
        let tree = KdTree::new(&gt);
        let loss = scene_wise_loss(&student, &gt, &tree);
        let d2 = |u: &Point, v: &Point| {
            (0..3)
                .map(|k| (u[k] as f64 - v[k] as f64).powi(2))
                .sum::<f64>()
        };
        let brute = student
            .iter()
            .map(|s| gt.iter().map(|g| d2(s, g)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / student.len() as f64;
        assert!((loss.value - brute).abs() < 1e-9 * brute);
        // Moving a point towards its nearest ground-truth point along −gradient lowers the loss.
        let mut moved = student.clone();
        for (p, g) in moved.iter_mut().zip(loss.gradient.chunks_exact(3)) {
            for a in 0..3 {
                p[a] -= 10.0 * g[a];
            }
        }
        assert!(scene_wise_loss(&moved, &gt, &tree).value < loss.value);
    }

    #[test]
    fn point_wise_loss_matches_key_points_to_their_nearest_student_points() {
        let gt_keypoints = random_points(40, 5);
        // The student equals the key points, shuffled and slightly moved, plus far clutter.
        let mut student: Vec<Point> = gt_keypoints
            .iter()
            .rev()
            .map(|p| [p[0] + 0.01, p[1], p[2] - 0.01])
            .collect();
        student.extend(
            random_points(100, 6)
                .iter()
                .map(|p| [p[0] + 500.0, p[1], p[2]]),
        );
        let loss = point_wise_loss(&student, &gt_keypoints).unwrap();
        assert!(loss.value < 1e-3, "{}", loss.value);
        assert_eq!(loss.gradient.len(), student.len() * 3);
        // The clutter is never matched, so it gets no gradient.
        assert!(loss.gradient[40 * 3..].iter().all(|&g| g == 0.0));
        // Comparing by array index (the research code's correspondence) sees a large error
        // between the same two clouds.
        let by_index = distance_matrix_loss(&student[..40], &gt_keypoints).unwrap();
        assert!(by_index.value > 10.0, "{}", by_index.value);
    }
}
