//! Scene-completion metrics: a completed scan (the *prediction*) against its *ground truth*.
//!
//! Completion quality is what the project claims, so each number means what the reference
//! evaluation (LiDiff's code, used by the ScoreLiDAR paper; REFERENCE.md §4) means by it, and
//! is an error, never a silent zero, where it is undefined.
//!
//! | metric | definition | module |
//! | --- | --- | --- |
//! | CD | `(mean NN distance gt→pred + mean NN distance pred→gt) / 2`, Euclidean, metres; exact nearest neighbours | [`chamfer`], over [`crate::spatial`] |
//! | JSD (BEV) | 0.5 m histogram over [−50, 50]³ (numpy `histogramdd` bins), clipped to 1, summed over z, normalised; Jensen-Shannon distance, natural log (scipy `jensenshannon`) | [`histogram`] |
//! | JSD (3-D) | the same histogram unclipped, per voxel (the reference's `bev=False`) | [`histogram`] |
//! | IoU @ 0.5/0.2/0.1 m | occupied `floor(p / v)` voxels of points within ±50 m (metric); TP/FP/FN summed over the sequence | [`iou`] |
//! | precision / recall / F-score | fraction of points with a NN closer than `t`, `t` in `linspace(0.05, 0.1, 100)`; Simpson area under the curve over the area of a perfect curve, in [0, 1] (LiDiff prints ×100) | [`fscore`] |
//! | EMD | mean distance of the optimal one-to-one matching between seeded random subsamples of at most N points (default 1024), exact; a cloud of at most N points is used whole | [`mod@emd`] |
//!
//! Sequence values ([`SequenceMetrics`]) are means of the per-scan values, except IoU, which is
//! computed from TP/FP/FN summed over the scans.
//!
//! Inputs must be non-empty with finite coordinates (NaN is an error naming the point), and
//! each cloud needs at least one point within ±50 m (else the histograms, and JSD, are
//! undefined). A scan without ground truth is not evaluated; the caller records it with
//! [`SequenceMetrics::skip`] so that the summary reports it.

pub mod benchmark;
pub mod emd;
pub mod fscore;
pub mod histogram;
pub mod iou;
pub mod known_space;
pub mod plot;
pub mod sequence;
pub mod unseen;

use rayon::prelude::*;
use serde_json::{Map, Value, json};

use crate::error::{Error, Result};
use crate::geometry::Point;

pub use crate::spatial::{ChamferDistances, chamfer_distances, nearest_distances, validate_cloud};
pub use benchmark::benchmark;
pub use emd::{DEFAULT_EMD_POINTS, emd, emd_approximate};
pub use fscore::{PrecisionRecall, precision_recall_from_distances, precision_recall_fscore};
pub use histogram::{VoxelHistogram, jsd_3d, jsd_bev};
pub use iou::{VoxelCounts, iou_counts};
pub use known_space::{DEFAULT_KNOWN_MARGIN, KnownSpace, KnownSpaceMetrics, Observer};
pub use plot::{DistanceHistogram, RunPoint, plot_runs, plot_scans};
pub use sequence::{SequenceMetrics, SequenceSummary, SkippedScan};
pub use unseen::{DEFAULT_UNSEEN_DISTANCE, UnseenMetrics};

/// Chamfer distance as the reference evaluation defines it (REFERENCE.md §4): the mean
/// Euclidean nearest-neighbour distance from `a` to `b` and from `b` to `a`, averaged; metres,
/// not squared. Symmetric in its arguments.
pub fn chamfer(a: &[Point], b: &[Point]) -> Result<f64> {
    Ok(chamfer_distances(a, b)?.chamfer())
}

/// The mean of `values`; `None` for none (a scan-level metric undefined on every scan).
pub(crate) fn mean_of_defined(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v;
        n += 1;
    }
    (n > 0).then(|| sum / n as f64)
}

/// Settings of an evaluation. `Default` gives the reference's choices.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsConfig {
    /// Points per cloud for EMD (see [`mod@emd`]); larger is less noisy and cubically slower.
    pub emd_points: usize,
    /// Seed of the EMD subsampling.
    pub emd_seed: u64,
    /// Solve EMD with the auction algorithm (within 0.1 mm of exact, `O(N)` memory) instead of
    /// the exact assignment, for large `emd_points`.
    pub emd_approximate: bool,
    /// IoU voxel edges, metres.
    pub iou_voxels: [f32; 3],
    /// Half-width of the IoU region, metres.
    pub range: f32,
    /// A ground-truth point farther than this from every scan point is unseen (see
    /// [`mod@unseen`]), metres.
    #[serde(default = "default_unseen_distance")]
    pub unseen_distance: f64,
}

