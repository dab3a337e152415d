//! The refiner's objective: the Chamfer distance between the refined scene and the scan's
//! ground truth, `(mean_r d(r, GT) + mean_g d(g, R)) / 2` with Euclidean (not squared)
//! distances, exactly the CD that `eval` reports. Nearest neighbours are found outside the
//! graph (kiddo) and the distances are differentiated through the refined points. Adam with
//! warm-up and cosine decay on the shared [`RunLog`] skeleton; every step draws one example
//! and one augmentation (rotation, flips, scale), applied to the coarse cloud, the scan and the
//! ground truth alike.

use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint;
use crate::model::network::index_tensor;
use crate::model::preprocess::Augmentation;
use crate::model::refine::{RefinerConfig, RefinerInput, RefinerNetwork, RefinerSidecar};
use crate::model::tensor_values;
use crate::spatial::KdTree;

use super::{LossRow, RunLog, RunOptions, csv_field, resume_adam, save_adam};

/// One training example: a coarse completion, the scan it completes and its ground truth, all
/// in the sensor frame, the scan and ground truth already cropped to the refiner's range.
#[derive(Debug, Clone, Default)]
pub struct RefinerExample {
    pub coarse: Vec<Point>,
    pub scan: Vec<Point>,
    pub ground_truth: Vec<Point>,
}

/// Settings of one refiner training run ([`RunConfig::refiner`] gives the defaults).
pub type RefinerTrainOptions = RunOptions;

/// One row of the refiner's loss log.
#[derive(Debug, Clone, PartialEq)]
pub struct RefinerLoss {
    pub step: usize,
    /// The Chamfer distance of this step's refined scene, metres.
    pub chamfer: f64,
    /// Mean distance from each refined point to the ground truth (precision side).
    pub to_ground_truth: f64,
    /// Mean distance from each ground-truth point to the refined scene (recall side).
    pub from_ground_truth: f64,
    pub learning_rate: f64,
    pub seconds: f64,
}

impl LossRow for RefinerLoss {
    const HEADER: &'static str =
        "step,chamfer,to_ground_truth,from_ground_truth,learning_rate,seconds";
    const TITLE: &'static str = "refiner Chamfer distance (m)";

    fn step(&self) -> usize {
        self.step
    }

    fn seconds(&self) -> f64 {
        self.seconds
    }

    fn headline(&self) -> f64 {
        self.chamfer
    }

    fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{:e},{:.4}",
            self.step,
            self.chamfer,
            self.to_ground_truth,
            self.from_ground_truth,
            self.learning_rate,
            self.seconds
        )
    }

    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self> {
        let f: Vec<&str> = line.split(',').collect();
        let float = |i, name| csv_field::<f64>(&f, i, name, path, line_number);
        Ok(Self {
            step: csv_field(&f, 0, "step", path, line_number)?,
            chamfer: float(1, "chamfer")?,
            to_ground_truth: float(2, "to_ground_truth")?,
            from_ground_truth: float(3, "from_ground_truth")?,
            learning_rate: float(4, "learning_rate")?,
            seconds: float(5, "seconds")?,
        })
    }

    fn series(&self) -> Vec<(&'static str, Option<f64>)> {
        vec![
            ("chamfer", Some(self.chamfer)),
            ("refined → ground truth", Some(self.to_ground_truth)),
            ("ground truth → refined", Some(self.from_ground_truth)),
        ]
    }
}

