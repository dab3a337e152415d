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
pub mod plot;

use std::io::Write;
use std::path::Path;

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
pub use plot::{DistanceHistogram, RunPoint, plot_runs, plot_scans};

/// Chamfer distance as the reference evaluation defines it (REFERENCE.md §4): the mean
/// Euclidean nearest-neighbour distance from `a` to `b` and from `b` to `a`, averaged; metres,
/// not squared. Symmetric in its arguments.
pub fn chamfer(a: &[Point], b: &[Point]) -> Result<f64> {
    Ok(chamfer_distances(a, b)?.chamfer())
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
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            emd_points: DEFAULT_EMD_POINTS,
            emd_seed: 0,
            emd_approximate: false,
            iou_voxels: [0.5, 0.2, 0.1],
            range: 50.0,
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
    /// `gt_points`.
    pub fn columns(&self) -> Vec<(String, Value)> {
        let mut c = self.scores.columns();
        c.extend([
            ("pred_points".into(), json!(self.pred_points)),
            ("gt_points".into(), json!(self.gt_points)),
        ]);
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
        pred_to_gt_histogram: DistanceHistogram::from_distances(&distances.a_to_b),
        gt_to_pred_histogram: DistanceHistogram::from_distances(&distances.b_to_a),
    })
}

/// A scan that was not evaluated, and why ("no ground truth within 50 ms").
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SkippedScan {
    pub timestamp_nanos: u64,
    pub reason: String,
}

/// Per-scan metrics of a sequence, in the order they were added.
#[derive(Debug, Clone, Default)]
pub struct SequenceMetrics {
    scans: Vec<(u64, ScanMetrics)>,
    skipped: Vec<SkippedScan>,
}

/// Sequence-level metrics: means over scans, IoU from summed counts. Its [`Scores`] read as
/// its own fields.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SequenceSummary {
    #[serde(flatten)]
    pub scores: Scores,
    /// Scans evaluated (JSON key `frames`, its name since the first release).
    #[serde(rename = "frames")]
    pub scans: usize,
    /// Scans skipped (listed by [`SequenceMetrics::skipped`]).
    pub skipped: usize,
}

impl std::ops::Deref for SequenceSummary {
    type Target = Scores;

    fn deref(&self) -> &Scores {
        &self.scores
    }
}

impl SequenceSummary {
    /// The `summary` object of `eval --json`: `cd`, `jsd_bev`, `jsd_3d`, `emd`, `iou_0.5`,
    /// `iou_0.2`, `iou_0.1`, `precision`, `recall`, `fscore`, `frames`, `skipped`.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m: Map<String, Value> = self.scores.columns().into_iter().collect();
        m.insert("frames".into(), json!(self.scans));
        m.insert("skipped".into(), json!(self.skipped));
        m
    }
}

impl SequenceMetrics {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records the metrics of the scan at `timestamp_nanos`.
    pub fn add(&mut self, timestamp_nanos: u64, frame: ScanMetrics) {
        self.scans.push((timestamp_nanos, frame));
    }

    /// Records a scan that could not be evaluated.
    pub fn skip(&mut self, timestamp_nanos: u64, reason: impl Into<String>) {
        self.skipped.push(SkippedScan {
            timestamp_nanos,
            reason: reason.into(),
        });
    }

    pub fn scans(&self) -> &[(u64, ScanMetrics)] {
        &self.scans
    }

    pub fn skipped(&self) -> &[SkippedScan] {
        &self.skipped
    }

    /// Sequence values. Errors when no scan was evaluated (a mean over nothing is not 0), or
    /// when scans were evaluated with different IoU voxel sizes.
    pub fn summary(&self) -> Result<SequenceSummary> {
        let Some((_, first)) = self.scans.first() else {
            return Err(Error::invalid(format!(
                "no scan was evaluated ({} skipped), so there is no sequence metric",
                self.skipped.len()
            )));
        };
        if let Some((t, f)) = self
            .scans
            .iter()
            .find(|(_, f)| f.iou_voxels != first.iou_voxels)
        {
            return Err(Error::invalid(format!(
                "scan at {t} ns used IoU voxels {:?}, others {:?}",
                f.iou_voxels, first.iou_voxels
            )));
        }
        let n = self.scans.len() as f64;
        let mean = |value: fn(&ScanMetrics) -> f64| {
            self.scans.iter().map(|(_, f)| value(f)).sum::<f64>() / n
        };
        let mut voxel_counts = [VoxelCounts::default(); 3];
        for (_, f) in &self.scans {
            for (total, c) in voxel_counts.iter_mut().zip(f.voxel_counts) {
                *total += c;
            }
        }
        let mut iou = [0.0; 3];
        for (slot, counts) in iou.iter_mut().zip(&voxel_counts) {
            // Every evaluated scan had a non-empty union, so the sum has one too.
            *slot = counts.iou().unwrap_or(f64::NAN);
        }
        Ok(SequenceSummary {
            scores: Scores {
                cd: mean(|f| f.cd),
                jsd_bev: mean(|f| f.jsd_bev),
                jsd_3d: mean(|f| f.jsd_3d),
                emd: mean(|f| f.emd),
                iou,
                voxel_counts,
                iou_voxels: first.iou_voxels,
                precision: mean(|f| f.precision),
                recall: mean(|f| f.recall),
                fscore: mean(|f| f.fscore),
            },
            scans: self.scans.len(),
            skipped: self.skipped.len(),
        })
    }

