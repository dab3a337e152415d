//! The training loop: LiDiff's denoising objective with its augmentations and classifier-free
//! condition dropout, Adam with warm-up and cosine decay, checkpoints with `--resume`, a CSV
//! loss log and a loss plot.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{Error, Result};
use crate::geometry::Point;

use super::checkpoint::{self, ModelRole, SIDECAR_FORMAT, Sidecar, TrainingState};
use super::config::ModelConfig;
use super::diffusion::{NoiseSchedule, denoising_loss};
use super::preprocess::{
    Augmentation, crop_ground_truth, crop_scan, farthest_point_sample, resample_to_count,
};
use super::unet::{Condition, DiffusionNetwork};

/// One training example: a raw scan and its LiDiff ground truth, both in the sensor frame.
#[derive(Debug, Clone, Default)]
pub struct TrainingPair {
    pub scan: Vec<Point>,
    pub ground_truth: Vec<Point>,
}

/// Settings of one training run.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Total optimiser steps (a resumed run continues up to this count).
    pub steps: usize,
    /// Peak learning rate after warm-up.
    pub learning_rate: f64,
    /// Linear warm-up steps (capped at a tenth of `steps`).
    pub warmup_steps: usize,
    pub seed: u64,
    /// Save a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Weights file; the sidecar and optimiser state go next to it.
    pub output: PathBuf,
    /// A checkpoint to continue from.
    pub resume: Option<PathBuf>,
    pub loss_csv: Option<PathBuf>,
    pub loss_plot: Option<PathBuf>,
}

impl TrainOptions {
    /// Defaults for `output`: 1e-4 peak learning rate (LiDiff's), 100 warm-up steps, seed 0.
    pub fn new(steps: usize, output: impl Into<PathBuf>) -> Self {
        Self {
            steps,
            learning_rate: 1e-4,
            warmup_steps: 100,
            seed: 0,
            checkpoint_every: 500,
            output: output.into(),
            resume: None,
            loss_csv: None,
            loss_plot: None,
        }
    }
}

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

/// Learning rate at `step` (0-based): linear warm-up, then cosine decay to a tenth.
pub fn learning_rate_at(step: usize, total: usize, peak: f64, warmup: usize) -> f64 {
    let warmup = warmup.min(total / 10);
    if step < warmup {
        return peak * (step + 1) as f64 / warmup as f64;
    }
    let span = (total - warmup).max(1) as f64;
    let progress = ((step - warmup) as f64 / span).clamp(0.0, 1.0);
    let floor = 0.1;
    peak * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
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
        let sigma = schedule.sigma(self.timestep) as f32;
        self.x0
            .iter()
            .zip(self.noise.chunks_exact(3))
            .map(|(p, e)| {
                [
                    p[0] + sigma * e[0],
                    p[1] + sigma * e[1],
                    p[2] + sigma * e[2],
                ]
            })
            .collect()
    }
}

