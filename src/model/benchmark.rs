//! `lidar-mcap bench` rows for the model, each beside a baseline from the same run: the
//! per-scan work outside the network, denoiser forwards (inference path and burn's reference
//! path; `lite` and `lidiff`), the refiner, a training step, the sparse convolution's GFLOP/s
//! against burn's path and a 2048³ SGEMM, seconds per completed scan for the student and the
//! teacher, and peak RSS.

use std::hint::black_box;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::bench::{BenchRow, peak_rss_mib, time_runs};
use crate::error::Result;
use crate::geometry::Point;
use crate::model::config::Preset;

use super::config::ModelConfig;
use super::diffusion::NoiseSchedule;
use super::network::cpu::{Rows, TapPairs, sgemm_seconds};
use super::network::{
    DiffusionNetwork, KernelMap, SparseConv, VoxelSet, with_reference_convolution,
};
use super::preprocess::{crop_scan, farthest_point_sample, resample_to_count};
use super::refine::{RefinerConfig, RefinerModel, RefinerNetwork, RefinerSidecar};
use super::synthetic::synthetic_pair;
use super::tensor_values;
use super::train::{TrainingExample, example_loss};
use super::training::training_device;
use super::{CompletionModel, Solver};

mod step;

fn noisy(points: &[Point], sigma: f32, rng: &mut ChaCha8Rng) -> Vec<Point> {
    points
        .iter()
        .map(|p| {
            let mut q = *p;
            for v in &mut q {
                let z: f32 = StandardNormal.sample(rng);
                *v += sigma * z;
            }
            q
        })
        .collect()
}

/// `time_runs` for a fallible closure: the seconds of every run, or the error of a failed one.
fn time_fallible<T>(runs: usize, mut f: impl FnMut() -> Result<T>) -> Result<Vec<f64>> {
    let mut failure = None;
    let (seconds, _) = time_runs(runs, || match f() {
        Ok(v) => {
            black_box(v);
        }
        Err(e) => failure = Some(e),
    });
    match failure {
        Some(e) => Err(e),
        None => Ok(seconds),
    }
}

/// The trained models whose seconds per scan `bench model` reports (rows skipped for `None`).
#[derive(Debug, Default)]
pub struct PerScanModels {
    pub student: Option<CompletionModel>,
    pub teacher: Option<CompletionModel>,
}

/// A group of `bench model` rows, so that one can be rerun alone (the `lidiff` forwards take
/// minutes). Each draws its data from its own seeded generator: a section's numbers do not
/// depend on which others ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// Farthest point sampling and the condition encoder.
    Outside,
    /// Lite denoiser forwards at 25,000 and 100,000 points, beside burn's path.
    Forward,
    /// One sampler step's parts (hierarchy, condition lookup, first and second forward) and a
    /// scan's preparation.
    Step,
    /// Lidiff denoiser forwards at 25,000 and 180,000 points.
    Lidiff,
    /// The refiner.
    Refiner,
    /// One training step.
    Training,
    /// The sparse convolution beside burn's path, a dense matmul and a 2048³ SGEMM.
    Conv,
    /// Seconds per completed scan of the trained models.
    PerScan,
}

impl Section {
    /// The name `bench model --only` takes.
    pub fn name(self) -> &'static str {
        match self {
            Section::Outside => "outside",
            Section::Forward => "forward",
            Section::Step => "step",
            Section::Lidiff => "lidiff",
            Section::Refiner => "refiner",
            Section::Training => "training",
            Section::Conv => "conv",
            Section::PerScan => "per-scan",
        }
    }

    /// The section called `name`, or the list of names.
    pub fn parse(name: &str) -> std::result::Result<Self, String> {
        Section::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| {
                let names: Vec<_> = Section::ALL.iter().map(|s| s.name()).collect();
                format!("no section {name:?}; sections: {}", names.join(", "))
            })
    }

    pub const ALL: [Section; 8] = [
        Section::Outside,
        Section::Forward,
        Section::Step,
        Section::Lidiff,
        Section::Refiner,
        Section::Training,
        Section::Conv,
        Section::PerScan,
    ];
}

