//! How the stage's probabilities change the completion: points added where the network is
//! sure the scene holds a surface ([`fill_points`]), and completed points removed where it is
//! sure the scene is empty ([`prune`]).
//!
//! The diffusion and the refiner put some points where no surface is: off the scan, in slices
//! the scan shows empty. Scored against a ground truth from a few neighbouring scans (the real
//! frames' protocol) every such point costs accuracy; on the validation drives of that protocol
//! removing the points in slices below a probability of 0.005 lowered the CD by 1.4%
//! (docs/occupancy.md, the sixteenth round). The distance from the scan keeps what the scan
//! itself supports: a point near a return is never removed, nor is any point outside the
//! crop's cells or slices, which the network does not judge.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::spatial::nearest_distances;

use super::features::Grid;
use super::{OccupancyConfig, Prediction};

/// How the probabilities become points, and which completed points they remove.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FillSettings {
    /// A (cell, slice) is filled when its probability is above this.
    pub threshold: f32,
    /// A filled point is kept only when the completion has no point within this many metres.
    pub clearance: f32,
    /// A completed point in a crop slice whose probability is below this, and farther than
    /// `prune_distance` from the scan, is removed before the fill ([`prune`]); 0 removes none
    /// (a sidecar without the key, as before the sixteenth round).
    #[serde(default)]
    pub prune_threshold: f32,
    #[serde(default = "default_prune_distance")]
    pub prune_distance: f32,
}

fn default_prune_distance() -> f32 {
    0.2
}

impl FillSettings {
    /// A fill that removes nothing.
    pub fn fill_only(threshold: f32, clearance: f32) -> Self {
        Self {
            threshold,
            clearance,
            prune_threshold: 0.0,
            prune_distance: default_prune_distance(),
        }
    }

    /// Whether the stage prunes at all: a zero threshold removes nothing.
    pub fn prunes(&self) -> bool {
        self.prune_threshold > 0.0
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(Error::invalid(format!(
                "occupancy threshold must be in (0, 1), got {}",
                self.threshold
            )));
        }
        if !(self.clearance.is_finite() && self.clearance >= 0.0 && self.clearance <= 10.0) {
            return Err(Error::invalid(format!(
                "occupancy clearance must be in [0, 10] m, got {}",
                self.clearance
            )));
        }
        // A slice both emptied and filled would be a contradiction.
        if !(self.prune_threshold >= 0.0 && self.prune_threshold < self.threshold) {
            return Err(Error::invalid(format!(
                "occupancy prune threshold must be in [0, the fill threshold {}), got {} (from --occupancy-threshold and --occupancy-prune-threshold, or the network's sidecar; --occupancy-prune-threshold 0 turns the prune off)",
                self.threshold, self.prune_threshold
            )));
        }
        if !(self.prune_distance.is_finite()
            && self.prune_distance >= 0.0
            && self.prune_distance <= 10.0)
        {
            return Err(Error::invalid(format!(
                "occupancy prune distance must be in [0, 10] m, got {}",
                self.prune_distance
            )));
        }
        Ok(())
    }
}

/// The fill's points for a prediction: the candidates farther than the clearance from
/// `completion`.
pub(super) fn fill_points(
    prediction: &Prediction,
    config: &OccupancyConfig,
    completion: &[Point],
    fill: FillSettings,
) -> Result<Vec<Point>> {
    let candidates = candidate_points(prediction, config, fill.threshold);
    if candidates.is_empty() || completion.is_empty() {
        return Ok(candidates);
    }
    let distances = nearest_distances(&candidates, completion)?;
    Ok(candidates
        .into_iter()
        .zip(distances)
        .filter(|(_, d)| *d > fill.clearance as f64)
        .map(|(p, _)| p)
        .collect())
}