/// Random generator of step `step`: seeded from the run seed and the step, so a resumed run
/// draws exactly what an uninterrupted one would.
fn step_rng(seed: u64, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(step as u64 + 1);
    rng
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
    let noise: Vec<f32> = (0..x0.len() * 3)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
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

/// The device training runs on: Flex with autodiff.
pub fn training_device() -> Device {
    Device::flex().autodiff()
}

/// Trains a teacher on `pairs`. `on_step` sees every step (for a progress bar).
pub fn train(
    config: &ModelConfig,
    pairs: &[TrainingPair],
    opts: &TrainOptions,
    on_step: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainSummary> {
    config.validate()?;
    if pairs.is_empty() {
        return Err(Error::invalid(
            "training needs at least one scan / ground-truth pair",
        ));
    }
    if opts.steps == 0 {
        return Err(Error::invalid("training needs at least one step"));
    }
    if !(opts.learning_rate.is_finite() && opts.learning_rate > 0.0) {
        return Err(Error::invalid(format!(
            "learning rate must be positive, got {}",
            opts.learning_rate
        )));
    }
    let device = training_device();
    let schedule = NoiseSchedule::from_config(config);
    let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
    let (mut network, first_step, mut seconds_before) = match &opts.resume {
        None => (DiffusionNetwork::new(config, opts.seed, &device)?, 0, 0.0),
        Some(path) => {
            let (network, sidecar) = checkpoint::load(path, &device)?;
            if &sidecar.config != config {
                return Err(Error::invalid(format!(
                    "{}: checkpoint was trained with a different configuration (preset {:?})",
                    path.display(),
                    sidecar.config.preset
                )));
            }
            let state = sidecar
                .training
                .ok_or_else(|| Error::format(path, "checkpoint has no training state to resume"))?;
            let network = checkpoint::assign_param_ids(network, &state.param_ids)?;
            if state.optimizer.is_some() {
                let optim_path = checkpoint::optimizer_path(path);
                optimizer = optimizer
                    .load(&optim_path)
                    .map_err(|e| Error::format(&optim_path, format!("optimiser state: {e}")))?;
            }
            (network, state.step, state.seconds)
        }
    };
    if first_step >= opts.steps {
        return Err(Error::invalid(format!(
            "checkpoint is already at step {first_step} of the {} requested",
            opts.steps
        )));
    }

    let mut sampler = TrainingSampler::new(pairs, config, opts.seed);
    let mut log = LossLog::open(opts.loss_csv.as_deref(), first_step)?;
    let mut losses = Vec::with_capacity(opts.steps - first_step);
    let mut step_seconds = Vec::with_capacity(opts.steps - first_step);
    let run_start = Instant::now();
    let mut last_saved = first_step;
    for step in first_step..opts.steps {
        let start = Instant::now();
        let lr = learning_rate_at(step, opts.steps, opts.learning_rate, opts.warmup_steps);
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
        losses.push(loss_value);
        step_seconds.push(seconds);
        log.push(
            step + 1,
            loss_value,
            lr,
            example.timestep,
            example.conditioned,
            seconds,
        )?;
        on_step(&TrainProgress {
            step: step + 1,
            total: opts.steps,
            loss: loss_value,
            seconds_per_step: seconds,
            learning_rate: lr,
        });
        let done = step + 1;
        if (opts.checkpoint_every > 0 && done % opts.checkpoint_every == 0) || done == opts.steps {
            let elapsed = seconds_before + run_start.elapsed().as_secs_f64();
            save_training_checkpoint(&network, &optimizer, config, opts, done, &losses, elapsed)?;
            log.flush()?;
            if let Some(plot) = &opts.loss_plot {
                plot_losses(&log.history, plot)?;
            }
            last_saved = done;
        }
    }
    debug_assert_eq!(last_saved, opts.steps);
    seconds_before += run_start.elapsed().as_secs_f64();
    let tenth = (losses.len() / 10).max(1);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Ok(TrainSummary {
        first_step,
        final_step: opts.steps,
        initial_loss: mean(&losses[..tenth]),
        final_loss: mean(&losses[losses.len() - tenth..]),
        seconds_per_step: crate::bench::median(&step_seconds),
        seconds: seconds_before,
        checkpoint: opts.output.clone(),
    })
}

fn save_training_checkpoint(
    network: &DiffusionNetwork,
    optimizer: &ModuleOptimizer,
    config: &ModelConfig,
    opts: &TrainOptions,
    step: usize,
    losses: &[f64],
    seconds: f64,
) -> Result<()> {
    let optim_path = checkpoint::optimizer_path(&opts.output);
    if let Some(parent) = optim_path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    optimizer.save(&optim_path).map_err(|e| {
        Error::Model(format!(
            "{}: saving optimiser state: {e}",
            optim_path.display()
        ))
    })?;
    let window = &losses[losses.len().saturating_sub(50)..];
    let sidecar = Sidecar {
        format: SIDECAR_FORMAT.to_string(),
        role: ModelRole::Teacher,
        config: config.clone(),
        training: Some(TrainingState {
            step,
            total_steps: opts.steps,
            seed: opts.seed,
            learning_rate: opts.learning_rate,
            warmup_steps: opts.warmup_steps,
            recent_loss: window.iter().sum::<f64>() / window.len().max(1) as f64,
            seconds,
            optimizer: optim_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned()),
            param_ids: checkpoint::param_ids(network),
        }),
    };
    checkpoint::save(&network.valid(), &sidecar, &opts.output)
}

/// The CSV loss log (`step,loss,learning_rate,timestep,conditioned,seconds`); a resumed run
/// keeps the rows up to its starting step and appends.
struct LossLog {
    file: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    history: Vec<(usize, f64)>,
}

const CSV_HEADER: &str = "step,loss,learning_rate,timestep,conditioned,seconds";

impl LossLog {
    fn open(path: Option<&Path>, first_step: usize) -> Result<Self> {
        let Some(path) = path else {
            return Ok(Self {
                file: None,
                history: Vec::new(),
            });
        };
        let mut kept = Vec::new();
        let mut history = Vec::new();
        if first_step > 0
            && let Ok(text) = std::fs::read_to_string(path)
        {
            for (i, line) in text.lines().enumerate().skip(1) {
                let mut fields = line.split(',');
                let step: usize = fields
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| Error::parse(path, i + 1, "bad step"))?;
                let loss: f64 = fields
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| Error::parse(path, i + 1, "bad loss"))?;
                if step <= first_step {
                    kept.push(line.to_string());
                    history.push((step, loss));
                }
            }
        }
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mut writer = std::io::BufWriter::new(file);
        writeln!(writer, "{CSV_HEADER}").map_err(|e| Error::io(path, e))?;
        for line in kept {
            writeln!(writer, "{line}").map_err(|e| Error::io(path, e))?;
        }
        Ok(Self {
            file: Some((path.to_path_buf(), writer)),
            history,
        })
    }

    fn push(
        &mut self,
        step: usize,
        loss: f64,
        lr: f64,
        timestep: usize,
        conditioned: bool,
        seconds: f64,
    ) -> Result<()> {
        if let Some((path, writer)) = &mut self.file {
            writeln!(
                writer,
                "{step},{loss},{lr:e},{timestep},{},{seconds:.4}",
                conditioned as u8
            )
            .map_err(|e| Error::io(path.as_path(), e))?;
            self.history.push((step, loss));
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        if let Some((path, writer)) = &mut self.file {
            writer.flush().map_err(|e| Error::io(path.as_path(), e))?;
        }
        Ok(())
    }
}