fn default_unseen_distance() -> f64 {
    DEFAULT_UNSEEN_DISTANCE
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            emd_points: DEFAULT_EMD_POINTS,
            emd_seed: 0,
            emd_approximate: false,
            iou_voxels: [0.5, 0.2, 0.1],
            range: 50.0,
            unseen_distance: DEFAULT_UNSEEN_DISTANCE,
        }
    }
}

/// The JSON key of the IoU at voxel edge `v` ("iou_0.5").
pub fn iou_key(voxel: f32) -> String {
    format!("iou_{voxel}")
}

/// The metrics a scan and a sequence both report, in output order.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scores {
    pub cd: f64,
    pub jsd_bev: f64,
    pub jsd_3d: f64,
    pub emd: f64,
    /// IoU per voxel edge of [`Self::iou_voxels`]: from a scan's own counts, or from TP/FP/FN
    /// summed over a sequence.
    pub iou: [f64; 3],
    pub voxel_counts: [VoxelCounts; 3],
    pub iou_voxels: [f32; 3],
    pub precision: f64,
    pub recall: f64,
    pub fscore: f64,
}

impl Scores {
    /// `cd`, `jsd_bev`, `jsd_3d`, `emd`, `iou_0.5`, `iou_0.2`, `iou_0.1`, `precision`,
    /// `recall`, `fscore`.
    pub fn columns(&self) -> Vec<(String, Value)> {
        let mut c: Vec<(String, Value)> = vec![
            ("cd".into(), json!(self.cd)),
            ("jsd_bev".into(), json!(self.jsd_bev)),
            ("jsd_3d".into(), json!(self.jsd_3d)),
            ("emd".into(), json!(self.emd)),
        ];
        c.extend(
            self.iou_voxels
                .iter()
                .zip(self.iou)
                .map(|(v, iou)| (iou_key(*v), json!(iou))),
        );
        c.extend([
            ("precision".into(), json!(self.precision)),
            ("recall".into(), json!(self.recall)),
            ("fscore".into(), json!(self.fscore)),
        ]);
        c
    }
}

/// All metrics of one scan. Its [`Scores`] read as its own fields (`m.cd`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScanMetrics {
    #[serde(flatten)]
    pub scores: Scores,
    /// Mean NN distance from predicted points to the ground truth (the accuracy half of CD).
    pub pred_to_gt: f64,
    /// Mean NN distance from ground-truth points to the prediction (the completeness half).
    pub gt_to_pred: f64,
    pub pred_points: usize,
    pub gt_points: usize,
    /// The unseen-region metrics, where the scan was given.
    #[serde(skip)]
    pub unseen: Option<UnseenMetrics>,
    /// The known-space metrics, where the ground truth's scans were given.
    #[serde(skip)]
    pub known: Option<KnownSpaceMetrics>,
    /// NN distances of predicted points, binned for plots.
    #[serde(skip)]
    pub pred_to_gt_histogram: DistanceHistogram,
    /// NN distances of ground-truth points, binned for plots.
    #[serde(skip)]
    pub gt_to_pred_histogram: DistanceHistogram,
}

impl std::ops::Deref for ScanMetrics {
    type Target = Scores;

    fn deref(&self) -> &Scores {
        &self.scores
    }
}

impl ScanMetrics {
    /// The scan's values in output order: the [`Scores::columns`], then `pred_points`,
    /// `gt_points`, then the [`UnseenMetrics::columns`] where the scan was given and the
    /// [`KnownSpaceMetrics::columns`] where the ground truth's scans were.
    pub fn columns(&self) -> Vec<(String, Value)> {
        let mut c = self.scores.columns();
        c.extend([
            ("pred_points".into(), json!(self.pred_points)),
            ("gt_points".into(), json!(self.gt_points)),
        ]);
        c.extend(self.unseen.iter().flat_map(UnseenMetrics::columns));
        c.extend(self.known.iter().flat_map(KnownSpaceMetrics::columns));
        c
    }

