//! The teacher's objective: LiDiff's denoising loss with its augmentations and classifier-free
//! condition dropout, Adam with warm-up and cosine decay, on the shared [`RunLog`] skeleton
//! (checkpoints with `--resume`, the CSV loss log and the loss plot).

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint::{self, ModelRole, SIDECAR_FORMAT, Sidecar};
use crate::model::config::ModelConfig;
use crate::model::diffusion::{NoiseSchedule, denoising_loss};
use crate::model::network::{Condition, DiffusionNetwork};
use crate::model::preprocess::{
    Augmentation, crop_ground_truth, crop_scan, farthest_point_sample, resample_to_count,
};

use super::{
    LossRow, RunLog, RunOptions, add_noise, csv_field, resume_adam, save_adam, standard_normal,
    step_rng, training_device,
};

/// One training example: a raw scan and its LiDiff ground truth, both in the sensor frame.
#[derive(Debug, Clone, Default)]
pub struct TrainingPair {
    pub scan: Vec<Point>,
    pub ground_truth: Vec<Point>,
}

/// Settings of one teacher training run ([`RunConfig::teacher`] gives the defaults).
pub type TrainOptions = RunOptions;

/// Reported after every step.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    /// Steps completed (1-based after the first step).
    pub step: usize,
    pub total: usize,
    pub loss: f64,
    /// Wall-clock seconds of this step.
    pub seconds_per_step: f64,
    pub learning_rate: f64,
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Step the run started from (0 unless resumed).
    pub first_step: usize,
    /// Steps completed in total.
    pub final_step: usize,
    /// Mean loss of the first and last tenth (at least one step) of this run's steps.
    pub initial_loss: f64,
    pub final_loss: f64,
    /// Median seconds per step of this run.
    pub seconds_per_step: f64,
    pub seconds: f64,
    pub checkpoint: PathBuf,
}

/// A training pair with its cropped, farthest-point-sampled scan cached on first use.
struct PreparedPair<'a> {
    pair: &'a TrainingPair,
    scan: Option<Vec<Point>>,
}

/// Draws the training examples of a run: step `s` always gets the same pair, augmentation,
/// timestep, noise and condition dropout for the same seed, whatever ran before it.
pub struct TrainingSampler<'a> {
    pairs: Vec<PreparedPair<'a>>,
    config: ModelConfig,
    seed: u64,
}

impl<'a> TrainingSampler<'a> {
    pub fn new(pairs: &'a [TrainingPair], config: &ModelConfig, seed: u64) -> Self {
        Self {
            pairs: pairs
                .iter()
                .map(|pair| PreparedPair { pair, scan: None })
                .collect(),
            config: config.clone(),
            seed,
        }
    }

    /// The example of step `step`.
    pub fn draw(&mut self, step: usize) -> Result<TrainingExample> {
        draw_example(&mut self.pairs, &self.config, self.seed, step)
    }
}

/// One drawn training example.
pub struct TrainingExample {
    pub scan: Vec<Point>,
    pub x0: Vec<Point>,
    pub timestep: usize,
    pub noise: Vec<f32>,
    pub conditioned: bool,
}

impl TrainingExample {
    /// `x_t = x0 + σ_t ε`.
    pub fn noisy(&self, schedule: &NoiseSchedule) -> Vec<Point> {
        add_noise(&self.x0, &self.noise, schedule.sigma(self.timestep) as f32)
    }
}