/// Four points per (cell, slice) whose probability is above `threshold`: a 2 × 2 grid a
/// quarter cell from the centre, at the predicted height; in cell, then slice order.
pub fn candidate_points(
    prediction: &Prediction,
    config: &OccupancyConfig,
    threshold: f32,
) -> Vec<Point> {
    let grid = Grid::new(config);
    let quarter = config.cell / 4.0;
    let slices = config.slices;
    let mut points = Vec::new();
    for (row, &cell) in prediction.cells.iter().enumerate() {
        let (x, y) = grid.centre(cell as usize);
        for k in 0..slices {
            let at = row * slices + k;
            let z = prediction.height[at];
            // Written so that a NaN probability or height (a broken network) fills nothing.
            if !(prediction.probability[at] > threshold && z.is_finite()) {
                continue;
            }
            for (dx, dy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                points.push([x + dx * quarter, y + dy * quarter, z]);
            }
        }
    }
    points
}

/// Removes from `completion`, in place and keeping the order of the rest, every point in a
/// crop (cell, slice) whose probability is below `fill.prune_threshold` and farther than
/// `fill.prune_distance` from every point of `scan`.
pub fn prune(
    prediction: &Prediction,
    config: &OccupancyConfig,
    scan: &[Point],
    completion: &mut Vec<Point>,
    fill: FillSettings,
) -> Result<()> {
    if !fill.prunes() || completion.is_empty() || prediction.cells.is_empty() {
        return Ok(());
    }
    let grid = Grid::new(config);
    let slices = config.slices;
    let rows = grid.rows(&prediction.cells);
    let doubtful: Vec<usize> = completion
        .iter()
        .enumerate()
        .filter(|(_, p)| {
            grid.locate_row(**p, &rows).is_some_and(|(row, k)| {
                prediction.probability[row * slices + k] < fill.prune_threshold
            })
        })
        .map(|(i, _)| i)
        .collect();
    if doubtful.is_empty() {
        return Ok(());
    }
    // Only scan points within the distance of the doubtful points' box can be near one of
    // them; the rest (a far or absurd return) are left out of the search.
    let margin = fill.prune_distance;
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for &i in &doubtful {
        for a in 0..3 {
            lo[a] = lo[a].min(completion[i][a] - margin);
            hi[a] = hi[a].max(completion[i][a] + margin);
        }
    }
    let near = |p: &Point| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
    let scan: Vec<Point> = scan.iter().filter(|p| near(p)).copied().collect();
    let mut remove = vec![false; completion.len()];
    if scan.is_empty() {
        doubtful.iter().for_each(|&i| remove[i] = true);
    } else {
        let points: Vec<Point> = doubtful.iter().map(|&i| completion[i]).collect();
        let distances = nearest_distances(&points, &scan)?;
        for (&i, d) in doubtful.iter().zip(distances) {
            remove[i] = d > margin as f64;
        }
    }
    let mut flags = remove.into_iter();
    completion.retain(|_| !flags.next().unwrap_or(false));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_are_four_per_slice_above_the_threshold_at_its_height() {
        let config = OccupancyConfig::tiny();
        let slices = config.slices;
        let mut probability = vec![0.1; 2 * slices];
        probability[3] = 0.9;
        probability[slices + 1] = 0.5; // at the threshold: not above it
        let height = vec![-1.25; 2 * slices];
        let prediction = Prediction {
            cells: vec![0, 5],
            probability,
            height,
        };
        let points = candidate_points(&prediction, &config, 0.5);
        assert_eq!(points.len(), 4);
        // A NaN probability or height fills nothing.
        let mut broken = prediction.clone();
        broken.probability[slices + 2] = f32::NAN;
        broken.probability[slices + 3] = 0.9;
        broken.height[slices + 3] = f32::NAN;
        assert_eq!(candidate_points(&broken, &config, 0.5), points);
        let grid = Grid::new(&config);
        let (x, y) = grid.centre(0);
        for p in &points {
            assert!(((p[0] - x).abs() - config.cell / 4.0).abs() < 1e-6);
            assert!(((p[1] - y).abs() - config.cell / 4.0).abs() < 1e-6);
            assert_eq!(p[2], -1.25);
        }
    }

    fn settings(prune_threshold: f32, prune_distance: f32) -> FillSettings {
        FillSettings {
            threshold: 0.5,
            clearance: 0.5,
            prune_threshold,
            prune_distance,
        }
    }

    /// `completion` after the prune.
    fn pruned(
        (config, prediction): &(OccupancyConfig, Prediction),
        scan: &[Point],
        completion: &[Point],
        fill: FillSettings,
    ) -> Vec<Point> {
        let mut kept = completion.to_vec();
        prune(prediction, config, scan, &mut kept, fill).unwrap();
        kept
    }

    /// Tiny grid, one crop cell holding the origin's column with its slices' probabilities.
    fn one_cell(probability_of_slice: impl Fn(usize) -> f32) -> (OccupancyConfig, Prediction) {
        let config = OccupancyConfig::tiny();
        let grid = Grid::new(&config);
        let (cell, _) = grid.locate([0.05, 0.05, config.min_z + 0.01]).unwrap();
        let prediction = Prediction {
            cells: vec![cell as u32],
            probability: (0..config.slices).map(probability_of_slice).collect(),
            height: vec![0.0; config.slices],
        };
        (config, prediction)
    }

    #[test]
    fn only_points_in_doubtful_crop_slices_far_from_the_scan_are_removed() {
        let cell = one_cell(|k| if k == 1 { 0.001 } else { 0.9 });
        let grid = Grid::new(&cell.0);
        let (z1, z2) = (grid.slice_centre(1), grid.slice_centre(2));
        let scan = vec![[0.05, 0.05, z1 + 0.05]];
        let outside = [cell.0.radius * 0.9, cell.0.radius * 0.9, z1];
        let completion = vec![
            [0.1, 0.1, z1],         // slice 1, 0.08 m from the scan: kept
            [0.05, 0.05, z1 - 0.1], // slice 1, 0.15 m from the scan: kept
            [0.05, 0.05, z1 - 0.3], // slice 1, 0.35 m from the scan: removed
            [0.15, 0.15, z2],       // slice 2 (probability 0.9): kept
            outside,                // not a crop cell: kept
            [0.05, 0.05, f32::NAN], // in no slice: kept
        ];
        let kept = pruned(&cell, &scan, &completion, settings(0.005, 0.2));
        let expected: Vec<&Point> = [0, 1, 3, 4, 5].iter().map(|&i| &completion[i]).collect();
        assert_eq!(kept.len(), expected.len());
        for (a, b) in kept.iter().zip(expected) {
            let same = |(x, y): (&f32, &f32)| x == y || (x.is_nan() && y.is_nan());
            assert!(a.iter().zip(b).all(same), "{a:?} against {b:?}");
        }
    }

    #[test]
    fn returns_far_outside_the_grid_are_not_searched() {
        let cell = one_cell(|_| 0.001);
        let z = Grid::new(&cell.0).slice_centre(1);
        let completion = [[0.05, 0.05, z], [0.7, 0.7, z]];
        // A return beyond any coordinate the search accepts, and one next to the second point.
        let scan = [[1e30, 0.0, 0.0], [0.7, 0.7, z + 0.05]];
        let fill = settings(0.005, 0.2);
        assert_eq!(pruned(&cell, &scan, &completion, fill), vec![[0.7, 0.7, z]]);
        // With no return near the grid, every doubtful point is farther than the distance.
        assert!(pruned(&cell, &scan[..1], &completion[..1], fill).is_empty());
    }

    #[test]
    fn a_zero_threshold_or_a_probability_at_it_removes_nothing() {
        let cell = one_cell(|_| 0.005);
        let z = Grid::new(&cell.0).slice_centre(1);
        let scan = [[5.0, 5.0, z]];
        let completion = [[0.05, 0.05, z]];
        for fill in [settings(0.0, 0.2), settings(0.005, 0.2)] {
            assert_eq!(
                pruned(&cell, &scan, &completion, fill),
                completion,
                "{fill:?}"
            );
        }
        assert!(pruned(&cell, &scan, &completion, settings(0.006, 0.2)).is_empty());
    }

    #[test]
    fn a_prune_at_or_above_the_fill_threshold_is_refused() {
        assert!(settings(0.005, 0.2).validate().is_ok());
        assert!(settings(0.5, 0.2).validate().is_err());
        assert!(settings(-0.1, 0.2).validate().is_err());
        assert!(settings(0.005, f32::NAN).validate().is_err());
        assert!(settings(0.005, 11.0).validate().is_err());
    }
}