/// What every section works on: the `lite` network and a synthetic scan / ground-truth pair.
struct Bench {
    runs: usize,
    config: ModelConfig,
    schedule: NoiseSchedule,
    pair: super::train::TrainingPair,
    scan: Vec<Point>,
    device: Device,
    network: DiffusionNetwork,
    condition: super::network::Condition,
}

impl Bench {
    /// A generator for one section, `section` apart from every other's.
    fn rng(section: Section) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(1 + section as u64)
    }
}

/// Runs the model benchmarks of `sections` (every one when empty) `runs` times (median
/// reported) with the `lite` preset, plus the `lidiff` forwards and the per-scan rows of
/// `models`.
pub fn benchmark(
    runs: usize,
    models: &PerScanModels,
    sections: &[Section],
) -> Result<Vec<BenchRow>> {
    let config = ModelConfig::preset(Preset::Lite);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let pair = synthetic_pair(0, 40.0, 0.1, 64);
    let scan = farthest_point_sample(
        &crop_scan(&pair.scan, &config),
        config.scan_points,
        &mut rng,
    );
    let device = Device::flex();
    let network = DiffusionNetwork::new(&config, 0, &device)?;
    let condition = network.condition_encoder.encode(&scan, &config, &device)?;
    let bench = Bench {
        runs: runs.max(1),
        schedule: NoiseSchedule::from_config(&config),
        config,
        pair,
        scan,
        device,
        network,
        condition,
    };
    let mut rows = Vec::new();
    for section in Section::ALL {
        if !sections.is_empty() && !sections.contains(&section) {
            continue;
        }
        let mut rng = Bench::rng(section);
        rows.extend(match section {
            Section::Outside => outside(&bench, &mut rng)?,
            Section::Forward => forward(&bench, &mut rng)?,
            Section::Step => step::step_parts(&bench, &mut rng)?,
            Section::Lidiff => lidiff(&bench, &mut rng)?,
            Section::Refiner => refiner(&bench, &mut rng)?,
            Section::Training => training(&bench, &mut rng)?,
            Section::Conv => conv(&bench, &mut rng)?,
            Section::PerScan => per_scan(&bench, models)?,
        });
    }
    if let Some(rss) = peak_rss_mib() {
        rows.push(BenchRow::new(
            "model benchmark peak RSS",
            "MiB",
            vec![rss],
            "VmHWM after all rows",
        ));
    }
    Ok(rows)
}

/// The per-scan work outside the network: farthest point sampling of a full sweep and the
/// condition encoder. For a one-step student these cost about as much as the denoiser.
fn outside(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, pair, scan, device, network) =
        (b.runs, &b.config, &b.pair, &b.scan, &b.device, &b.network);
    let mut rows = Vec::new();
    let sweep = resample_to_count(&pair.ground_truth, 120_000, rng);
    // The lite condition, then what a dense one (`train --condition-points 25000`) costs.
    for (count, when) in [
        (
            config.scan_points,
            "every completion and training step does one",
        ),
        (25_000, "a dense condition's sample, once per scan"),
    ] {
        let mut sampled = Vec::new();
        let (fps_seconds, _) = time_runs(runs, || {
            sampled = farthest_point_sample(&sweep, count, &mut ChaCha8Rng::seed_from_u64(1));
        });
        rows.push(BenchRow::new(
            format!("farthest point sampling, 120,000 -> {count} points"),
            "s",
            fps_seconds,
            when,
        ));
        let condition = if count == config.scan_points {
            scan
        } else {
            &sampled
        };
        let encoder_seconds = time_fallible(runs, || {
            network.condition_encoder.encode(condition, config, device)
        })?;
        rows.push(BenchRow::new(
            format!("condition encoder, {count} scan points (lite)"),
            "s",
            encoder_seconds,
            "once per scan",
        ));
    }
    Ok(rows)
}