fn draw_example(
    pairs: &mut [PreparedPair],
    config: &ModelConfig,
    seed: u64,
    step: usize,
) -> Result<TrainingExample> {
    let mut rng = step_rng(seed, step);
    let index = rng.random_range(0..pairs.len());
    let prepared = &mut pairs[index];
    if prepared.scan.is_none() {
        let cropped = crop_scan(&prepared.pair.scan, config);
        let mut fps_rng =
            ChaCha8Rng::seed_from_u64(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        prepared.scan = Some(farthest_point_sample(
            &cropped,
            config.scan_points,
            &mut fps_rng,
        ));
    }
    let scan = prepared.scan.as_deref().unwrap_or_default();
    let ground_truth = crop_ground_truth(&prepared.pair.ground_truth, config);
    if scan.is_empty() || ground_truth.is_empty() {
        return Err(Error::invalid(format!(
            "training pair {index} has no scan or ground-truth points inside {} m",
            config.max_range
        )));
    }
    let augmentation = Augmentation::random(&mut rng);
    let x0 = augmentation.apply_all(&resample_to_count(
        &ground_truth,
        config.scene_points,
        &mut rng,
    ));
    let scan = augmentation.apply_all(scan);
    let timestep = rng.random_range(0..config.diffusion_steps);
    let noise = standard_normal(x0.len() * 3, &mut rng);
    let conditioned = !rng.random_bool(config.condition_dropout);
    Ok(TrainingExample {
        scan,
        x0,
        timestep,
        noise,
        conditioned,
    })
}

/// The denoising loss of one example (on the network's device, with autodiff if it has it).
pub fn example_loss(
    network: &DiffusionNetwork,
    example: &TrainingExample,
    config: &ModelConfig,
    schedule: &NoiseSchedule,
    device: &Device,
) -> Result<Tensor<1>> {
    let condition = if example.conditioned {
        network
            .condition_encoder
            .encode(&example.scan, config, device)?
    } else {
        Condition::unconditional(config, device)
    };
    let x_t = example.noisy(schedule);
    let predicted = network
        .denoiser
        .forward(&x_t, example.timestep, &condition, config)?;
    let noise = Tensor::<2>::from_data(
        TensorData::new(example.noise.clone(), [x_t.len(), 3]),
        device,
    );
    Ok(denoising_loss(
        predicted,
        noise,
        config.regularization_weight,
    ))
}

/// One row of the teacher's loss log.
#[derive(Debug, Clone, PartialEq)]
pub struct TeacherLoss {
    pub step: usize,
    pub loss: f64,
    pub learning_rate: f64,
    pub timestep: usize,
    pub conditioned: bool,
    pub seconds: f64,
}

impl LossRow for TeacherLoss {
    const HEADER: &'static str = "step,loss,learning_rate,timestep,conditioned,seconds";
    const TITLE: &'static str = "denoising loss";

    fn step(&self) -> usize {
        self.step
    }

    fn seconds(&self) -> f64 {
        self.seconds
    }

    fn headline(&self) -> f64 {
        self.loss
    }

    fn to_csv(&self) -> String {
        format!(
            "{},{},{:e},{},{},{:.4}",
            self.step,
            self.loss,
            self.learning_rate,
            self.timestep,
            self.conditioned as u8,
            self.seconds
        )
    }

    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self> {
        let f: Vec<&str> = line.split(',').collect();
        let field = |i, name| csv_field::<f64>(&f, i, name, path, line_number);
        Ok(Self {
            step: csv_field(&f, 0, "step", path, line_number)?,
            loss: field(1, "loss")?,
            learning_rate: field(2, "learning_rate").unwrap_or(0.0),
            timestep: csv_field(&f, 3, "timestep", path, line_number).unwrap_or(0),
            conditioned: csv_field::<u8>(&f, 4, "conditioned", path, line_number).unwrap_or(1) != 0,
            seconds: field(5, "seconds").unwrap_or(0.0),
        })
    }

    fn series(&self) -> Vec<(&'static str, Option<f64>)> {
        vec![("loss", Some(self.loss))]
    }
}

/// The model at `path` (to resume or fine-tune), refused unless trained with `config`.
fn load_same_config(
    path: &Path,
    config: &ModelConfig,
    device: &Device,
) -> Result<(DiffusionNetwork, Sidecar)> {
    let (network, sidecar) = checkpoint::load(path, device)?;
    if &sidecar.config != config {
        return Err(Error::invalid(format!(
            "{}: checkpoint was trained with a different configuration (preset {:?})",
            path.display(),
            sidecar.config.preset
        )));
    }
    Ok((network, sidecar))
}

/// Trains a teacher on `pairs`. `on_step` sees every step (for a progress bar).
pub fn train(
    config: &ModelConfig,
    pairs: &[TrainingPair],
    opts: &TrainOptions,
    on_step: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainSummary> {
    train_from(config, pairs, opts, None, on_step)
}

/// [`train`] starting from the weights of the teacher at `init` (fine-tuning on new data: same
/// configuration, fresh optimiser and schedule, step count from 0) instead of a seeded
/// initialisation.
pub fn train_from(
    config: &ModelConfig,
    pairs: &[TrainingPair],
    opts: &TrainOptions,
    init: Option<&Path>,
    on_step: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainSummary> {
    config.validate()?;
    opts.run.validate()?;
    if pairs.is_empty() {
        return Err(Error::invalid(
            "training needs at least one scan / ground-truth pair",
        ));
    }
    let device = training_device();
    let schedule = NoiseSchedule::from_config(config);
    let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
    let (mut network, first_step, seconds_before) = match &opts.artifacts.resume {
        None => match init {
            None => (
                DiffusionNetwork::new(config, opts.run.seed, &device)?,
                0,
                0.0,
            ),
            Some(path) => (load_same_config(path, config, &device)?.0, 0, 0.0),
        },
        Some(path) => {
            let (network, sidecar) = load_same_config(path, config, &device)?;
            let state = sidecar
                .training
                .ok_or_else(|| Error::format(path, "checkpoint has no training state to resume"))?;
            let (network, resumed) = resume_adam(network, &state, path, optimizer)?;
            optimizer = resumed;
            (network, state.step, state.seconds)
        }
    };
    let mut log =
        RunLog::<TeacherLoss>::open(&opts.run, &opts.artifacts, first_step, seconds_before)?;
    let mut sampler = TrainingSampler::new(pairs, config, opts.run.seed);
    while !log.is_finished() {
        let start = Instant::now();
        let step = log.completed_steps();
        let lr = log.learning_rate();
        let example = sampler.draw(step)?;
        let loss = example_loss(&network, &example, config, &schedule, &device)?;
        let loss_value = loss.clone().into_scalar::<f32>() as f64;
        if !loss_value.is_finite() {
            return Err(Error::Model(format!(
                "loss became {loss_value} at step {step}"
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(lr, network, grads);
        let seconds = start.elapsed().as_secs_f64();
        let due = log.record(TeacherLoss {
            step: step + 1,
            loss: loss_value,
            learning_rate: lr,
            timestep: example.timestep,
            conditioned: example.conditioned,
            seconds,
        })?;
        on_step(&TrainProgress {
            step: step + 1,
            total: opts.run.steps,
            loss: loss_value,
            seconds_per_step: seconds,
            learning_rate: lr,
        });
        if due {
            save_training_checkpoint(&network, &optimizer, config, &opts.artifacts.output, &log)?;
            log.checkpointed()?;
        }
    }
    let (initial_loss, final_loss) = log.loss_trend();
    Ok(TrainSummary {
        first_step,
        final_step: opts.run.steps,
        initial_loss,
        final_loss,
        seconds_per_step: log.median_step_seconds(),
        seconds: log.seconds(),
        checkpoint: opts.artifacts.output.clone(),
    })
}

fn save_training_checkpoint(
    network: &DiffusionNetwork,
    optimizer: &ModuleOptimizer,
    config: &ModelConfig,
    output: &Path,
    log: &RunLog<TeacherLoss>,
) -> Result<()> {
    let optimizer_file = save_adam(optimizer, output)?;
    let sidecar = Sidecar {
        format: SIDECAR_FORMAT.to_string(),
        role: ModelRole::Teacher,
        config: config.clone(),
        training: Some(log.training_state(optimizer_file, checkpoint::param_ids(network))),
        teacher_cfg: None,
        guidance_interval: None,
        default_steps: None,
        default_samples: None,
    };
    checkpoint::save(&network.valid(), &sidecar, output)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::Preset;
    use crate::model::synthetic::synthetic_pair;
    use crate::model::training::RunConfig;
    use crate::model::{CompletionModel, SampleOptions, tensor_values};
    use burn::module::Module;

    /// Mean MSE(ε̂, ε) over fixed examples, on a network without autodiff.
    fn evaluation_mse(
        network: &DiffusionNetwork,
        pairs: &[TrainingPair],
        config: &ModelConfig,
    ) -> f64 {
        let device = Device::flex();
        let network = network.valid();
        let schedule = NoiseSchedule::from_config(config);
        let mut sampler = TrainingSampler::new(pairs, config, 1234);
        let mut total = 0.0;
        let count = 12;
        for i in 0..count {
            let mut example = sampler.draw(i).unwrap();
            example.conditioned = true;
            // Timesteps 200..999: below that σ is centimetres and ε is mostly unpredictable.
            example.timestep = 200 + i * 72;
            let condition = network
                .condition_encoder
                .encode(&example.scan, config, &device)
                .unwrap();
            let eps = network
                .denoiser
                .forward(
                    &example.noisy(&schedule),
                    example.timestep,
                    &condition,
                    config,
                )
                .unwrap();
            let eps = tensor_values(eps).unwrap();
            total += eps
                .iter()
                .zip(&example.noise)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                / eps.len() as f64;
        }
        total / count as f64
    }

    #[test]
    fn training_the_tiny_preset_lowers_the_denoising_loss() {
        let config = ModelConfig::preset(Preset::Tiny);
        let pairs: Vec<TrainingPair> = (0..3).map(|s| synthetic_pair(s, 12.0, 0.2, 16)).collect();
        let dir = tempfile::tempdir().unwrap();
        let output = dir.path().join("tiny.safetensors");
        let mut opts = TrainOptions::new(RunConfig::teacher(400), &output);
        opts.run.learning_rate = 5e-3;
        opts.run.warmup_steps = 20;
        opts.run.checkpoint_every = 0;
        opts.artifacts.loss_csv = Some(dir.path().join("loss.csv"));
        opts.artifacts.loss_plot = Some(dir.path().join("loss.png"));
        let before = evaluation_mse(
            &DiffusionNetwork::new(&config, opts.run.seed, &Device::flex()).unwrap(),
            &pairs,
            &config,
        );
        let mut steps = 0;
        let summary = train(&config, &pairs, &opts, &mut |p| steps = p.step).unwrap();
        assert_eq!(steps, 400);
        let model = CompletionModel::load(&output).unwrap();
        let after = evaluation_mse(model.network(), &pairs, &config);
        eprintln!(
            "training loss {:.3} -> {:.3}; held-out MSE {before:.3} -> {after:.3}",
            summary.initial_loss, summary.final_loss
        );
        assert!(
            summary.final_loss < 0.6 * summary.initial_loss,
            "{summary:?}"
        );
        assert!(after < 0.9 * before, "MSE {before} -> {after}");
        assert!(
            after < 0.97,
            "the model must beat predicting zero noise (MSE 1): {after}"
        );
        let csv = std::fs::read_to_string(dir.path().join("loss.csv")).unwrap();
        assert_eq!(csv.lines().count(), 401);
        assert!(
            std::fs::metadata(dir.path().join("loss.png"))
                .unwrap()
                .len()
                > 1000
        );
        // The trained model completes a scan deterministically.
        let mut sample = SampleOptions::new(4);
        sample.cfg_weight = 2.0;
        let a = model.complete(&pairs[0].scan, &sample).unwrap();
        assert_eq!(a.len(), config.scene_points);
        assert_eq!(a, model.complete(&pairs[0].scan, &sample).unwrap());
    }

    #[test]
    fn resuming_reproduces_an_uninterrupted_run() {
        let config = ModelConfig::preset(Preset::Tiny);
        let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
        let dir = tempfile::tempdir().unwrap();
        let straight = dir.path().join("straight.safetensors");
        let copy = dir.path().join("copy.safetensors");
        let mut opts = TrainOptions::new(RunConfig::teacher(6), &straight);
        opts.run.warmup_steps = 0;
        opts.run.checkpoint_every = 3;
        // The step-3 checkpoint exists once step 4 runs: keep a copy of it.
        train(&config, &pairs, &opts, &mut |p| {
            if p.step == 4 {
                std::fs::copy(&straight, &copy).unwrap();
                std::fs::copy(
                    checkpoint::sidecar_path(&straight),
                    checkpoint::sidecar_path(&copy),
                )
                .unwrap();
                std::fs::copy(
                    checkpoint::optimizer_path(&straight),
                    checkpoint::optimizer_path(&copy),
                )
                .unwrap();
            }
        })
        .unwrap();
        let mut resumed = opts.clone();
        resumed.artifacts.output = dir.path().join("resumed.safetensors");
        resumed.artifacts.resume = Some(copy.clone());
        let summary = train(&config, &pairs, &resumed, &mut |_| {}).unwrap();
        assert_eq!((summary.first_step, summary.final_step), (3, 6));
        let a = CompletionModel::load(&straight).unwrap();
        let b = CompletionModel::load(&resumed.artifacts.output).unwrap();
        assert_eq!(b.sidecar().training.as_ref().unwrap().step, 6);
        // Same seed and steps, with the Adam state carried over: identical weights.
        let (wa, wb) = (
            checkpoint::parameter_values(a.network()),
            checkpoint::parameter_values(b.network()),
        );
        assert_eq!(wa.len(), wb.len());
        let initial = checkpoint::parameter_values(
            &DiffusionNetwork::new(&config, 0, &Device::flex()).unwrap(),
        );
        assert_ne!(wa, initial, "training must change the weights");
        assert_eq!(wa, wb);
        // Resuming a finished run is refused.
        let mut again = resumed.clone();
        again.artifacts.resume = Some(resumed.artifacts.output.clone());
        assert!(train(&config, &pairs, &again, &mut |_| {}).is_err());
    }

    #[test]
    fn fine_tuning_starts_from_the_given_weights_with_a_fresh_run() {
        let config = ModelConfig::preset(Preset::Tiny);
        let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("first.safetensors");
        let mut opts = TrainOptions::new(RunConfig::teacher(3), &first);
        opts.run.warmup_steps = 0;
        opts.run.learning_rate = 1e-2;
        train(&config, &pairs, &opts, &mut |_| {}).unwrap();
        let mut tuned = opts.clone();
        tuned.artifacts.output = dir.path().join("tuned.safetensors");
        tuned.run.steps = 1;
        tuned.run.learning_rate = 1e-12;
        let summary = train_from(&config, &pairs, &tuned, Some(&first), &mut |_| {}).unwrap();
        assert_eq!((summary.first_step, summary.final_step), (0, 1));
        let start = checkpoint::parameter_values(CompletionModel::load(&first).unwrap().network());
        let end = CompletionModel::load(&tuned.artifacts.output).unwrap();
        assert_eq!(end.sidecar().training.as_ref().unwrap().step, 1);
        let end = checkpoint::parameter_values(end.network());
        let seeded = checkpoint::parameter_values(
            &DiffusionNetwork::new(&config, 0, &Device::flex()).unwrap(),
        );
        let largest = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(largest(&start, &end) < 1e-6, "moved from the init");
        assert!(
            largest(&seeded, &end) > 1e-3,
            "started from the seed instead"
        );
        // A model of another configuration is refused.
        let mut other = config.clone();
        other.regularization_weight = 1.0;
        let err = train_from(&other, &pairs, &tuned, Some(&first), &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains("different configuration"), "{err}");
    }
}
