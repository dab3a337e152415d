//! Small synthetic scenes for tests and benchmarks: a ground plane and boxes sampled densely
//! as ground truth, and a ring-like subset of them as the scan, as a spinning LiDAR sees it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::Point;

use super::train::TrainingPair;

/// Ground height below the sensor, metres.
const GROUND_Z: f32 = -1.7;

/// A scene within `extent` metres (square), surfaces sampled every `spacing` metres; the scan
/// keeps the points near `rings` elevation angles between −24° and +2°.
pub fn synthetic_pair(seed: u64, extent: f32, spacing: f32, rings: usize) -> TrainingPair {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ground_truth = Vec::new();
    let steps = (2.0 * extent / spacing) as i32;
    let jitter = spacing * 0.3;
    for i in 0..steps {
        for j in 0..steps {
            let x = -extent + (i as f32 + 0.5) * spacing + rng.random_range(-jitter..jitter);
            let y = -extent + (j as f32 + 0.5) * spacing + rng.random_range(-jitter..jitter);
            ground_truth.push([x, y, GROUND_Z + rng.random_range(-0.02..0.02)]);
        }
    }
    let boxes = 4 + (seed % 3) as usize;
    for _ in 0..boxes {
        let distance = rng.random_range(0.25 * extent..0.8 * extent);
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        let (cx, cy) = (distance * angle.cos(), distance * angle.sin());
        let (sx, sy) = (
            rng.random_range(0.1 * extent..0.3 * extent),
            rng.random_range(0.05 * extent..0.2 * extent),
        );
        let height = rng.random_range(1.0..3.0);
        sample_box(
            &mut ground_truth,
            [cx, cy],
            [sx, sy],
            height,
            spacing,
            &mut rng,
        );
    }
    let scan = ring_subset(&ground_truth, rings, &mut rng);
    TrainingPair { scan, ground_truth }
}

fn sample_box(
    out: &mut Vec<Point>,
    center: [f32; 2],
    size: [f32; 2],
    height: f32,
    spacing: f32,
    rng: &mut ChaCha8Rng,
) {
    let (x0, x1) = (center[0] - size[0] / 2.0, center[0] + size[0] / 2.0);
    let (y0, y1) = (center[1] - size[1] / 2.0, center[1] + size[1] / 2.0);
    let top = GROUND_Z + height;
    let n = |len: f32| ((len / spacing).ceil() as usize).max(1);
    let mut jitter = || rng.random_range(-0.01f32..0.01);
    for k in 0..n(height) {
        let z = GROUND_Z + (k as f32 + 0.5) * spacing;
        for i in 0..n(size[0]) {
            let x = x0 + (i as f32 + 0.5) * spacing;
            out.push([x, y0 + jitter(), z]);
            out.push([x, y1 + jitter(), z]);
        }
        for i in 0..n(size[1]) {
            let y = y0 + (i as f32 + 0.5) * spacing;
            out.push([x0 + jitter(), y, z]);
            out.push([x1 + jitter(), y, z]);
        }
    }
    for i in 0..n(size[0]) {
        for j in 0..n(size[1]) {
            out.push([
                x0 + (i as f32 + 0.5) * spacing,
                y0 + (j as f32 + 0.5) * spacing,
                top + jitter(),
            ]);
        }
    }
}

/// Points whose elevation is within a tenth of the beam spacing of one of `rings` beam
/// angles, with 1 cm noise.
fn ring_subset(points: &[Point], rings: usize, rng: &mut ChaCha8Rng) -> Vec<Point> {
    let (lo, hi) = (-24f32.to_radians(), 2f32.to_radians());
    let step = (hi - lo) / (rings.max(2) - 1) as f32;
    let tolerance = 0.1 * step;
    points
        .iter()
        .filter(|p| {
            let elevation = p[2].atan2((p[0] * p[0] + p[1] * p[1]).sqrt());
            let k = ((elevation - lo) / step).round();
            k >= 0.0 && k < rings as f32 && (elevation - (lo + k * step)).abs() < tolerance
        })
        .map(|p| {
            [
                p[0] + rng.random_range(-0.01..0.01),
                p[1] + rng.random_range(-0.01..0.01),
                p[2],
            ]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_is_a_sparse_subset_of_the_ground_truth() {
        let pair = synthetic_pair(1, 12.0, 0.2, 16);
        assert!(
            pair.ground_truth.len() > 10_000,
            "{}",
            pair.ground_truth.len()
        );
        assert!(pair.scan.len() > 300, "{}", pair.scan.len());
        assert!(pair.scan.len() * 5 < pair.ground_truth.len());
        assert_eq!(synthetic_pair(1, 12.0, 0.2, 16).scan, pair.scan);
    }
}