/// Lite denoiser forwards at the scene size and at 100,000 points, each beside burn's path.
fn forward(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, schedule, pair, network, condition) = (
        b.runs,
        &b.config,
        &b.schedule,
        &b.pair,
        &b.network,
        &b.condition,
    );
    let mut rows = Vec::new();
    for n in [25_000usize, 100_000] {
        let x_t = noisy(
            &resample_to_count(&pair.ground_truth, n, rng),
            schedule.sigma(500) as f32,
            rng,
        );
        let forward = || {
            network
                .denoiser
                .forward(&x_t, 500, condition, config)
                .and_then(tensor_values)
        };
        let seconds = time_fallible(runs, forward)?;
        let reference = time_fallible(runs, || with_reference_convolution(forward))?;
        let ratio = crate::bench::median(&reference) / crate::bench::median(&seconds);
        rows.push(BenchRow::new(
            format!("denoiser forward, {n} points (lite)"),
            "s",
            seconds,
            format!(
                "voxel {} m, channels {:?}, inference path; {ratio:.2}x faster than burn's path below",
                config.voxel_size, config.channels
            ),
        ));
        rows.push(BenchRow::new(
            format!("denoiser forward, {n} points (lite, burn path, baseline)"),
            "s",
            reference,
            "the same network through burn's tensor ops (the training path)",
        ));
    }
    Ok(rows)
}

/// LiDiff's own sizes: 0.05 m voxels, channels up to 256, 180,000 scene points.
fn lidiff(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, pair, device) = (b.runs, &b.pair, &b.device);
    let mut rows = Vec::new();
    let lidiff = ModelConfig::preset(Preset::Lidiff);
    let lidiff_network = DiffusionNetwork::new(&lidiff, 0, device)?;
    let lidiff_scan =
        farthest_point_sample(&crop_scan(&pair.scan, &lidiff), lidiff.scan_points, rng);
    let lidiff_condition =
        lidiff_network
            .condition_encoder
            .encode(&lidiff_scan, &lidiff, device)?;
    let lidiff_schedule = NoiseSchedule::from_config(&lidiff);
    for n in [25_000usize, 180_000] {
        let x_t = noisy(
            &resample_to_count(&pair.ground_truth, n, rng),
            lidiff_schedule.sigma(500) as f32,
            rng,
        );
        // One run at 180,000 points: it takes minutes on 2 cores.
        let repeats = if n > 100_000 { 1 } else { runs.min(3) };
        let seconds = time_fallible(repeats, || {
            lidiff_network
                .denoiser
                .forward(&x_t, 500, &lidiff_condition, &lidiff)
                .and_then(tensor_values)
        })?;
        rows.push(BenchRow::new(
            format!("denoiser forward, {n} points (lidiff)"),
            "s",
            seconds,
            format!(
                "voxel {} m, channels {:?}, inference path",
                lidiff.voxel_size, lidiff.channels
            ),
        ));
    }
    Ok(rows)
}

/// The refiner on a lite coarse completion (25,000 points → 150,000), with its scan lookup:
/// the cost refinement adds to every scan, next to one denoiser forward.
fn refiner(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, pair, device) = (b.runs, &b.config, &b.pair, &b.device);
    let mut rows = Vec::new();
    let refiner_config = RefinerConfig::preset(Preset::Lite);
    let refiner = RefinerModel::from_parts(
        RefinerNetwork::new(&refiner_config, 0, device)?,
        RefinerSidecar::new(refiner_config.clone(), None),
        device.clone(),
    );
    let coarse = noisy(
        &resample_to_count(&pair.ground_truth, config.scene_points, rng),
        0.15,
        rng,
    );
    let refine_seconds = time_fallible(runs, || refiner.refine(&coarse, &pair.scan))?;
    rows.push(BenchRow::new(
        format!(
            "refiner, {} -> {} points (lite)",
            config.scene_points,
            config.scene_points * refiner_config.upsampling
        ),
        "s",
        refine_seconds,
        format!(
            "voxel {} m, channels {:?}, scan crop + nearest-scan lookup included",
            refiner_config.voxel_size, refiner_config.channels
        ),
    ));
    Ok(rows)
}

/// One training step: forward + backward + Adam at the preset's scene size.
fn training(b: &Bench, mut rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, schedule, pair, scan) = (b.runs, &b.config, &b.schedule, &b.pair, &b.scan);
    let mut rows = Vec::new();
    let train_device = training_device();
    let mut trainee = DiffusionNetwork::new(config, 1, &train_device)?;
    let mut optimizer = AdamConfig::new().init();
    let example = TrainingExample {
        scan: scan.clone(),
        x0: resample_to_count(&pair.ground_truth, config.scene_points, rng),
        timestep: 500,
        noise: (0..config.scene_points * 3)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect(),
        conditioned: true,
    };
    let mut step_seconds = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = std::time::Instant::now();
        let loss = example_loss(&trainee, &example, config, schedule, &train_device)?;
        let grads = GradientsParams::from_grads(loss.backward(), &trainee);
        trainee = optimizer.step(1e-4, trainee, grads);
        step_seconds.push(start.elapsed().as_secs_f64());
    }
    rows.push(BenchRow::new(
        format!(
            "training step, {} scene / {} scan points (lite)",
            config.scene_points, config.scan_points
        ),
        "s",
        step_seconds,
        "forward + backward + Adam",
    ));
    Ok(rows)
}

