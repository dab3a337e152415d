//! Precision, recall and F-score over distance thresholds, summarised as the area under each
//! curve, as LiDiff's `PrecisionRecall` does (REFERENCE.md §4).
//!
//! For each threshold `t` of `linspace(0.05, 0.1, 100)` (numpy's values, metres):
//! precision `p(t)` = fraction of predicted points whose nearest ground-truth point is *closer
//! than* `t` (strict), recall `r(t)` = fraction of ground-truth points with a predicted point
//! closer than `t`, and `f(t) = 2 p r / (p + r)`, or 0 when `p` or `r` is 0. Each curve is
//! integrated with scipy's composite Simpson rule (`scipy.integrate.simpson`, which for an even
//! number of samples uses Cartwright's correction on the last interval) and divided by the
//! integral of the constant 1, so a perfect prediction scores 1. LiDiff reports the same
//! quantities in percent (×100). A sequence value is the mean over scans, which equals the
//! area under the mean curve because the rule is linear.

use crate::error::{Error, Result};
use crate::geometry::Point;

/// First distance threshold, metres.
pub const THRESHOLD_MIN: f64 = 0.05;
/// Last distance threshold, metres.
pub const THRESHOLD_MAX: f64 = 0.1;
/// Number of thresholds.
pub const THRESHOLD_COUNT: usize = 100;

/// The thresholds exactly as `numpy.linspace(0.05, 0.1, 100)` computes them.
pub fn thresholds() -> [f64; THRESHOLD_COUNT] {
    let step = (THRESHOLD_MAX - THRESHOLD_MIN) / (THRESHOLD_COUNT - 1) as f64;
    let mut t = [0.0; THRESHOLD_COUNT];
    for (i, slot) in t.iter_mut().enumerate() {
        *slot = i as f64 * step + THRESHOLD_MIN;
    }
    t[THRESHOLD_COUNT - 1] = THRESHOLD_MAX;
    t
}

/// Weights of scipy's composite Simpson rule for `n` equally spaced samples, in units of the
/// spacing: plain Simpson for odd `n`; for even `n`, Simpson on the first `n - 1` samples and
/// Cartwright's three-point correction for the last interval (weights 5/12, 2/3, -1/12).
pub fn simpson_weights(n: usize) -> Vec<f64> {
    let mut w = vec![0.0; n];
    match n {
        0 => {}
        1 => w[0] = 0.0,
        2 => {
            w[0] = 0.5;
            w[1] = 0.5;
        }
        _ => {
            // Simpson panels over samples 0..=last_odd_end.
            let end = if n.is_multiple_of(2) { n - 2 } else { n - 1 };
            for panel in (0..end).step_by(2) {
                w[panel] += 1.0 / 3.0;
                w[panel + 1] += 4.0 / 3.0;
                w[panel + 2] += 1.0 / 3.0;
            }
            if n.is_multiple_of(2) {
                w[n - 1] += 5.0 / 12.0;
                w[n - 2] += 2.0 / 3.0;
                w[n - 3] -= 1.0 / 12.0;
            }
        }
    }
    w
}

/// Areas under the precision, recall and F-score curves, each in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PrecisionRecall {
    pub precision: f64,
    pub recall: f64,
    pub fscore: f64,
}

/// For each threshold, the fraction of `distances` strictly below it.
fn fractions_below(distances: &[f64], t: &[f64; THRESHOLD_COUNT]) -> [f64; THRESHOLD_COUNT] {
    // below[j] counts distances whose first threshold above them is t[j].
    let mut first_above = [0u64; THRESHOLD_COUNT + 1];
    for &d in distances {
        first_above[t.partition_point(|&x| x <= d)] += 1;
    }
    let mut out = [0.0; THRESHOLD_COUNT];
    let mut running = 0u64;
    for (k, slot) in out.iter_mut().enumerate() {
        running += first_above[k];
        *slot = running as f64 / distances.len() as f64;
    }
    out
}

