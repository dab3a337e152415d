//! Unseen-region metrics: how well a completion fills what the sensor did not see, which is what
//! completion exists for. CD and F-score over the whole ground truth reward returning the scan
//! itself; these look only at the part of the scene farther than `distance` from every scan
//! point.
//!
//! | key | definition |
//! | --- | --- |
//! | `unseen_share` | share of ground-truth points that are unseen (no scan point closer than `distance`) |
//! | `unseen_recall_0.2`, `unseen_recall_0.5` | share of the unseen ground truth with a predicted point closer than 0.2 / 0.5 m |
//! | `unseen_precision_0.2` | of the predicted points with no scan point closer than `distance`, the share with a ground-truth point closer than 0.2 m: hallucinated points lower it |
//!
//! Distances are strict `<`, as in [`super::fscore`]. A scan with no unseen ground truth (or no
//! predicted point off the scan) has `null` recall (precision), never 0.

use serde_json::{Value, json};

use crate::error::Result;
use crate::geometry::Point;
use crate::spatial::nearest_distances;

/// `--unseen-distance`'s default, metres.
pub const DEFAULT_UNSEEN_DISTANCE: f64 = 0.5;

/// The unseen-region metrics of one scan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct UnseenMetrics {
    pub unseen_share: f64,
    pub recall_0_2: Option<f64>,
    pub recall_0_5: Option<f64>,
    pub precision_0_2: Option<f64>,
}

/// The share of `distances` below `threshold`; `None` for no distances.
fn share_below(distances: impl Iterator<Item = f64>, threshold: f64) -> Option<f64> {
    let (mut below, mut n) = (0usize, 0usize);
    for d in distances {
        n += 1;
        below += usize::from(d < threshold);
    }
    (n > 0).then(|| below as f64 / n as f64)
}

impl UnseenMetrics {
    /// The metrics of `pred` against `gt`, with the nearest distances between them already
    /// computed (`pred_to_gt[i]` for `pred[i]`, `gt_to_pred[j]` for `gt[j]`), and `scan` the
    /// sensor's own points.
    pub fn new(
        pred: &[Point],
        gt: &[Point],
        scan: &[Point],
        pred_to_gt: &[f64],
        gt_to_pred: &[f64],
        distance: f64,
    ) -> Result<Self> {
        // An empty scan saw nothing: everything is unseen.
        let to_scan = |cloud: &[Point]| {
            if scan.is_empty() {
                Ok(vec![f64::INFINITY; cloud.len()])
            } else {
                nearest_distances(cloud, scan)
            }
        };
        let (gt_to_scan, pred_to_scan) = rayon::join(|| to_scan(gt), || to_scan(pred));
        let (gt_to_scan, pred_to_scan) = (gt_to_scan?, pred_to_scan?);
        let unseen_gt = || {
            gt_to_scan
                .iter()
                .zip(gt_to_pred)
                .filter(|(s, _)| **s >= distance)
                .map(|(_, p)| *p)
        };
        let unseen_share = unseen_gt().count() as f64 / gt.len() as f64;
        let off_scan_pred = pred_to_scan
            .iter()
            .zip(pred_to_gt)
            .filter(|(s, _)| **s >= distance)
            .map(|(_, g)| *g);
        Ok(Self {
            unseen_share,
            recall_0_2: share_below(unseen_gt(), 0.2),
            recall_0_5: share_below(unseen_gt(), 0.5),
            precision_0_2: share_below(off_scan_pred, 0.2),
        })
    }

    /// `unseen_share`, `unseen_recall_0.2`, `unseen_recall_0.5`, `unseen_precision_0.2` (`null`
    /// where undefined).
    pub fn columns(&self) -> Vec<(String, Value)> {
        vec![
            ("unseen_share".into(), json!(self.unseen_share)),
            ("unseen_recall_0.2".into(), json!(self.recall_0_2)),
            ("unseen_recall_0.5".into(), json!(self.recall_0_5)),
            ("unseen_precision_0.2".into(), json!(self.precision_0_2)),
        ]
    }

