//! Known-space metrics: CD, precision and F-score over the predicted points that the scans
//! which built the ground truth observed, the way SemanticKITTI's scene-completion benchmark
//! scores only the voxels its accumulated scans saw.
//!
//! A ground truth accumulated from a few scans says nothing about the space none of its beams
//! reached: behind a parked car, a side street, the far side of a wall. A predicted point there
//! is not wrong, it is unverifiable, yet plain precision counts it as a miss; on simulated
//! drives scored like the real frames the true scene itself falls below the raw scan's
//! precision (`docs/true-scene.md`). Here a predicted point counts against the ground truth
//! only where a beam of one of those scans passed through it or stopped on it.
//!
//! | key | definition |
//! | --- | --- |
//! | `known_share` | share of the predicted points in known space |
//! | `known_cd` | (mean distance of the known predicted points to the ground truth + mean distance of the ground truth to the whole prediction) / 2 |
//! | `known_precision`, `known_fscore` | `precision` and `fscore` (areas over 0.05-0.1 m) with the known predicted points only; recall is unchanged |
//!
//! The ground truth's side is the whole prediction's, as in CD: a ground-truth point is always
//! known (a scan saw it). A scan with no predicted point in known space has `null` values.

use serde_json::{Value, json};

use super::fscore::precision_recall_from_distances;
use crate::error::{Error, Result};
use crate::geometry::{Point, Pose};

/// `--known-margin`'s default, metres: a beam that stopped this much short of a point still
/// counts as reaching it (the surface a return sampled, and the few centimetres behind it).
pub const DEFAULT_KNOWN_MARGIN: f32 = 0.5;

/// Azimuth columns and elevation rows of the range image: 0.4° cells, ±40° of elevation
/// (an HDL-64E spans +2° to −25°, a 128-beam sensor about ±22°).
const COLUMNS: usize = 900;
const ROWS: usize = 200;
const CELL_RADIANS: f64 = 0.4 * std::f64::consts::PI / 180.0;

/// Column, row and distance of a sensor-frame point; `None` outside the image's elevations or
/// at the sensor itself (a "no return" point at the origin is no return, and no beam reaches
/// the sensor's own position).
fn cell_of(p: Point) -> Option<(usize, usize, f64)> {
    let [x, y, z] = p.map(f64::from);
    let horizontal = x.hypot(y);
    let distance = horizontal.hypot(z);
    if !(distance.is_finite() && distance > 0.0) {
        return None;
    }
    let unit = (y.atan2(x) + std::f64::consts::PI) / std::f64::consts::TAU;
    let column = ((unit * COLUMNS as f64) as usize).min(COLUMNS - 1);
    let row = (z.atan2(horizontal) / CELL_RADIANS).floor() + (ROWS / 2) as f64;
    (0.0..ROWS as f64)
        .contains(&row)
        .then_some((column, row as usize, distance))
}

/// What one scan observed: the farthest return in each cell of its range image.
#[derive(Debug, Clone)]
pub struct ObservedSpace {
    /// `[column * ROWS + row]`, metres; 0 where no beam returned.
    reach: Vec<f32>,
    /// The farthest return of all: nothing beyond it was observed.
    max_reach: f32,
}

impl ObservedSpace {
    /// The range image of a sensor-frame scan.
    pub fn from_scan(scan: &[Point]) -> Self {
        let mut reach = vec![0.0f32; COLUMNS * ROWS];
        for &p in scan {
            if let Some((column, row, distance)) = cell_of(p) {
                let cell = &mut reach[column * ROWS + row];
                *cell = cell.max(distance as f32);
            }
        }
        let max_reach = reach.iter().copied().fold(0.0, f32::max);
        Self { reach, max_reach }
    }

    /// Whether a beam reached the sensor-frame point `p`: the farthest return of its cell, or
    /// of the cell above or below it (beams lie 0.33-0.5° apart, so a point between two rings
    /// has none in its own cell), is at least as far as `p` less `margin`. Taking the farthest
    /// of three cells counts a little of the space just behind an occluding edge as observed.
    pub fn observes(&self, p: Point, margin: f32) -> bool {
        let Some((column, row, distance)) = cell_of(p) else {
            return false;
        };
        let reach = [-1isize, 0, 1]
            .iter()
            .map(|d| {
                let r = (row as isize + d).clamp(0, ROWS as isize - 1) as usize;
                self.reach[column * ROWS + r]
            })
            .fold(0.0f32, f32::max);
        reach > 0.0 && f64::from(reach) >= distance - f64::from(margin)
    }
}

