//! A sequence's metrics: every evaluated scan's, the scans skipped with their reasons, and the
//! summary (means over scans, IoU from TP/FP/FN summed over them).

use std::io::Write;
use std::path::Path;

use serde_json::{Map, Value, json};

use super::{
    DistanceHistogram, KnownSpaceMetrics, ScanMetrics, Scores, UnseenMetrics, VoxelCounts,
    plot_scans,
};
use crate::error::{Error, Result};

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
    /// Ground-truth scans without any prediction (not completed, e.g. after
    /// `complete --limit`): counted, not listed as skipped.
    no_prediction: usize,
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
    /// Ground-truth scans that have no prediction at all (JSON key `no_prediction`).
    pub no_prediction: usize,
    /// Means of the unseen-region metrics over the scans that have them.
    #[serde(skip)]
    pub unseen: Option<UnseenMetrics>,
    /// Means of the known-space metrics over the scans that have them.
    #[serde(skip)]
    pub known: Option<KnownSpaceMetrics>,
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
        m.insert("no_prediction".into(), json!(self.no_prediction));
        m.extend(self.unseen.iter().flat_map(UnseenMetrics::columns));
        m.extend(self.known.iter().flat_map(KnownSpaceMetrics::columns));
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

    /// Counts ground-truth scans that have no prediction at all.
    pub fn count_without_prediction(&mut self, scans: usize) {
        self.no_prediction += scans;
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
            no_prediction: self.no_prediction,
            unseen: UnseenMetrics::mean(self.scans.iter().filter_map(|(_, f)| f.unseen.as_ref())),
            known: KnownSpaceMetrics::mean(self.scans.iter().filter_map(|(_, f)| f.known.as_ref())),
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

    /// [`Self::write_csv`] with a first column `prediction` holding `prediction` (several
    /// predictions' rows in one file); the header only when `header`.
    pub fn write_csv_rows(
        &self,
        out: impl Write,
        path: &Path,
        prediction: &str,
        header: bool,
    ) -> Result<()> {
        self.write_rows(out, path, Some(prediction), header)
    }

    /// One CSV row per evaluated scan: `timestamp_ns` and [`ScanMetrics::columns`].
    pub fn write_csv(&self, out: impl Write, path: &Path) -> Result<()> {
        self.write_rows(out, path, None, true)
    }

    /// The CSV rows, each led by `prediction` when given (and the header by `prediction,`).
    fn write_rows(
        &self,
        mut out: impl Write,
        path: &Path,
        prediction: Option<&str>,
        header: bool,
    ) -> Result<()> {
        let io = |e| Error::io(path, e);
        let Some((_, first)) = self.scans.first() else {
            return Err(Error::invalid(
                "no scan was evaluated, so there is no CSV row to write",
            ));
        };
        let lead = prediction.map(|p| format!("{},", csv_field(p)));
        if header {
            let keys: Vec<String> = first.columns().into_iter().map(|(k, _)| k).collect();
            let column = if lead.is_some() { "prediction," } else { "" };
            writeln!(out, "{column}timestamp_ns,{}", keys.join(",")).map_err(io)?;
        }
        let lead = lead.unwrap_or_default();
        for (t, f) in &self.scans {
            let cells: Vec<String> = f
                .columns()
                .into_iter()
                .map(|(_, v)| v.to_string())
                .collect();
            writeln!(out, "{lead}{t},{}", cells.join(",")).map_err(io)?;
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

/// A CSV field, quoted when it holds a comma, quote or line break.
fn csv_field(value: &str) -> String {
    if value.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", value.replace('"', "\"\""))
    } else {
        value.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::scene;
    use crate::metrics::{MetricsConfig, evaluate_scan};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