/// One 32→32 submanifold conv on the voxels of 100k noisy points, against burn's path, a
/// dense matmul with the same number of multiply-adds and a 2048³ SGEMM.
fn conv(b: &Bench, rng: &mut ChaCha8Rng) -> Result<Vec<BenchRow>> {
    let (runs, config, pair, device) = (b.runs, &b.config, &b.pair, &b.device);
    let mut rows = Vec::new();
    let x_t = noisy(
        &resample_to_count(&pair.ground_truth, 100_000, rng),
        0.05,
        rng,
    );
    let keys: Vec<_> = x_t
        .iter()
        .map(|&p| crate::geometry::voxel_at_point(p, config.voxel_size))
        .collect();
    // The voxels in the network's order (Morton, as `SparseHierarchy` numbers them) and in
    // order of first appearance (the points' order, as before).
    let (voxels, _) = VoxelSet::from_keys_spatial(&keys);
    let (unsorted, _) = VoxelSet::from_keys(keys.iter().copied());
    let map = KernelMap::submanifold(&voxels, device);
    let unsorted_map = KernelMap::submanifold(&unsorted, device);
    let channels = 32;
    let conv = SparseConv::new(27, channels, channels, rng, device);
    let features = Tensor::<2>::random(
        [voxels.len(), channels],
        burn::tensor::Distribution::Default,
        device,
    );
    // The multiply-adds per channel pair: the map's pairs, built here once and shared by
    // every run below (as a UNet level's convolutions share them).
    let products = map.tap_pairs().len();
    let flops = 2.0 * (products * channels * channels) as f64;
    let rows_in = Rows::from_tensor(features.clone());
    // A map's tap pairs are built once, on its first convolution, and shared by every
    // convolution on its level: timed on their own, and built before the conv's runs.
    let pairs_seconds = time_fallible(runs, || {
        Ok(TapPairs::new(&map.neighbours, map.offsets, map.inputs))
    })?;
    unsorted_map.tap_pairs();
    // The conv, its first-appearance twin and the SGEMM in turns, so that all three see the
    // same moments of a noisy machine.
    const SGEMM: usize = 2048;
    sgemm_seconds(SGEMM);
    let (mut conv_seconds, mut unsorted_seconds, mut sgemm) = (vec![], vec![], vec![]);
    for _ in 0..runs {
        conv_seconds.extend(time_fallible(1, || Ok(conv.infer(&rows_in, &map)))?);
        unsorted_seconds.extend(time_fallible(
            1,
            || Ok(conv.infer(&rows_in, &unsorted_map)),
        )?);
        sgemm.push(sgemm_seconds(SGEMM));
    }
    let reference_seconds = time_fallible(runs, || {
        with_reference_convolution(|| tensor_values(conv.forward(features.clone(), &map)))
    })?;
    let a = Tensor::<2>::random(
        [products, channels],
        burn::tensor::Distribution::Default,
        device,
    );
    let b = Tensor::<2>::random(
        [channels, channels],
        burn::tensor::Distribution::Default,
        device,
    );
    let dense_seconds = time_fallible(runs, || tensor_values(a.clone().matmul(b.clone())))?;
    let sgemm_flops = 2.0 * (SGEMM * SGEMM * SGEMM) as f64;
    let gflops = |seconds: &[f64], flops: f64| -> Vec<f64> {
        seconds.iter().map(|s| flops / s / 1e9).collect()
    };
    let conv_rate = crate::bench::median(&gflops(&conv_seconds, flops));
    let sgemm_rate = crate::bench::median(&gflops(&sgemm, sgemm_flops));
    let reference_median = crate::bench::median(&reference_seconds);
    let conv_median = crate::bench::median(&conv_seconds);
    rows.push(BenchRow::new(
        format!(
            "sparse conv 3x3x3 {channels}->{channels}, {} voxels",
            voxels.len()
        ),
        "GFLOP/s",
        gflops(&conv_seconds, flops),
        format!(
            "{products} taps, {:.1} ms median; {:.0}% of the 2048^3 SGEMM below, {:.2}x burn's path",
            conv_median * 1e3,
            100.0 * conv_rate / sgemm_rate,
            reference_median / conv_median
        ),
    ));
    rows.push(BenchRow::new(
        format!("tap pairs of that map, {} voxels", voxels.len()),
        "s",
        pairs_seconds,
        "once per map: a UNet level's convolutions share them (not in the conv's time above)",
    ));
    rows.push(BenchRow::new(
        format!(
            "sparse conv 3x3x3 {channels}->{channels}, {} voxels, first-appearance order",
            voxels.len()
        ),
        "GFLOP/s",
        gflops(&unsorted_seconds, flops),
        format!(
            "the same voxels numbered in their points' order: taps read rows far apart; {:.1} ms median",
            crate::bench::median(&unsorted_seconds) * 1e3
        ),
    ));
    rows.push(BenchRow::new(
        format!(
            "sparse conv 3x3x3 {channels}->{channels}, {} voxels (burn path, baseline)",
            voxels.len()
        ),
        "GFLOP/s",
        gflops(&reference_seconds, flops),
        format!(
            "per-offset gather, matmul, scatter-add tensors: {:.1} ms median",
            reference_median * 1e3
        ),
    ));
    rows.push(BenchRow::new(
        format!("dense matmul [{products}x{channels}]@[{channels}x{channels}] (baseline)"),
        "GFLOP/s",
        gflops(&dense_seconds, flops),
        format!(
            "burn, same FLOP count, {:.1} ms median",
            crate::bench::median(&dense_seconds) * 1e3
        ),
    ));
    rows.push(BenchRow::new(
        format!("SGEMM {SGEMM}^3 (baseline)"),
        "GFLOP/s",
        gflops(&sgemm, sgemm_flops),
        "gemm crate on every thread: this CPU's dense ceiling, same run",
    ));
    Ok(rows)
}