/// One scan of the drive as an observer: its pose and what it saw.
#[derive(Debug, Clone)]
pub struct Observer {
    pub timestamp_nanos: u64,
    /// Points of its scan (what `map` counted in).
    pub points: usize,
    pub world_from_lidar: Pose,
    lidar_from_world: Pose,
    space: ObservedSpace,
}

impl Observer {
    /// Errors on a pose that cannot be inverted.
    pub fn new(timestamp_nanos: u64, world_from_lidar: Pose, scan: &[Point]) -> Result<Self> {
        let lidar_from_world = world_from_lidar.inverse().ok_or_else(|| {
            Error::invalid(format!(
                "scan at {timestamp_nanos} ns: its pose cannot be inverted"
            ))
        })?;
        Ok(Self {
            timestamp_nanos,
            points: scan.len(),
            world_from_lidar,
            lidar_from_world,
            space: ObservedSpace::from_scan(scan),
        })
    }

    fn origin(&self) -> nalgebra::Vector3<f64> {
        self.world_from_lidar.translation()
    }
}

/// The scans that built a file's ground truth, as observers: every scan, or with
/// `leave_one_out` every scan but the one evaluated (`map --leave-one-out`).
#[derive(Debug, Clone)]
pub struct KnownSpace {
    pub observers: Vec<Observer>,
    pub leave_one_out: bool,
    pub margin: f32,
}

impl KnownSpace {
    /// For each point of the prediction of the scan at `timestamp_nanos` (in that scan's
    /// frame), whether an observer saw it. Errors when no observer has that stamp.
    pub fn known(&self, timestamp_nanos: u64, prediction: &[Point]) -> Result<Vec<bool>> {
        use rayon::prelude::*;
        let k = self
            .observers
            .iter()
            .position(|o| o.timestamp_nanos == timestamp_nanos)
            .ok_or_else(|| {
                Error::invalid(format!(
                    "known space: none of the {} scans has this timestamp",
                    self.observers.len()
                ))
            })?;
        let this = &self.observers[k];
        let extent = prediction
            .iter()
            .map(|p| f64::from(crate::geometry::norm(*p)))
            .fold(0.0, f64::max);
        // Only the scans whose beams can reach the prediction are asked (by the triangle
        // inequality; a centimetre of slack for f32 rounding), each with the transform from the
        // evaluated scan's frame to its own.
        let asked: Vec<(&ObservedSpace, Pose)> = self
            .observers
            .iter()
            .enumerate()
            .filter(|(j, o)| {
                (*j != k || !self.leave_one_out)
                    && (o.origin() - this.origin()).norm()
                        <= extent + f64::from(o.space.max_reach + self.margin) + 0.01
            })
            .map(|(_, o)| (&o.space, o.lidar_from_world.compose(&this.world_from_lidar)))
            .collect();
        Ok(prediction
            .par_iter()
            .map(|&p| {
                asked
                    .iter()
                    .any(|(space, there)| space.observes(there.transform_point(p), self.margin))
            })
            .collect())
    }
}

/// The known-space metrics of one scan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct KnownSpaceMetrics {
    pub known_share: f64,
    pub cd: Option<f64>,
    pub precision: Option<f64>,
    pub fscore: Option<f64>,
}

impl KnownSpaceMetrics {
    /// The metrics of a prediction whose points are `known`, with the nearest distances
    /// between prediction and ground truth already computed.
    pub fn new(known: &[bool], pred_to_gt: &[f64], gt_to_pred: &[f64]) -> Result<Self> {
        if known.len() != pred_to_gt.len() {
            return Err(Error::invalid(format!(
                "known space: {} flags for {} predicted points",
                known.len(),
                pred_to_gt.len()
            )));
        }
        let kept: Vec<f64> = pred_to_gt
            .iter()
            .zip(known)
            .filter(|(_, k)| **k)
            .map(|(d, _)| *d)
            .collect();
        let known_share = kept.len() as f64 / known.len().max(1) as f64;
        if kept.is_empty() {
            return Ok(Self {
                known_share,
                cd: None,
                precision: None,
                fscore: None,
            });
        }
        let pr = precision_recall_from_distances(&kept, gt_to_pred)?;
        Ok(Self {
            known_share,
            cd: Some((crate::spatial::mean(&kept) + crate::spatial::mean(gt_to_pred)) / 2.0),
            precision: Some(pr.precision),
            fscore: Some(pr.fscore),
        })
    }

