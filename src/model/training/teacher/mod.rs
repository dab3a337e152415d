//! The teacher's objective: LiDiff's denoising loss with its augmentations and classifier-free
//! condition dropout, Adam with warm-up and cosine decay, on the shared [`RunLog`] skeleton
//! (checkpoints with `--resume`, the CSV loss log and the loss plot).

use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint::{self, Sidecar};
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

/// What a finished teacher run did.
pub type TrainSummary = super::RunSummary;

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
        let mut fps_rng = ChaCha8Rng::seed_from_u64(crate::model::item_seed(seed, index as u64));
        prepared.scan = Some(farthest_point_sample(
            &cropped,
            config.condition_count(),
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

/// The model at `path` (to resume), refused unless trained with `config`.
fn load_same_config(
    path: &Path,
    config: &ModelConfig,
    device: &Device,
) -> Result<(DiffusionNetwork, Sidecar)> {
    let (network, sidecar) = checkpoint::load(path, device)?;
    refuse_other_config(path, &sidecar.config, config)?;
    Ok((network, sidecar))
}

/// The model at `path` to fine-tune (`--init`): as [`load_same_config`], except that the
/// condition's point count may differ, since it sizes no weight (a teacher fine-tuned to
/// condition on a denser sample of the scan).
fn load_init(path: &Path, config: &ModelConfig, device: &Device) -> Result<DiffusionNetwork> {
    let (network, sidecar) = checkpoint::load(path, device)?;
    let as_trained = ModelConfig {
        condition_points: sidecar.config.condition_points,
        ..config.clone()
    };
    refuse_other_config(path, &sidecar.config, &as_trained)?;
    Ok(network)
}

fn refuse_other_config(path: &Path, trained: &ModelConfig, config: &ModelConfig) -> Result<()> {
    if trained == config {
        return Ok(());
    }
    let count = |c: &ModelConfig| c.condition_points.map_or("none".into(), |n| n.to_string());
    let detail = if trained.condition_points != config.condition_points {
        format!(
            "condition_points {} there, {} here",
            count(trained),
            count(config)
        )
    } else {
        format!("preset {:?}", trained.preset)
    };
    Err(Error::invalid(format!(
        "{}: checkpoint was trained with a different configuration ({detail})",
        path.display()
    )))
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
/// configuration but for `condition_points`, fresh optimiser and schedule, step count from 0)
/// instead of a seeded initialisation.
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
            Some(path) => (load_init(path, config, &device)?, 0, 0.0),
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
    Ok(log.summary())
}

fn save_training_checkpoint(
    network: &DiffusionNetwork,
    optimizer: &ModuleOptimizer,
    config: &ModelConfig,
    output: &Path,
    log: &RunLog<TeacherLoss>,
) -> Result<()> {
    let optimizer_file = save_adam(optimizer, output)?;
    let sidecar = Sidecar::teacher(
        config.clone(),
        Some(log.training_state(optimizer_file, checkpoint::param_ids(network))),
    );
    checkpoint::save(&network.valid(), &sidecar, output)
}

#[cfg(test)]
mod tests;