/// Draws the loss per step and its moving average (window 50) as a PNG.
pub fn plot_losses(history: &[(usize, f64)], path: &Path) -> Result<()> {
    use plotters::prelude::*;
    if history.is_empty() {
        return Ok(());
    }
    let window = 50usize;
    let smooth: Vec<(usize, f64)> = history
        .iter()
        .enumerate()
        .map(|(i, &(step, _))| {
            let lo = i.saturating_sub(window - 1);
            let slice = &history[lo..=i];
            (
                step,
                slice.iter().map(|v| v.1).sum::<f64>() / slice.len() as f64,
            )
        })
        .collect();
    let max_step = history.last().map(|v| v.0).unwrap_or(1).max(1);
    let min_loss = history
        .iter()
        .map(|v| v.1)
        .fold(f64::INFINITY, f64::min)
        .max(1e-6);
    let max_loss = history
        .iter()
        .map(|v| v.1)
        .fold(0.0, f64::max)
        .max(min_loss * 1.01);
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let draw = |with_text: bool| -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut builder = ChartBuilder::on(&root);
        builder.margin(20);
        if with_text {
            builder
                .caption("denoising loss", ("sans-serif", 22))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart =
            builder.build_cartesian_2d(0usize..max_step, (min_loss..max_loss).log_scale())?;
        if with_text {
            chart
                .configure_mesh()
                .x_desc("step")
                .y_desc("loss")
                .draw()?;
        } else {
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_y_mesh()
                .x_labels(0)
                .y_labels(0)
                .draw()?;
        }
        chart.draw_series(LineSeries::new(
            history.iter().copied(),
            RGBColor(170, 190, 230),
        ))?;
        chart.draw_series(LineSeries::new(
            smooth.iter().copied(),
            BLUE.stroke_width(2),
        ))?;
        root.present()?;
        Ok(())
    };
    // Text needs a system font; without one, still draw the curves.
    draw(true)
        .or_else(|_| draw(false))
        .map_err(|e| Error::Model(format!("{}: drawing the loss plot: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::synthetic_pair;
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
    fn learning_rate_warms_up_then_decays_to_a_tenth() {
        assert!((learning_rate_at(0, 1000, 1e-3, 100) - 1e-5).abs() < 1e-12);
        assert!((learning_rate_at(99, 1000, 1e-3, 100) - 1e-3).abs() < 1e-12);
        assert!((learning_rate_at(100, 1000, 1e-3, 100) - 1e-3).abs() < 1e-12);
        assert!((learning_rate_at(1000, 1000, 1e-3, 100) - 1e-4).abs() < 1e-9);
        let mid = learning_rate_at(550, 1000, 1e-3, 100);
        assert!((mid - 0.55e-3).abs() < 1e-9, "{mid}");
    }

    #[test]
    fn training_the_tiny_preset_lowers_the_denoising_loss() {
        let config = ModelConfig::preset("tiny").unwrap();
        let pairs: Vec<TrainingPair> = (0..3).map(|s| synthetic_pair(s, 12.0, 0.2, 16)).collect();
        let dir = tempfile::tempdir().unwrap();
        let output = dir.path().join("tiny.safetensors");
        let mut opts = TrainOptions::new(400, &output);
        opts.learning_rate = 5e-3;
        opts.warmup_steps = 20;
        opts.checkpoint_every = 0;
        opts.loss_csv = Some(dir.path().join("loss.csv"));
        opts.loss_plot = Some(dir.path().join("loss.png"));
        let before = evaluation_mse(
            &DiffusionNetwork::new(&config, opts.seed, &Device::flex()).unwrap(),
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
        let config = ModelConfig::preset("tiny").unwrap();
        let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
        let dir = tempfile::tempdir().unwrap();
        let straight = dir.path().join("straight.safetensors");
        let copy = dir.path().join("copy.safetensors");
        let mut opts = TrainOptions::new(6, &straight);
        opts.warmup_steps = 0;
        opts.checkpoint_every = 3;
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
        resumed.output = dir.path().join("resumed.safetensors");
        resumed.resume = Some(copy.clone());
        let summary = train(&config, &pairs, &resumed, &mut |_| {}).unwrap();
        assert_eq!((summary.first_step, summary.final_step), (3, 6));
        let a = CompletionModel::load(&straight).unwrap();
        let b = CompletionModel::load(&resumed.output).unwrap();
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
        again.resume = Some(resumed.output.clone());
        assert!(train(&config, &pairs, &again, &mut |_| {}).is_err());
    }
}