    /// `{"summary": {...}, "frames": [{"timestamp_ns", "cd", ...}, ...], "skipped": [...]}`.
    pub fn to_json(&self) -> Result<Value> {
        let frames: Vec<Value> = self
            .scans
            .iter()
            .map(|(t, f)| {
                let mut m = Map::new();
                m.insert("timestamp_ns".into(), json!(t));
                m.extend(f.to_json());
                Value::Object(m)
            })
            .collect();
        let skipped: Vec<Value> = self
            .skipped
            .iter()
            .map(|s| json!({"timestamp_ns": s.timestamp_nanos, "reason": s.reason}))
            .collect();
        Ok(json!({
            "summary": Value::Object(self.summary()?.to_json()),
            "frames": frames,
            "skipped": skipped,
        }))
    }

    /// One CSV row per evaluated scan: `timestamp_ns` and [`ScanMetrics::columns`].
    pub fn write_csv(&self, mut out: impl Write, path: &Path) -> Result<()> {
        let io = |e| Error::io(path, e);
        let Some((_, first)) = self.scans.first() else {
            return Err(Error::invalid(
                "no scan was evaluated, so there is no CSV row to write",
            ));
        };
        let keys: Vec<String> = first.columns().into_iter().map(|(k, _)| k).collect();
        writeln!(out, "timestamp_ns,{}", keys.join(",")).map_err(io)?;
        for (t, f) in &self.scans {
            let cells: Vec<String> = f
                .columns()
                .into_iter()
                .map(|(_, v)| v.to_string())
                .collect();
            writeln!(out, "{t},{}", cells.join(",")).map_err(io)?;
        }
        Ok(())
    }

    /// [`plot_scans`] of this sequence: CD against seconds since the first scan, and the NN
    /// distances of both directions over all scans.
    pub fn plot(&self, path: &Path) -> Result<()> {
        let Some(&(start, _)) = self.scans.first() else {
            return Err(Error::invalid(
                "no scan was evaluated, so there is nothing to plot",
            ));
        };
        let seconds: Vec<f64> = self
            .scans
            .iter()
            .map(|(t, _)| (*t as f64 - start as f64) * 1e-9)
            .collect();
        let cd: Vec<f64> = self.scans.iter().map(|(_, f)| f.cd).collect();
        let mut distances = DistanceHistogram::default();
        for (_, f) in &self.scans {
            distances.merge(&f.pred_to_gt_histogram);
            distances.merge(&f.gt_to_pred_histogram);
        }
        plot_scans(path, &seconds, &cd, &distances)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn scene(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point> {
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

    #[test]
    fn sequence_summary_means_scans_and_sums_voxel_counts() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let config = MetricsConfig {
            emd_points: 64,
            ..MetricsConfig::default()
        };
        let mut sequence = SequenceMetrics::new();
        let mut frames = Vec::new();
        for k in 0..3 {
            let gt = scene(&mut rng, 1000 + 500 * k);
            let pred = scene(&mut rng, 800);
            let f = evaluate_scan(&pred, &gt, &config).unwrap();
            sequence.add(1_000_000_000 * k as u64, f.clone());
            frames.push(f);
        }
        sequence.skip(5_000_000_000, "no ground truth");
        let s = sequence.summary().unwrap();
        assert_eq!((s.scans, s.skipped), (3, 1));
        assert!((s.cd - frames.iter().map(|f| f.cd).sum::<f64>() / 3.0).abs() < 1e-15);
        assert!((s.fscore - frames.iter().map(|f| f.fscore).sum::<f64>() / 3.0).abs() < 1e-15);
        let tp: u64 = frames.iter().map(|f| f.voxel_counts[0].true_positive).sum();
        let union: u64 = frames
            .iter()
            .map(|f| {
                f.voxel_counts[0].true_positive
                    + f.voxel_counts[0].false_positive
                    + f.voxel_counts[0].false_negative
            })
            .sum();
        assert!((s.iou[0] - tp as f64 / union as f64).abs() < 1e-15);
        let json = sequence.to_json().unwrap();
        assert_eq!(json["summary"]["frames"], 3);
        assert_eq!(json["frames"][2]["timestamp_ns"], 2_000_000_000u64);
        assert!(json["frames"][0]["iou_0.1"].is_f64());
        assert_eq!(json["skipped"][0]["reason"], "no ground truth");
        let mut csv = Vec::new();
        sequence
            .write_csv(&mut csv, Path::new("metrics.csv"))
            .unwrap();
        let text = String::from_utf8(csv).unwrap();
        assert_eq!(text.lines().count(), 4);
        assert!(text.starts_with("timestamp_ns,cd,jsd_bev,"));
    }
}