    /// The sequence values: each the mean over the scans where it is defined (`None` where no
    /// scan has it); `None` when no scan has unseen metrics at all.
    pub fn mean<'a>(scans: impl Iterator<Item = &'a UnseenMetrics> + Clone) -> Option<Self> {
        use super::mean_of_defined as mean;
        Some(Self {
            unseen_share: mean(scans.clone().map(|u| u.unseen_share))?,
            recall_0_2: mean(scans.clone().filter_map(|u| u.recall_0_2)),
            recall_0_5: mean(scans.clone().filter_map(|u| u.recall_0_5)),
            precision_0_2: mean(scans.filter_map(|u| u.precision_0_2)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::scene;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute_nearest(p: Point, cloud: &[Point]) -> f64 {
        cloud
            .iter()
            .map(|q| {
                let d: f64 = (0..3).map(|a| (p[a] as f64 - q[a] as f64).powi(2)).sum();
                d.sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn equal_a_brute_force_computation() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let gt = scene(&mut rng, 1500);
        // The scan sees one half of the scene; the prediction is the scan plus noisy guesses.
        let scan: Vec<Point> = gt.iter().filter(|p| p[0] > 0.0).copied().collect();
        let mut pred = scan.clone();
        pred.extend((0..400).map(|i| {
            let p = gt[i];
            [p[0] + rng.random_range(-0.4..0.4), p[1], p[2]]
        }));
        let pred_to_gt: Vec<f64> = pred.iter().map(|p| brute_nearest(*p, &gt)).collect();
        let gt_to_pred: Vec<f64> = gt.iter().map(|p| brute_nearest(*p, &pred)).collect();
        let distance = 0.5;
        let got =
            UnseenMetrics::new(&pred, &gt, &scan, &pred_to_gt, &gt_to_pred, distance).unwrap();
        let unseen: Vec<usize> = (0..gt.len())
            .filter(|&j| brute_nearest(gt[j], &scan) >= distance)
            .collect();
        let off: Vec<usize> = (0..pred.len())
            .filter(|&i| brute_nearest(pred[i], &scan) >= distance)
            .collect();
        assert!(
            unseen.len() > 100 && off.len() > 10,
            "{} {}",
            unseen.len(),
            off.len()
        );
        let share = |idx: &[usize], d: &[f64], t: f64| {
            idx.iter().filter(|&&j| d[j] < t).count() as f64 / idx.len() as f64
        };
        assert_eq!(got.unseen_share, unseen.len() as f64 / gt.len() as f64);
        assert_eq!(got.recall_0_2, Some(share(&unseen, &gt_to_pred, 0.2)));
        assert_eq!(got.recall_0_5, Some(share(&unseen, &gt_to_pred, 0.5)));
        assert_eq!(got.precision_0_2, Some(share(&off, &pred_to_gt, 0.2)));
    }

    #[test]
    fn a_scan_that_sees_everything_has_null_recall_and_the_mean_skips_it() {
        let gt = vec![[5.0f32, 0.0, 0.0], [6.0, 0.0, 0.0]];
        let d = [0.0, 0.0];
        let full = UnseenMetrics::new(&gt, &gt, &gt, &d, &d, 0.5).unwrap();
        assert_eq!(full.unseen_share, 0.0);
        assert_eq!((full.recall_0_2, full.precision_0_2), (None, None));
        let json: serde_json::Map<String, Value> = full.columns().into_iter().collect();
        assert!(json["unseen_recall_0.2"].is_null());
        let other = UnseenMetrics {
            unseen_share: 0.5,
            recall_0_2: Some(0.4),
            recall_0_5: Some(0.8),
            precision_0_2: Some(0.6),
        };
        let m = UnseenMetrics::mean([full, other].iter()).unwrap();
        assert_eq!(m.unseen_share, 0.25);
        assert_eq!((m.recall_0_2, m.precision_0_2), (Some(0.4), Some(0.6)));
        assert!(UnseenMetrics::mean([].iter()).is_none());
        // An empty scan saw nothing: every ground-truth point is unseen.
        let empty = UnseenMetrics::new(&gt, &gt, &[], &d, &d, 0.5).unwrap();
        assert_eq!((empty.unseen_share, empty.recall_0_2), (1.0, Some(1.0)));
    }
}
