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

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::Point;

use crate::spatial::KdTree;

pub use super::keypoints::{
    KeypointMode, KeypointSelection, curvature, curvature_in, select_keypoints, select_keypoints_in,
};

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

/// Distance beyond which a ground-truth point's pull on the student stops growing in
/// [`coverage_loss`] (m): an unseen wall 8 m behind the scan pulls its nearest student point as
/// hard as one 1 m behind it, so a few far points cannot drag the scene apart.
pub const COVERAGE_HUBER: f64 = 1.0;

/// Coverage loss, the scene-wise term's reverse direction: `(1/M) Σ_j h(min_i ||g_j − x_i||)`
/// over the `M` ground-truth points `g_j`, with the Huber-like `h(d) = d²` up to `huber` and
/// `huber (2d − huber)` beyond. The scene-wise term only pulls every student point onto the
/// ground truth, which the scan's own surfaces satisfy, so nothing asks the student to reach
/// the parts of the scene the sensor missed; here every ground-truth point pulls its nearest
/// student point, by `h'(d) (x_i − g_j) / (d M)` (a point nearest to several sums their pulls).
/// `student_tree` is the k-d tree of `student`, shared with [`point_wise_loss`].
pub fn coverage_loss(
    student: &[Point],
    student_tree: &KdTree,
    ground_truth: &[Point],
    huber: f64,
) -> LossGradient {
    let mut gradient = vec![0.0f32; student.len() * 3];
    let m = ground_truth.len();
    if student.is_empty() || m == 0 {
        return LossGradient {
            value: 0.0,
            gradient,
        };
    }
    let mut value = 0.0;
    for (g, found) in ground_truth
        .iter()
        .zip(student_tree.nearest_all(ground_truth))
    {
        let Some(found) = found else { continue };
        let x = student[found.index];
        let offset = [0, 1, 2].map(|a| x[a] as f64 - g[a] as f64);
        let d = offset.iter().map(|v| v * v).sum::<f64>().sqrt();
        let (h, slope) = if d <= huber {
            (d * d, 2.0)
        } else {
            (huber * (2.0 * d - huber), 2.0 * huber / d)
        };
        value += h;
        for axis in 0..3 {
            gradient[found.index * 3 + axis] += (slope * offset[axis] / m as f64) as f32;
        }
    }
    LossGradient {
        value: value / m as f64,
        gradient,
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
/// `student_tree` is the k-d tree of `student`, shared with [`coverage_loss`].
pub fn point_wise_loss(
    student: &[Point],
    student_tree: &KdTree,
    ground_truth_keypoints: &[Point],
) -> Result<LossGradient> {
    let mut gradient = vec![0.0f32; student.len() * 3];
    if student.is_empty() || ground_truth_keypoints.is_empty() {
        return Ok(LossGradient {
            value: 0.0,
            gradient,
        });
    }
    let matched: Vec<usize> = student_tree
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
    use crate::geometry::uniform_box_cloud;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn random_points(n: usize, seed: u64) -> Vec<Point> {
        uniform_box_cloud(&mut ChaCha8Rng::seed_from_u64(seed), n, [20.0, 20.0, 2.0])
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
    fn coverage_loss_matches_brute_force_value_and_gradient() {
        let gt = random_points(300, 7);
        // The student covers a quarter of the box, so most ground truth is farther than the
        // Huber distance and both branches are exercised.
        let student: Vec<Point> = random_points(80, 8)
            .iter()
            .map(|p| [p[0] * 0.25, p[1] * 0.25, p[2]])
            .collect();
        let brute = |s: &[Point]| {
            gt.iter()
                .map(|g| {
                    let d = s
                        .iter()
                        .map(|x| {
                            (0..3)
                                .map(|k| (x[k] as f64 - g[k] as f64).powi(2))
                                .sum::<f64>()
                        })
                        .fold(f64::INFINITY, f64::min)
                        .sqrt();
                    if d <= COVERAGE_HUBER {
                        d * d
                    } else {
                        COVERAGE_HUBER * (2.0 * d - COVERAGE_HUBER)
                    }
                })
                .sum::<f64>()
                / gt.len() as f64
        };
        let loss = coverage_loss(&student, &KdTree::new(&student), &gt, COVERAGE_HUBER);
        let exact = brute(&student);
        assert!(
            (loss.value - exact).abs() < 1e-9 * exact,
            "{} vs {exact}",
            loss.value
        );
        let h = 1e-3f32;
        for (i, axis) in [(0, 0), (13, 1), (41, 2), (79, 0)] {
            let (mut plus, mut minus) = (student.clone(), student.clone());
            plus[i][axis] += h;
            minus[i][axis] -= h;
            let numeric = (brute(&plus) - brute(&minus)) / (2.0 * h as f64);
            let analytic = loss.gradient[i * 3 + axis] as f64;
            assert!(
                (numeric - analytic).abs() < 1e-3 * numeric.abs().max(1e-2),
                "point {i} axis {axis}: {analytic} vs {numeric}"
            );
        }
        // A student on the ground truth covers it: no loss, no pull.
        let covered = coverage_loss(&gt, &KdTree::new(&gt), &gt, COVERAGE_HUBER);
        assert!(covered.value < 1e-12 && covered.gradient.iter().all(|&g| g == 0.0));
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
        let loss = point_wise_loss(&student, &KdTree::new(&student), &gt_keypoints).unwrap();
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
