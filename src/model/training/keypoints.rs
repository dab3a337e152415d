//! Key points for the point-wise structural loss (paper §4.2): ground-truth points of high
//! curvature (the surface variation of their K = 180 neighbourhood), drawn from a random
//! candidate fraction, or by the ablations' other rules ([`KeypointMode`]).

use std::fmt;
use std::str::FromStr;

use nalgebra::Matrix3;
use rand::seq::index;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;

use crate::model::preprocess::farthest_point_sample;
use crate::spatial::KdTree;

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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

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
}
