//! Timings of the metrics on two clouds, each beside its baseline from the same run: the
//! Chamfer distance of this module against a straightforward kiddo k-d tree (build + batch
//! queries, both directions), on all threads and on one. The Open3D/scipy reference
//! (`refbench/metrics_ref.py`) runs outside the process; put its times beside these.

use super::{MetricsConfig, chamfer, emd, evaluate_scan, iou_counts, jsd_3d, jsd_bev};
use crate::bench::{BenchRow, median, time_runs};
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::spatial::KdTree;

/// Chamfer distance the obvious way: one kiddo `ImmutableKdTree` per cloud ([`KdTree`]) and a
/// parallel `query_batch` per direction. The baseline the Morton index must beat.
pub fn chamfer_kiddo(a: &[Point], b: &[Point]) -> Result<f64> {
    super::validate_cloud(a, "first cloud")?;
    super::validate_cloud(b, "second cloud")?;
    let (tree_a, tree_b) = rayon::join(|| KdTree::new(a), || KdTree::new(b));
    let mean = |tree: &KdTree, queries: &[Point]| -> f64 {
        tree.nearest_all(queries)
            .iter()
            .flatten()
            .map(|n| (n.distance_squared as f64).sqrt())
            .sum::<f64>()
            / queries.len() as f64
    };
    Ok((mean(&tree_b, a) + mean(&tree_a, b)) / 2.0)
}

fn single_threaded<T: Send>(f: impl FnOnce() -> T + Send) -> Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::invalid(format!("thread pool: {e}")))?;
    Ok(pool.install(f))
}

/// Times every metric on `a` (prediction) against `b` (ground truth), `runs` times each, in
/// milliseconds. Each row's note carries the value computed, so a reader can check the fast
/// path against the baseline and against the Python reference.
pub fn benchmark(a: &[Point], b: &[Point], runs: usize) -> Result<Vec<BenchRow>> {
    if runs == 0 {
        return Err(Error::invalid("benchmark needs at least one run"));
    }
    let ms = |seconds: Vec<f64>| seconds.into_iter().map(|s| s * 1e3).collect::<Vec<f64>>();
    let sizes = format!("{} / {} points", a.len(), b.len());
    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();

    let (t, cd) = time_runs(runs, || chamfer(a, b));
    let cd = cd.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    let fast = median(&t);
    rows.push(BenchRow::new(
        format!("chamfer, Morton radix tree, {threads} threads"),
        "ms",
        ms(t),
        format!("CD {cd:.9} m; {sizes}; both directions, index builds included"),
    ));

    let (t, value) = single_threaded(|| time_runs(runs, || chamfer(a, b)))?;
    let one = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        "chamfer, Morton radix tree, 1 thread",
        "ms",
        ms(t),
        format!("CD {one:.9} m"),
    ));

    let (t, value) = time_runs(runs, || chamfer_kiddo(a, b));
    let baseline = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    let slow = median(&t);
    rows.push(BenchRow::new(
        format!("chamfer baseline, kiddo ImmutableKdTree + query_batch, {threads} threads"),
        "ms",
        ms(t),
        format!(
            "CD {baseline:.9} m (|diff| {:.1e}); the radix tree is {:.2}x faster",
            (baseline - cd).abs(),
            slow / fast
        ),
    ));

    let (t, value) = time_runs(runs, || jsd_bev(a, b));
    let jsd = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        "JSD (BEV)",
        "ms",
        ms(t),
        format!("JSD {jsd:.9}"),
    ));

    let (t, value) = time_runs(runs, || jsd_3d(a, b));
    let jsd3 = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        "JSD (3-D)",
        "ms",
        ms(t),
        format!("JSD {jsd3:.9}"),
    ));

    let config = MetricsConfig::default();
    let (t, value) = time_runs(runs, || -> Result<Vec<f64>> {
        config
            .iou_voxels
            .iter()
            .map(|&v| Ok(iou_counts(a, b, v, config.range)?.iou().unwrap_or(f64::NAN)))
            .collect()
    });
    let ious = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        "IoU at 0.5 / 0.2 / 0.1 m",
        "ms",
        ms(t),
        format!("IoU {ious:.4?}"),
    ));

    let (t, value) = time_runs(runs, || emd(a, b, config.emd_points, config.emd_seed));
    let emd_value = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        format!("EMD, exact assignment, N = {}", config.emd_points),
        "ms",
        ms(t),
        format!("EMD {emd_value:.6} m"),
    ));

    let (t, value) = time_runs(runs, || evaluate_scan(a, b, &config));
    let frame = value.ok_or_else(|| Error::invalid("benchmark ran nothing"))??;
    rows.push(BenchRow::new(
        "evaluate_scan (all metrics)",
        "ms",
        ms(t),
        format!(
            "F-score {:.4}, precision {:.4}, recall {:.4}",
            frame.fscore, frame.precision, frame.recall
        ),
    ));
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::uniform_box_cloud;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn benchmark_rows_carry_agreeing_values() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let cloud = |rng: &mut ChaCha8Rng, n| uniform_box_cloud(rng, n, [20.0, 20.0, 2.0]);
        let (a, b) = (cloud(&mut rng, 3000), cloud(&mut rng, 2000));
        let rows = benchmark(&a, &b, 2).unwrap();
        assert_eq!(rows.len(), 8);
        assert!(rows.iter().all(|r| r.runs.len() == 2 && r.median >= 0.0));
        let kiddo = chamfer_kiddo(&a, &b).unwrap();
        assert!((kiddo - chamfer(&a, &b).unwrap()).abs() < 1e-6 * kiddo);
        assert!(benchmark(&a, &b, 0).is_err());
    }
}