    /// [`Self::columns`] as the JSON object of the `metrics` command and of each `frames` entry.
    pub fn to_json(&self) -> Map<String, Value> {
        self.columns().into_iter().collect()
    }
}

/// The voxel statistics of a scan pair: both JSD histograms and the IoU counts per voxel size,
/// computed in parallel.
fn occupancy(
    pred: &[Point],
    gt: &[Point],
    config: &MetricsConfig,
) -> Result<(VoxelHistogram, VoxelHistogram, [VoxelCounts; 3])> {
    let (histograms, counts) = rayon::join(
        || {
            rayon::join(
                || VoxelHistogram::new(pred, "prediction"),
                || VoxelHistogram::new(gt, "ground truth"),
            )
        },
        || -> Result<Vec<VoxelCounts>> {
            config
                .iou_voxels
                .par_iter()
                .map(|&v| iou_counts(pred, gt, v, config.range))
                .collect()
        },
    );
    let counts = counts?;
    Ok((
        histograms.0?,
        histograms.1?,
        [counts[0], counts[1], counts[2]],
    ))
}

/// Evaluates one predicted scan against its ground truth. Errors on an empty cloud, a
/// non-finite coordinate, a cloud with no point within ±50 m, or an invalid configuration.
pub fn evaluate_scan(pred: &[Point], gt: &[Point], config: &MetricsConfig) -> Result<ScanMetrics> {
    evaluate_scan_seen_by(pred, gt, None, config)
}

/// [`evaluate_scan`], and with the sensor's `scan` also the unseen-region metrics.
pub fn evaluate_scan_seen_by(
    pred: &[Point],
    gt: &[Point],
    scan: Option<&[Point]>,
    config: &MetricsConfig,
) -> Result<ScanMetrics> {
    evaluate_scan_known(pred, gt, scan, None, config)
}