/// Precision/recall/F-score areas from nearest-neighbour distances: `pred_to_gt` holds, for
/// each predicted point, its distance to the ground truth, `gt_to_pred` the reverse. Errors on
/// an empty or NaN distance list.
pub fn precision_recall_from_distances(
    pred_to_gt: &[f64],
    gt_to_pred: &[f64],
) -> Result<PrecisionRecall> {
    for (what, d) in [("prediction", pred_to_gt), ("ground truth", gt_to_pred)] {
        if d.is_empty() {
            return Err(Error::invalid(format!(
                "precision/recall: the {what} has no points"
            )));
        }
        if d.iter().any(|x| x.is_nan()) {
            return Err(Error::invalid(format!(
                "precision/recall: NaN distance in the {what}"
            )));
        }
    }
    let t = thresholds();
    let precision = fractions_below(pred_to_gt, &t);
    let recall = fractions_below(gt_to_pred, &t);
    let fscore: Vec<f64> = precision
        .iter()
        .zip(&recall)
        .map(|(&p, &r)| {
            if p == 0.0 || r == 0.0 {
                0.0
            } else {
                2.0 * p * r / (p + r)
            }
        })
        .collect();
    let w = simpson_weights(THRESHOLD_COUNT);
    let norm: f64 = w.iter().sum();
    let area = |curve: &[f64]| curve.iter().zip(&w).map(|(v, w)| v * w).sum::<f64>() / norm;
    Ok(PrecisionRecall {
        precision: area(&precision),
        recall: area(&recall),
        fscore: area(&fscore),
    })
}

/// Precision/recall/F-score areas of a predicted cloud against ground truth.
pub fn precision_recall_fscore(pred: &[Point], gt: &[Point]) -> Result<PrecisionRecall> {
    let both = crate::spatial::chamfer_distances(pred, gt)?;
    precision_recall_from_distances(&both.a_to_b, &both.b_to_a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_match_numpy_linspace() {
        let t = thresholds();
        assert_eq!(t[0], 0.05);
        assert_eq!(t[99], 0.1);
        // numpy: arange(100) * step + start.
        assert_eq!(t[1], 0.05050505050505051);
        assert_eq!(t[98], 0.0994949494949495);
    }

    #[test]
    fn simpson_weights_match_scipy() {
        // scipy.integrate.simpson(np.eye(100)[i], dx=1) for i = 0..4 and 95..99.
        let w = simpson_weights(100);
        let want_head = [1.0 / 3.0, 4.0 / 3.0, 2.0 / 3.0, 4.0 / 3.0, 2.0 / 3.0];
        let want_tail = [4.0 / 3.0, 2.0 / 3.0, 1.25, 1.0, 5.0 / 12.0];
        for (g, w) in w[..5].iter().zip(want_head) {
            assert!((g - w).abs() < 1e-15);
        }
        for (g, w) in w[95..].iter().zip(want_tail) {
            assert!((g - w).abs() < 1e-15);
        }
        assert!((w.iter().sum::<f64>() - 99.0).abs() < 1e-12);
        let odd = simpson_weights(5);
        assert_eq!(
            odd,
            vec![1.0 / 3.0, 4.0 / 3.0, 2.0 / 3.0, 4.0 / 3.0, 1.0 / 3.0]
        );
    }

    #[test]
    fn perfect_empty_and_partial_predictions() {
        let zeros = vec![0.0; 10];
        let perfect = precision_recall_from_distances(&zeros, &zeros).unwrap();
        assert!((perfect.precision - 1.0).abs() < 1e-12 && (perfect.fscore - 1.0).abs() < 1e-12);
        let far = vec![1.0; 10];
        let none = precision_recall_from_distances(&far, &zeros).unwrap();
        assert_eq!(none.precision, 0.0);
        assert_eq!(none.fscore, 0.0);
        assert!((none.recall - 1.0).abs() < 1e-12);
        // Half the predicted points well inside every threshold, half outside all of them.
        let half: Vec<f64> = (0..10)
            .map(|i| if i % 2 == 0 { 0.01 } else { 0.5 })
            .collect();
        let pr = precision_recall_from_distances(&half, &zeros).unwrap();
        assert!((pr.precision - 0.5).abs() < 1e-12);
        assert!((pr.fscore - 2.0 / 3.0).abs() < 1e-12);
        assert!(precision_recall_from_distances(&[], &zeros).is_err());
        assert!(precision_recall_from_distances(&[f64::NAN], &zeros).is_err());
    }

    #[test]
    fn threshold_comparison_is_strict() {
        // A distance equal to the first threshold is not below it.
        let at = vec![THRESHOLD_MIN];
        let zeros = vec![0.0];
        let pr = precision_recall_from_distances(&at, &zeros).unwrap();
        let w = simpson_weights(THRESHOLD_COUNT);
        let want = (w.iter().sum::<f64>() - w[0]) / w.iter().sum::<f64>();
        assert!((pr.precision - want).abs() < 1e-12);
    }
}