    /// `known_share`, `known_cd`, `known_precision`, `known_fscore` (`null` where undefined).
    pub fn columns(&self) -> Vec<(String, Value)> {
        vec![
            ("known_share".into(), json!(self.known_share)),
            ("known_cd".into(), json!(self.cd)),
            ("known_precision".into(), json!(self.precision)),
            ("known_fscore".into(), json!(self.fscore)),
        ]
    }

    /// The sequence values: each the mean over the scans where it is defined; `None` when no
    /// scan has known-space metrics.
    pub fn mean<'a>(scans: impl Iterator<Item = &'a KnownSpaceMetrics> + Clone) -> Option<Self> {
        use super::mean_of_defined as mean;
        Some(Self {
            known_share: mean(scans.clone().map(|k| k.known_share))?,
            cd: mean(scans.clone().filter_map(|k| k.cd)),
            precision: mean(scans.clone().filter_map(|k| k.precision)),
            fscore: mean(scans.filter_map(|k| k.fscore)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::fscore::precision_recall_from_distances;
    use nalgebra::{UnitQuaternion, Vector3};

    /// The point at `azimuth`, `elevation` (degrees) and `distance` (metres) from the sensor.
    fn spherical(azimuth: f64, elevation: f64, distance: f64) -> Point {
        let (a, e) = (azimuth.to_radians(), elevation.to_radians());
        [
            (distance * e.cos() * a.cos()) as f32,
            (distance * e.cos() * a.sin()) as f32,
            (distance * e.sin()) as f32,
        ]
    }

    /// A wall at x = `at` over ±10° of azimuth, its beams 0.8° apart in elevation (every other
    /// 0.4° row) from −4.6° to +4.2°.
    fn wall(at: f64) -> Vec<Point> {
        let mut points = Vec::new();
        for i in 0..100 {
            let azimuth = -10.0 + 0.2 * i as f64;
            for j in 0..12 {
                let elevation = -4.6 + 0.8 * j as f64;
                let d = at / (azimuth.to_radians().cos() * elevation.to_radians().cos());
                points.push(spherical(azimuth, elevation, d));
            }
        }
        points
    }

    #[test]
    fn a_scan_observes_free_space_and_surfaces_not_what_lies_behind() {
        let mut scan = wall(10.0);
        scan.push(spherical(180.0, -39.8, 30.0)); // one far return in the lowest row
        let space = ObservedSpace::from_scan(&scan);
        let cases = [
            (spherical(0.1, 0.2, 5.0), true),  // in front of the wall, on a beam
            (spherical(0.1, 0.2, 9.99), true), // on it
            (spherical(0.1, 0.2, 10.4), true), // within the margin behind it
            (spherical(0.1, 0.2, 12.0), false), // behind it
            (spherical(0.1, 0.6, 5.0), true),  // between two beams: the rows beside it decide
            (spherical(0.1, 0.6, 12.0), false), // behind, between beams
            (spherical(0.1, 6.6, 5.0), false), // 2° above the top beam: no return near it
            (spherical(90.0, 0.2, 0.3), false), // where no beam returned, even next to the sensor
            (spherical(90.0, 0.2, 5.0), false), //
            (spherical(180.0, -60.0, 5.0), false), // below the image: not the −39.8° row
            (spherical(180.0, -39.9, 5.0), true), // in that row, in front of its return
        ];
        for (p, want) in cases {
            assert_eq!(space.observes(p, 0.5), want, "{p:?}");
        }
        assert!(!space.observes(spherical(0.1, 0.2, 10.4), 0.3));
        assert!(!space.observes([0.0, 0.0, 0.0], 0.5));
        assert!((space.max_reach - 30.0).abs() < 1e-4);
    }

    fn translated(x: f64, y: f64, yaw_degrees: f64) -> Pose {
        Pose::from_translation_rotation(
            Vector3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_degrees.to_radians()),
        )
    }

    #[test]
    fn the_other_scans_observe_through_their_poses_and_leave_one_out_drops_the_scan_itself() {
        // Scan 1 sees a wall at world x = 10 from the origin. Scan 2 stands at world (5, 0),
        // turned by 90°, and sees the same wall 5 m away along its own −y axis.
        let first = Observer::new(1, Pose::identity(), &wall(10.0)).unwrap();
        let turned: Vec<Point> = wall(5.0)
            .iter()
            .map(|&p| translated(0.0, 0.0, -90.0).transform_point(p))
            .collect();
        let second = Observer::new(2, translated(5.0, 0.0, 90.0), &turned).unwrap();
        let empty = Observer::new(3, Pose::identity(), &[]).unwrap();
        // In scan 1's frame: 7 m ahead (in front of the wall for both), 12 m (behind it), and
        // 8 m to the side (seen by neither).
        let prediction = [[7.0, 0.0, 0.0], [12.0, 0.0, 0.0], [0.0, 8.0, 0.0]];
        let space = |observers: Vec<Observer>, leave_one_out| KnownSpace {
            observers,
            leave_one_out,
            margin: 0.5,
        };
        let both = space(vec![first.clone(), second.clone()], true);
        assert_eq!(both.known(1, &prediction).unwrap(), [true, false, false]);
        // Only scan 1 saw it, and leave-one-out leaves scan 1 out.
        let alone = space(vec![first.clone(), empty.clone()], true);
        assert_eq!(alone.known(1, &prediction).unwrap(), [false, false, false]);
        let own = space(vec![first, empty], false);
        assert_eq!(own.known(1, &prediction).unwrap(), [true, false, false]);
        // Scan 2's prediction, in its own frame: 2 m ahead of it (its −y after the turn) is the
        // point 7 m ahead of scan 1.
        assert_eq!(both.known(2, &[[0.0, -2.0, 0.0]]).unwrap(), [true]);
        let err = both.known(9, &prediction).unwrap_err().to_string();
        assert!(err.contains("none of the 2 scans"), "{err}");
    }

    #[test]
    fn the_metrics_score_the_known_points_against_the_whole_ground_truth() {
        let pred_to_gt = [0.01, 0.02, 0.5, 3.0, 0.07];
        let gt_to_pred = [0.0, 0.03, 0.2, 0.09];
        let known = [true, true, false, false, true];
        let m = KnownSpaceMetrics::new(&known, &pred_to_gt, &gt_to_pred).unwrap();
        assert_eq!(m.known_share, 3.0 / 5.0);
        let side = (0.01 + 0.02 + 0.07) / 3.0;
        let truth_side = (0.0 + 0.03 + 0.2 + 0.09) / 4.0;
        assert!((m.cd.unwrap() - (side + truth_side) / 2.0).abs() < 1e-15);
        let pr = precision_recall_from_distances(&[0.01, 0.02, 0.07], &gt_to_pred).unwrap();
        assert_eq!(
            (m.precision, m.fscore),
            (Some(pr.precision), Some(pr.fscore))
        );
        // Every point known: the plain metrics.
        let all = KnownSpaceMetrics::new(&[true; 5], &pred_to_gt, &gt_to_pred).unwrap();
        let plain = precision_recall_from_distances(&pred_to_gt, &gt_to_pred).unwrap();
        assert_eq!(all.precision, Some(plain.precision));
        // None known: undefined, not 0; and the sequence mean skips it.
        let none = KnownSpaceMetrics::new(&[false; 5], &pred_to_gt, &gt_to_pred).unwrap();
        assert_eq!(
            (none.known_share, none.cd, none.precision),
            (0.0, None, None)
        );
        let mean = KnownSpaceMetrics::mean([m, none].iter()).unwrap();
        assert_eq!(mean.known_share, 0.3);
        assert_eq!(mean.cd, m.cd);
        assert!(KnownSpaceMetrics::mean([].iter()).is_none());
        assert!(KnownSpaceMetrics::new(&[true; 4], &pred_to_gt, &gt_to_pred).is_err());
        let keys: Vec<String> = m.columns().into_iter().map(|(k, _)| k).collect();
        assert_eq!(
            keys,
            ["known_share", "known_cd", "known_precision", "known_fscore"]
        );
    }
}