/// Seconds per completed scan (crop, FPS, encoder, every step; no refiner) of the trained
/// models, on the synthetic sweep.
fn per_scan(b: &Bench, models: &PerScanModels) -> Result<Vec<BenchRow>> {
    let (runs, pair) = (b.runs, &b.pair);
    let mut rows = Vec::new();
    let per_scan = [
        (models.student.as_ref(), "student", 8usize),
        (models.student.as_ref(), "student", 1),
        (models.teacher.as_ref(), "teacher", 50),
    ];
    for (model, role, steps) in per_scan {
        let Some(model) = model else { continue };
        let options = model.sample_options(Some(steps), None, None, 0, Solver::default())?;
        let cfg = options.cfg_weight;
        let guided = options.guided_steps();
        let seconds = time_fallible(if steps > 8 { runs.min(3) } else { runs }, || {
            model.complete(&pair.scan, &options)
        })?;
        rows.push(BenchRow::new(
            format!("complete, {role}@{steps} w={cfg} (lite), per scan"),
            "s",
            seconds,
            format!(
                "{} network forwards of {} points ({guided} of {steps} steps guided); crop, FPS and encoder included",
                steps + guided,
                model.config().scene_points
            ),
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_parse_by_name_and_run_alone() {
        for section in Section::ALL {
            assert_eq!(Section::parse(section.name()), Ok(section));
        }
        let e = Section::parse("gemm").unwrap_err();
        assert!(e.contains("\"gemm\"") && e.contains("per-scan"), "{e}");
        let rows = benchmark(1, &PerScanModels::default(), &[Section::Outside]).unwrap();
        let names: Vec<_> = rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names.len(), 5, "{names:?}");
        for dense in [0, 2] {
            assert!(
                names[dense].starts_with("farthest point sampling"),
                "{names:?}"
            );
            assert!(
                names[dense + 1].starts_with("condition encoder"),
                "{names:?}"
            );
        }
        assert_eq!(names[4], "model benchmark peak RSS");
    }
}
