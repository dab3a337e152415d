//! `bench model --only step`: one sampler step of the denoiser split into the parts that a
//! schedule repeats at different rates.

use rand_chacha::ChaCha8Rng;

use super::{Bench, noisy, tensor_values, time_fallible};
use crate::bench::{BenchRow, time_runs};
use crate::error::Result;
use crate::model::network::{Condition, SparseHierarchy};
use crate::model::preprocess::resample_to_count;
use crate::model::{CompletionModel, Sidecar, Start};

/// One sampler step at the scene size, in the parts that recur at different rates: the noisy
/// cloud's hierarchy and its tap pairs once per step, the condition lookup once per
/// conditioned forward, and the layers once per forward (a guided step's second forward
/// reuses the first's hierarchy and tap pairs). Which parts a schedule repeats sets how far
/// few steps can beat many: a student's guided step costs what a teacher's does.
pub(super) fn step_parts(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, device, network, condition) =
        (b.runs, &b.config, &b.device, &b.network, &b.condition);
    let n = config.scene_points;
    let x_t = noisy(
        &resample_to_count(&b.pair.ground_truth, n, rng),
        b.schedule.sigma(500) as f32,
        rng,
    );
    let hierarchy = time_fallible(runs, || SparseHierarchy::new(&x_t, config, device))?;
    let h = SparseHierarchy::new(&x_t, config, device)?;
    let (lookup, _) = time_runs(runs, || {
        let levels = condition.nearest_levels(&h);
        (levels, condition.scan_offset_values(&h.cloud))
    });
    // Clones taken before any forward: each holds no tap pairs yet.
    let mut fresh = vec![h.clone(); runs].into_iter();
    let first = time_fallible(runs, || {
        let h = fresh.next().expect("one hierarchy per run");
        tensor_values(
            network
                .denoiser
                .forward_hierarchy(&h, 500, condition, config),
        )
    })?;
    let mut fresh = vec![h.clone(); runs].into_iter();
    let (taps, _) = time_runs(runs, || {
        let h = fresh.next().expect("one hierarchy per run");
        h.build_tap_pairs();
        h
    });
    // The hierarchy's own tap pairs, built by an untimed forward.
    tensor_values(
        network
            .denoiser
            .forward_hierarchy(&h, 500, condition, config),
    )?;
    let conditioned = time_fallible(runs, || {
        tensor_values(
            network
                .denoiser
                .forward_hierarchy(&h, 500, condition, config),
        )
    })?;
    let unconditional = Condition::unconditional(config, device);
    tensor_values(
        network
            .denoiser
            .forward_hierarchy(&h, 500, &unconditional, config),
    )?;
    let layers = time_fallible(runs, || {
        tensor_values(
            network
                .denoiser
                .forward_hierarchy(&h, 500, &unconditional, config),
        )
    })?;
    let (prepare, one_after_another) = preparation(b, rng)?;
    Ok(vec![
        BenchRow::new(
            format!("denoiser step: hierarchy of {n} noisy points (lite)"),
            "s",
            hierarchy,
            format!("voxels {:?}; once per sampler step", h.voxels),
        ),
        BenchRow::new(
            format!("denoiser step: condition lookup, {n} points (lite)"),
            "s",
            lookup,
            "each level's nearest condition voxel and each point's nearest scan point; once per conditioned forward",
        ),
        BenchRow::new(
            format!("denoiser step: conditioned forward on a new hierarchy, {n} points (lite)"),
            "s",
            first,
            "the lookup, the tap pairs and the layers: a step's first forward",
        ),
        BenchRow::new(
            format!("denoiser step: tap pairs of a new hierarchy, {n} points (lite)"),
            "s",
            taps,
            "every kernel map's pairs by tile and tap, built by a step's first forward",
        ),
        BenchRow::new(
            format!("denoiser step: conditioned forward on a ready hierarchy, {n} points (lite)"),
            "s",
            conditioned,
            "the lookup and the layers: a guided step's conditional forward after the first",
        ),
        BenchRow::new(
            format!("denoiser step: unconditioned forward on a ready hierarchy, {n} points (lite)"),
            "s",
            layers,
            "the layers alone: what guidance adds to a step",
        ),
        BenchRow::new(
            "scan preparation, 120,000 points: crop, sampling, the encoder beside the first step's hierarchy and tap pairs (lite)",
            "s",
            prepare,
            "CompletionModel::prepare: once per scan",
        ),
        BenchRow::new(
            "scan preparation, 120,000 points, the same work one after the other (lite)",
            "s",
            one_after_another,
            "the same-run baseline of the row above",
        ),
    ])
}

/// A scan's preparation as `complete` runs it (the encoder and the first step's hierarchy side
/// by side), and the same work in sequence.
fn preparation(b: &Bench, rng: &mut ChaCha8Rng) -> Result<(Vec<f64>, Vec<f64>)> {
    let (runs, config, device) = (b.runs, &b.config, &b.device);
    let sweep = resample_to_count(&b.pair.ground_truth, 120_000, rng);
    let sidecar = Sidecar::teacher(config.clone(), None);
    let model = CompletionModel::from_parts(b.network.clone(), sidecar, device.clone());
    let together = time_fallible(runs, || model.prepare(&sweep, 3))?;
    let apart = time_fallible(runs, || {
        let (_, sampled) = model.crop_and_sample(&sweep, 3)?;
        let condition = b
            .network
            .condition_encoder
            .encode(&sampled.condition, config, device)?;
        let start = Start::new(&sampled.anchor, config, 3);
        let h = SparseHierarchy::new(&start.absolute(&start.y), config, device)?;
        h.build_tap_pairs();
        Ok::<_, crate::error::Error>((condition, h))
    })?;
    Ok((together, apart))
}

#[cfg(test)]
mod tests {
    use super::super::{PerScanModels, Section, benchmark};

    #[test]
    fn step_rows_split_one_step_and_name_the_hierarchy_they_timed() {
        let rows = benchmark(1, &PerScanModels::default(), &[Section::Step]).unwrap();
        // The peak RSS row comes last where the platform reports it.
        let rows: Vec<_> = rows
            .into_iter()
            .filter(|r| r.name != "model benchmark peak RSS")
            .collect();
        let names: Vec<_> = rows.iter().map(|r| r.name.as_str()).collect();
        let parts = [
            "hierarchy",
            "condition lookup",
            "conditioned forward on a new hierarchy",
            "tap pairs of a new hierarchy",
            "conditioned forward on a ready hierarchy",
            "unconditioned forward on a ready hierarchy",
        ];
        let preparation = &names[parts.len()..parts.len() + 2];
        assert!(
            preparation
                .iter()
                .all(|n| n.starts_with("scan preparation, 120,000 points"))
        );
        assert_eq!(names.len(), parts.len() + 2, "{names:?}");
        for (name, part) in names.iter().zip(parts) {
            assert!(
                name.starts_with(&format!("denoiser step: {part}")),
                "{names:?}"
            );
        }
        assert!(rows[0].note.starts_with("voxels ["), "{}", rows[0].note);
        assert!(rows.iter().all(|r| r.runs.len() == 1 && r.runs[0] > 0.0));
    }
}