/// [`evaluate_scan_seen_by`], and with `known` (for each predicted point, whether the ground
/// truth's scans observed it) also the known-space metrics.
pub fn evaluate_scan_known(
    pred: &[Point],
    gt: &[Point],
    scan: Option<&[Point]>,
    known: Option<&[bool]>,
    config: &MetricsConfig,
) -> Result<ScanMetrics> {
    validate_cloud(pred, "prediction")?;
    validate_cloud(gt, "ground truth")?;
    // EMD is one long single-threaded solve: run it beside the parallel rest.
    let (emd_value, rest) = rayon::join(
        || {
            if config.emd_approximate {
                emd_approximate(pred, gt, config.emd_points, config.emd_seed)
            } else {
                emd(pred, gt, config.emd_points, config.emd_seed)
            }
        },
        || {
            rayon::join(
                || chamfer_distances(pred, gt),
                || occupancy(pred, gt, config),
            )
        },
    );
    let (distances, occupancy) = rest;
    let (distances, (pred_histogram, gt_histogram, voxel_counts)) = (distances?, occupancy?);
    let mut iou = [0.0; 3];
    for (k, counts) in voxel_counts.iter().enumerate() {
        iou[k] = counts.iou().ok_or_else(|| {
            Error::invalid(format!(
                "IoU at {} m is undefined: neither cloud has a point within ±{} m",
                config.iou_voxels[k], config.range
            ))
        })?;
    }
    let pr = precision_recall_from_distances(&distances.a_to_b, &distances.b_to_a)?;
    let unseen = match scan {
        Some(scan) => Some(UnseenMetrics::new(
            pred,
            gt,
            scan,
            &distances.a_to_b,
            &distances.b_to_a,
            config.unseen_distance,
        )?),
        None => None,
    };
    let known = known
        .map(|k| KnownSpaceMetrics::new(k, &distances.a_to_b, &distances.b_to_a))
        .transpose()?;
    Ok(ScanMetrics {
        scores: Scores {
            cd: distances.chamfer(),
            jsd_bev: histogram::jsd_bev_of(&pred_histogram, &gt_histogram),
            jsd_3d: histogram::jsd_3d_of(&pred_histogram, &gt_histogram),
            emd: emd_value?,
            iou,
            voxel_counts,
            iou_voxels: config.iou_voxels,
            precision: pr.precision,
            recall: pr.recall,
            fscore: pr.fscore,
        },
        pred_to_gt: crate::spatial::mean(&distances.a_to_b),
        gt_to_pred: crate::spatial::mean(&distances.b_to_a),
        pred_points: pred.len(),
        gt_points: gt.len(),
        unseen,
        known,
        pred_to_gt_histogram: DistanceHistogram::from_distances(&distances.a_to_b),
        gt_to_pred_histogram: DistanceHistogram::from_distances(&distances.b_to_a),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A LiDAR-like ring scene of `n` points.
    pub(crate) fn scene(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point> {
        (0..n)
            .map(|_| {
                let r = 3.0 + 40.0 * rng.random::<f32>();
                let a = rng.random_range(0.0..std::f32::consts::TAU);
                [r * a.cos(), r * a.sin(), rng.random_range(-1.8..2.0)]
            })
            .collect()
    }

    #[test]
    fn evaluate_scan_agrees_with_the_individual_metrics() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let gt = scene(&mut rng, 4000);
        let pred: Vec<Point> = gt[..1500]
            .iter()
            .map(|p| [p[0] + 0.03, p[1] - 0.02, p[2]])
            .collect();
        let config = MetricsConfig::default();
        let f = evaluate_scan(&pred, &gt, &config).unwrap();
        assert_eq!(f.cd, chamfer(&pred, &gt).unwrap());
        assert_eq!(f.jsd_bev, jsd_bev(&pred, &gt).unwrap());
        assert_eq!(f.jsd_3d, jsd_3d(&pred, &gt).unwrap());
        assert_eq!(f.emd, emd(&pred, &gt, DEFAULT_EMD_POINTS, 0).unwrap());
        let pr = precision_recall_fscore(&pred, &gt).unwrap();
        assert_eq!(
            (f.precision, f.recall, f.fscore),
            (pr.precision, pr.recall, pr.fscore)
        );
        assert_eq!(
            f.voxel_counts[1],
            iou_counts(&pred, &gt, 0.2, 50.0).unwrap()
        );
        assert!((f.cd - (f.pred_to_gt + f.gt_to_pred) / 2.0).abs() < 1e-15);
        // Every predicted point is 3.6 cm from a ground-truth point: precision is high, recall
        // (62% of the ground truth is missing) is not.
        assert!(
            f.precision > 0.95 && f.recall < 0.5,
            "{} {}",
            f.precision,
            f.recall
        );
        assert_eq!(f.pred_to_gt_histogram.total(), 1500);
        assert_eq!(f.gt_to_pred_histogram.total(), 4000);
        let keys: Vec<String> = f.columns().into_iter().map(|(k, _)| k).collect();
        assert_eq!(keys[..4], ["cd", "jsd_bev", "jsd_3d", "emd"]);
        for key in [
            "cd",
            "jsd_bev",
            "jsd_3d",
            "emd",
            "iou_0.5",
            "iou_0.2",
            "iou_0.1",
            "precision",
            "recall",
            "fscore",
            "pred_points",
            "gt_points",
        ] {
            assert!(keys.contains(&key.to_string()), "missing {key} in {keys:?}");
        }
    }

    #[test]
    fn edge_cases_are_errors() {
        let good = vec![[1.0f32, 2.0, 0.0], [3.0, 1.0, 0.5]];
        let config = MetricsConfig::default();
        assert!(
            evaluate_scan(&[], &good, &config)
                .unwrap_err()
                .to_string()
                .contains("prediction: empty")
        );
        assert!(
            evaluate_scan(&good, &[], &config)
                .unwrap_err()
                .to_string()
                .contains("ground truth: empty")
        );
        let nan = vec![[1.0f32, 2.0, 0.0], [f32::NAN, 1.0, 0.5]];
        assert!(
            evaluate_scan(&nan, &good, &config)
                .unwrap_err()
                .to_string()
                .contains("point 1")
        );
        let far = vec![[80.0f32, 0.0, 0.0]];
        assert!(
            evaluate_scan(&far, &good, &config)
                .unwrap_err()
                .to_string()
                .contains("±50")
        );
        let tiny_range = MetricsConfig {
            range: 0.5,
            ..MetricsConfig::default()
        };
        assert!(
            evaluate_scan(&good, &good, &tiny_range)
                .unwrap_err()
                .to_string()
                .contains("undefined")
        );
        assert!(SequenceMetrics::new().summary().is_err());
    }
}