/// The Chamfer loss of `refined` (`[n, 3]`, differentiable) against `ground_truth` and its
/// tree; also returns the two directions' values.
pub fn chamfer_loss(
    refined: Tensor<2>,
    ground_truth: &[Point],
    ground_truth_tree: &KdTree,
) -> Result<(Tensor<1>, f64, f64)> {
    if ground_truth.is_empty() {
        return Err(Error::invalid("the refiner needs ground-truth points"));
    }
    let device = refined.device();
    let values = tensor_values(refined.clone().detach())?;
    let points: Vec<Point> = values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    if points.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::Model("refined points became non-finite".into()));
    }
    let nearest_truth: Vec<f32> = ground_truth_tree
        .nearest_all(&points)
        .into_iter()
        .flat_map(|n| ground_truth[n.map_or(0, |n| n.index)])
        .collect();
    let targets =
        Tensor::<2>::from_data(TensorData::new(nearest_truth, [points.len(), 3]), &device);
    let refined_tree = KdTree::new(&points);
    let nearest_refined: Vec<usize> = refined_tree
        .nearest_all(ground_truth)
        .into_iter()
        .map(|n| n.map_or(0, |n| n.index))
        .collect();
    let truth = Tensor::<2>::from_data(
        TensorData::new(
            ground_truth.iter().flatten().copied().collect::<Vec<f32>>(),
            [ground_truth.len(), 3],
        ),
        &device,
    );
    let distance = |d: Tensor<2>| (d.square().sum_dim(1) + 1e-10).sqrt().mean();
    let to_truth = distance(refined.clone() - targets);
    let from_truth = distance(refined.select(0, index_tensor(&nearest_refined, &device)) - truth);
    let (a, b) = (
        to_truth.clone().into_scalar::<f32>() as f64,
        from_truth.clone().into_scalar::<f32>() as f64,
    );
    Ok(((to_truth + from_truth) * 0.5, a, b))
}

/// The loss of one example under `augmentation`, on the network's device.
pub fn example_loss(
    network: &RefinerNetwork,
    example: &RefinerExample,
    augmentation: &Augmentation,
    config: &RefinerConfig,
    device: &Device,
) -> Result<(Tensor<1>, f64, f64)> {
    let coarse = augmentation.apply_all(&example.coarse);
    let scan = augmentation.apply_all(&example.scan);
    let ground_truth = augmentation.apply_all(&example.ground_truth);
    let scan_tree = KdTree::new(&scan);
    let input = RefinerInput::new(&coarse, &scan, &scan_tree, config, device)?;
    let refined = network.forward(&input, config);
    chamfer_loss(refined, &ground_truth, &KdTree::new(&ground_truth))
}

/// What a finished refiner run did.
pub type RefinerSummary = super::RunSummary;

/// Trains a refiner on `examples`. `on_step` sees every step (for a progress bar).
pub fn train_refiner(
    config: &RefinerConfig,
    examples: &[RefinerExample],
    opts: &RefinerTrainOptions,
    on_step: &mut dyn FnMut(&RefinerLoss),
) -> Result<RefinerSummary> {
    train_refiner_from(config, examples, opts, None, None, on_step)
}

/// [`train_refiner`] starting from the weights of the refiner at `init` (fine-tuning: same
/// configuration, fresh optimiser and schedule) instead of a seeded initialisation.
/// `trained_on` (the `complete` flags whose input the examples were composed as) goes into
/// every checkpoint's sidecar; a resumed run must have been trained on the same.
pub fn train_refiner_from(
    config: &RefinerConfig,
    examples: &[RefinerExample],
    opts: &RefinerTrainOptions,
    init: Option<&std::path::Path>,
    trained_on: Option<&str>,
    on_step: &mut dyn FnMut(&RefinerLoss),
) -> Result<RefinerSummary> {
    config.validate()?;
    opts.run.validate()?;
    if examples.is_empty() {
        return Err(Error::invalid(
            "refiner training needs at least one coarse completion / ground-truth pair",
        ));
    }
    if let Some(i) = examples
        .iter()
        .position(|e| e.coarse.is_empty() || e.ground_truth.is_empty())
    {
        return Err(Error::invalid(format!(
            "refiner example {i} has no coarse or no ground-truth points"
        )));
    }
    let device = super::training_device();
    let optimizer: ModuleOptimizer = AdamConfig::new().init();
    let (mut network, mut optimizer, first_step, seconds_before) = match &opts.artifacts.resume {
        None => {
            let mut network = RefinerNetwork::new(config, opts.run.seed, &device)?;
            if let Some(path) = init {
                let sidecar = RefinerSidecar::read(path)?;
                if !same_network(&sidecar.config, config) {
                    return Err(Error::invalid(format!(
                        "--init {}: refiner has a different network (preset {:?})",
                        path.display(),
                        sidecar.config.preset
                    )));
                }
                checkpoint::load_weights_file(&mut network, path, config.preset.name())?;
            }
            (network, optimizer, 0, 0.0)
        }
        Some(path) => {
            let sidecar = RefinerSidecar::read(path)?;
            if &sidecar.config != config {
                return Err(Error::invalid(format!(
                    "{}: refiner was trained with a different configuration (preset {:?})",
                    path.display(),
                    sidecar.config.preset
                )));
            }
            if let (Some(before), Some(now)) = (sidecar.trained_on.as_deref(), trained_on)
                && before != now
            {
                return Err(Error::invalid(format!(
                    "{}: refiner was trained on the input of `{before}`, and this run composes \
                     that of `{now}`",
                    path.display()
                )));
            }
            let state = sidecar
                .training
                .ok_or_else(|| Error::format(path, "checkpoint has no training state to resume"))?;
            let mut network = RefinerNetwork::new(config, 0, &device)?;
            checkpoint::load_weights_file(&mut network, path, config.preset.name())?;
            let (network, optimizer) = resume_adam(network, &state, path, optimizer)?;
            (network, optimizer, state.step, state.seconds)
        }
    };
    let mut log =
        RunLog::<RefinerLoss>::open(&opts.run, &opts.artifacts, first_step, seconds_before)?;
    while !log.is_finished() {
        let start = Instant::now();
        let step = log.completed_steps();
        let lr = log.learning_rate();
        let mut rng = log.rng();
        let example = &examples[rng.random_range(0..examples.len())];
        let augmentation = Augmentation::random(&mut rng);
        let (loss, to_truth, from_truth) =
            example_loss(&network, example, &augmentation, config, &device)?;
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(Error::Model(format!(
                "refiner loss became {value} at step {}",
                step + 1
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(lr, network, grads);
        let row = RefinerLoss {
            step: step + 1,
            chamfer: value,
            to_ground_truth: to_truth,
            from_ground_truth: from_truth,
            learning_rate: lr,
            seconds: start.elapsed().as_secs_f64(),
        };
        let due = log.record(row.clone())?;
        on_step(&row);
        if due {
            let output = &opts.artifacts.output;
            let optimizer_file = save_adam(&optimizer, output)?;
            let mut sidecar = RefinerSidecar::new(
                config.clone(),
                Some(log.training_state(optimizer_file, checkpoint::param_ids(&network))),
            );
            sidecar.trained_on = trained_on.map(str::to_string);
            checkpoint::save_module(&network.valid(), &sidecar, output)?;
            log.checkpointed()?;
        }
    }
    Ok(log.summary())
}

/// Whether two configurations have the same network (weights of one load into the other):
/// everything but `coarse_points`, which only says how a scan is sampled for it.
fn same_network(a: &RefinerConfig, b: &RefinerConfig) -> bool {
    a == &RefinerConfig {
        coarse_points: a.coarse_points,
        ..b.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Loadable;
    use crate::model::checkpoint::parameter_values;
    use crate::model::config::Preset;
    use crate::model::refine::RefinerModel;
    use crate::model::synthetic::synthetic_pair;
    use crate::model::training::RunConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A coarse completion as the diffusion model gives it: a sample of the ground truth,
    /// scattered by `noise` metres.
    fn example(seed: u64, noise: f32) -> RefinerExample {
        let config = RefinerConfig::preset(Preset::Tiny);
        let pair = synthetic_pair(seed, 10.0, 0.2, 16);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, noise).unwrap();
        let coarse = pair
            .ground_truth
            .iter()
            .step_by(6)
            .map(|p| p.map(|v| v + normal.sample(&mut rng)))
            .collect();
        RefinerExample {
            coarse,
            scan: config.crop_scan(&pair.scan),
            ground_truth: config.crop_ground_truth(&pair.ground_truth),
        }
    }

    /// CD of `refined` to `truth`, brute force.
    fn chamfer(refined: &[Point], truth: &[Point]) -> f64 {
        let nearest = |p: &Point, cloud: &[Point]| {
            cloud
                .iter()
                .map(|q| (0..3).map(|a| ((p[a] - q[a]) as f64).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        };
        let a = refined.iter().map(|p| nearest(p, truth)).sum::<f64>() / refined.len() as f64;
        let b = truth.iter().map(|p| nearest(p, refined)).sum::<f64>() / truth.len() as f64;
        (a + b) / 2.0
    }

    #[test]
    fn the_loss_is_the_metrics_chamfer_distance_and_its_gradient_matches_finite_differences() {
        let device = super::super::training_device();
        let truth: Vec<Point> = (0..40)
            .map(|i| [i as f32 * 0.3, (i % 7) as f32 * 0.2, 0.1 * (i % 3) as f32])
            .collect();
        let refined: Vec<Point> = (0..25)
            .map(|i| [i as f32 * 0.45 + 0.07, (i % 5) as f32 * 0.27 - 0.03, 0.05])
            .collect();
        let flat: Vec<f32> = refined.iter().flatten().copied().collect();
        let tree = KdTree::new(&truth);
        let tensor =
            Tensor::<2>::from_data(TensorData::new(flat.clone(), [25, 3]), &device).require_grad();
        let (loss, _, _) = chamfer_loss(tensor.clone(), &truth, &tree).unwrap();
        let value = loss.clone().into_scalar::<f32>() as f64;
        assert!((value - chamfer(&refined, &truth)).abs() < 1e-5, "{value}");
        let grads = loss.backward();
        let gradient = tensor_values(tensor.grad(&grads).unwrap()).unwrap();
        let eps = 1e-3f32;
        for i in [0usize, 7, 20, 41, 74] {
            let at = |delta: f32| {
                let mut moved = refined.clone();
                moved[i / 3][i % 3] += delta;
                chamfer(&moved, &truth)
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps as f64);
            assert!(
                (numeric - gradient[i] as f64).abs() < 1e-3,
                "coordinate {i}: autodiff {} vs finite difference {numeric}",
                gradient[i]
            );
        }
    }

    #[test]
    fn refiner_parameter_gradients_match_finite_differences() {
        // A smooth loss of the refined points (a fixed weighted sum), through the whole network:
        // sparse convolutions, norms, the head, tanh and the upsampling reshape.
        let config = RefinerConfig::preset(Preset::Tiny);
        let device = super::super::training_device();
        let ex = example(5, 0.1);
        let tree = KdTree::new(&ex.scan);
        let input = RefinerInput::new(&ex.coarse, &ex.scan, &tree, &config, &device).unwrap();
        let base = RefinerNetwork::new(&config, 3, &device).unwrap();
        let dense = |weight: Vec<f32>, like: &crate::model::network::Dense| {
            let dims = like.weight.val().dims();
            crate::model::network::Dense {
                weight: burn::module::Param::from_data(TensorData::new(weight, dims), &device),
                bias: like.bias.clone(),
            }
        };
        // Larger head weights, so the offsets (and their gradients) are not ~0.
        let head_out: Vec<f32> = tensor_values(base.head_out.weight.val())
            .unwrap()
            .iter()
            .map(|w| w * 50.0)
            .collect();
        let head_hidden = tensor_values(base.head_hidden.weight.val()).unwrap();
        let build = |out: &[f32], hidden: &[f32]| RefinerNetwork {
            head_out: dense(out.to_vec(), &base.head_out),
            head_hidden: dense(hidden.to_vec(), &base.head_hidden),
            ..base.clone()
        };
        let rows = ex.coarse.len() * config.upsampling;
        let weights: Vec<f32> = (0..rows * 3)
            .map(|i| ((i * 37) % 11) as f32 / 11.0 - 0.5)
            .collect();
        let weights = Tensor::<2>::from_data(TensorData::new(weights, [rows, 3]), &device);
        let loss_of = |n: &RefinerNetwork| (n.forward(&input, &config) * weights.clone()).sum();
        let network = build(&head_out, &head_hidden);
        let grads = loss_of(&network).backward();
        // The loss is f32, so a finite difference has rounding noise that grows as the step
        // shrinks, and a large step moves some pre-activations across LeakyReLU's kink. Which
        // step lands between the two depends on the GEMM kernel's summation order (AVX2 and
        // AVX-512 differ), so the better of two steps is checked: a wrong gradient fails both.
        let steps = [2e-3f32, 4e-3];
        let mut checked = 0;
        for which in 0..2 {
            let param = if which == 0 {
                &network.head_out.weight
            } else {
                &network.head_hidden.weight
            };
            let grad = tensor_values(param.grad(&grads).expect("parameter gradient")).unwrap();
            let values = if which == 0 { &head_out } else { &head_hidden };
            for i in [0usize, 5, values.len() / 2, values.len() - 1] {
                let at = |delta: f32| {
                    let mut moved = values.clone();
                    moved[i] += delta;
                    let n = if which == 0 {
                        build(&moved, &head_hidden)
                    } else {
                        build(&head_out, &moved)
                    };
                    loss_of(&n).into_scalar::<f32>() as f64
                };
                let analytic = grad[i] as f64;
                let error = |eps: f32| {
                    let numeric = (at(eps) - at(-eps)) / (2.0 * eps as f64);
                    let scale = numeric.abs().max(analytic.abs()).max(1e-2);
                    ((numeric - analytic).abs() / scale, numeric)
                };
                let (best, numeric) = steps
                    .iter()
                    .map(|&eps| error(eps))
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .unwrap();
                assert!(
                    best < 0.08,
                    "parameter {which} [{i}]: autodiff {analytic} vs finite difference {numeric}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 8);
    }

    #[test]
    fn training_the_tiny_refiner_lowers_the_chamfer_distance_of_held_out_scenes() {
        let config = RefinerConfig::preset(Preset::Tiny);
        let train: Vec<RefinerExample> = (0..4).map(|s| example(s, 0.12)).collect();
        let held_out = example(99, 0.12);
        let dir = tempfile::tempdir().unwrap();
        let output = dir.path().join("tiny-refiner.safetensors");
        let mut opts = RefinerTrainOptions::new(RunConfig::refiner(150), &output);
        opts.run.learning_rate = 3e-3;
        opts.run.warmup_steps = 10;
        opts.run.checkpoint_every = 0;
        opts.artifacts = opts.artifacts.with_default_logs("loss");
        let summary = train_refiner(&config, &train, &opts, &mut |_| {}).unwrap();
        let model = RefinerModel::load(&output).unwrap();
        let refined = model.refine(&held_out.coarse, &held_out.scan).unwrap();
        assert_eq!(refined.len(), 6 * held_out.coarse.len());
        let before = chamfer(&held_out.coarse, &held_out.ground_truth);
        let after = chamfer(&refined, &held_out.ground_truth);
        eprintln!(
            "training CD {:.4} -> {:.4}; held-out CD {before:.4} -> {after:.4}",
            summary.initial_loss, summary.final_loss
        );
        assert!(
            summary.final_loss < 0.85 * summary.initial_loss,
            "{summary:?}"
        );
        assert!(after < 0.85 * before, "held-out CD {before} -> {after}");
        let csv = std::fs::read_to_string(output.with_extension("loss.csv")).unwrap();
        assert_eq!(csv.lines().count(), 151);
        assert!(
            std::fs::metadata(output.with_extension("loss.png"))
                .unwrap()
                .len()
                > 1000
        );
    }

    #[test]
    fn resuming_reproduces_an_uninterrupted_run_bit_for_bit() {
        let config = RefinerConfig::preset(Preset::Tiny);
        let train: Vec<RefinerExample> = (0..2).map(|s| example(s, 0.1)).collect();
        let dir = tempfile::tempdir().unwrap();
        let straight = dir.path().join("straight.safetensors");
        let mut opts = RefinerTrainOptions::new(RunConfig::refiner(6), &straight);
        opts.run.checkpoint_every = 3;
        opts.run.warmup_steps = 2;
        let copy = dir.path().join("copy.safetensors");
        train_refiner(&config, &train, &opts, &mut |row| {
            if row.step == 4 {
                for path in [
                    straight.clone(),
                    checkpoint::sidecar_path(&straight),
                    checkpoint::optimizer_path(&straight),
                ] {
                    let target = copy.with_file_name(
                        path.file_name()
                            .unwrap()
                            .to_string_lossy()
                            .replace("straight", "copy"),
                    );
                    std::fs::copy(&path, target).unwrap();
                }
            }
        })
        .unwrap();
        let mut resumed = opts.clone();
        resumed.artifacts.output = dir.path().join("resumed.safetensors");
        resumed.artifacts.resume = Some(copy.clone());
        let summary = train_refiner(&config, &train, &resumed, &mut |_| {}).unwrap();
        assert_eq!((summary.first_step, summary.final_step), (3, 6));
        let a = RefinerModel::load(&straight).unwrap();
        let b = RefinerModel::load(&resumed.artifacts.output).unwrap();
        let initial = parameter_values(&RefinerNetwork::new(&config, 0, &Device::flex()).unwrap());
        assert_ne!(parameter_values(a.network()), initial);
        assert_eq!(parameter_values(a.network()), parameter_values(b.network()));
        let mut again = resumed.clone();
        again.artifacts.resume = Some(resumed.artifacts.output.clone());
        assert!(train_refiner(&config, &train, &again, &mut |_| {}).is_err());
    }
}
