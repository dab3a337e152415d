//! Training: the one loop skeleton that every trained network shares, and the three objectives
//! that run on it — [`teacher`] (LiDiff's denoising loss), [`distill`] (ScoreLiDAR) and
//! [`refiner`] (LiDiff's upsampling refinement, Chamfer distance).
//!
//! A run is a [`RunConfig`] (hyperparameters: steps, learning rate, warm-up, seed, checkpoint
//! period) plus [`Artifacts`] (where weights, the resumed checkpoint, the CSV log and the plot
//! go). [`RunLog`] carries everything the three loops would otherwise each write: the resume
//! guard, the per-step generator, the CSV log that a resumed run truncates and appends to, the
//! checkpoint schedule, the wall-clock total over resumed runs, the loss plot and the
//! [`TrainingState`] recorded in the sidecar. An objective only says what one step is and what
//! a checkpoint contains.

pub mod distill;
pub mod keypoints;
pub mod occupancy;
pub mod plot;
pub mod refiner;
pub mod structural;
pub mod teacher;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;

use super::checkpoint::{self, TrainingState};

/// The hyperparameters every training loop has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Total optimiser steps (a resumed run continues up to this count).
    pub steps: usize,
    /// Peak learning rate (after warm-up, where the objective warms up).
    pub learning_rate: f64,
    /// Linear warm-up steps, capped at a tenth of `steps` (0: none).
    #[serde(default)]
    pub warmup_steps: usize,
    pub seed: u64,
    /// Save a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// How the learning rate moves over the run.
    #[serde(default)]
    pub schedule: Schedule,
}

/// Learning-rate schedules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// The same rate at every step (distillation: the paper's plain SGD).
    #[default]
    Constant,
    /// Linear warm-up over `warmup_steps`, then cosine decay to a tenth (teacher, refiner).
    WarmupCosine,
}

impl RunConfig {
    /// A constant-rate run of `steps` steps, seed 0, one checkpoint at the end.
    pub fn new(steps: usize, learning_rate: f64) -> Self {
        Self {
            steps,
            learning_rate,
            warmup_steps: 0,
            seed: 0,
            checkpoint_every: 0,
            schedule: Schedule::Constant,
        }
    }

    /// The teacher's defaults: LiDiff's Adam peak 1e-4, 100 warm-up steps and cosine decay, a
    /// checkpoint every 250 steps.
    pub fn teacher(steps: usize) -> Self {
        Self {
            checkpoint_every: 250,
            ..Self::new(steps, 1e-4).warmup_cosine(100)
        }
    }

    /// Distillation's: the paper's SGD at a constant 3e-5, a checkpoint every 50 iterations.
    pub fn distill(steps: usize) -> Self {
        Self {
            checkpoint_every: 50,
            ..Self::new(steps, 3e-5)
        }
    }

    /// The refiner's: Adam peak 1e-3, 50 warm-up steps and cosine decay, a checkpoint every 100
    /// steps.
    pub fn refiner(steps: usize) -> Self {
        Self {
            checkpoint_every: 100,
            ..Self::new(steps, 1e-3).warmup_cosine(50)
        }
    }

    /// The occupancy network's: Adam peak 2e-3, 200 warm-up steps and cosine decay, a
    /// checkpoint every 1000 steps (a step is a minibatch of cells, a few milliseconds).
    pub fn occupancy(steps: usize) -> Self {
        Self {
            checkpoint_every: 1000,
            ..Self::new(steps, 2e-3).warmup_cosine(200)
        }
    }

    /// With linear warm-up over `warmup_steps`, then cosine decay to a tenth.
    pub fn warmup_cosine(mut self, warmup_steps: usize) -> Self {
        self.warmup_steps = warmup_steps;
        self.schedule = Schedule::WarmupCosine;
        self
    }

    pub fn validate(&self) -> Result<()> {
        if self.steps == 0 {
            return Err(Error::invalid("training needs at least one step"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(Error::invalid(format!(
                "learning rate must be positive, got {}",
                self.learning_rate
            )));
        }
        Ok(())
    }

    /// Learning rate at `step` (0-based) under the schedule.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        match self.schedule {
            Schedule::Constant => self.learning_rate,
            Schedule::WarmupCosine => {
                learning_rate_at(step, self.steps, self.learning_rate, self.warmup_steps)
            }
        }
    }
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

/// The files of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Artifacts {
    /// Weights file; the sidecar and any other state go next to it.
    pub output: PathBuf,
    /// A checkpoint of an earlier run to continue.
    pub resume: Option<PathBuf>,
    pub loss_csv: Option<PathBuf>,
    pub loss_plot: Option<PathBuf>,
}

impl Artifacts {
    /// Only the weights file: no log, no plot, no resume.
    pub fn new(output: impl Into<PathBuf>) -> Self {
        Self {
            output: output.into(),
            resume: None,
            loss_csv: None,
            loss_plot: None,
        }
    }

    /// `X.<kind>.csv` and `X.<kind>.png` beside the weights `X.safetensors`, where not given.
    pub fn with_default_logs(mut self, kind: &str) -> Self {
        let beside = |ext: &str| self.output.with_extension(format!("{kind}.{ext}"));
        self.loss_csv.get_or_insert_with(|| beside("csv"));
        let plot = beside("png");
        self.loss_plot.get_or_insert(plot);
        self
    }
}

/// A run's hyperparameters and files, as the teacher and refiner loops take them.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run: RunConfig,
    pub artifacts: Artifacts,
}

impl RunOptions {
    /// `run` writing only the weights `output` (no log, no plot, no resume).
    pub fn new(run: RunConfig, output: impl Into<PathBuf>) -> Self {
        Self {
            run,
            artifacts: Artifacts::new(output),
        }
    }
}

/// The device training runs on: Flex with autodiff.
pub fn training_device() -> Device {
    Device::flex().autodiff()
}

/// The generator of step `step`: seeded from the run seed and the step, so step `s` draws the
/// same values whatever ran before it and a resumed run repeats an uninterrupted one.
pub fn step_rng(seed: u64, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(step as u64 + 1);
    rng
}

/// `count` draws of N(0, 1).
pub fn standard_normal(count: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..count).map(|_| StandardNormal.sample(rng)).collect()
}

/// `x0 + σ ε` for points `x0` and flat noise `ε`.
pub fn add_noise(x0: &[Point], noise: &[f32], sigma: f32) -> Vec<Point> {
    x0.iter()
        .zip(noise.chunks_exact(3))
        .map(|(p, e)| {
            [
                p[0] + sigma * e[0],
                p[1] + sigma * e[1],
                p[2] + sigma * e[2],
            ]
        })
        .collect()
}

/// Continues Adam from the checkpoint `weights` whose training state is `state`: the module's
/// parameters get their saved ids back (Adam keys its moments by id) and the moments are read
/// from `X.optim.bpk`.
pub fn resume_adam<M: Module>(
    module: M,
    state: &TrainingState,
    weights: &Path,
    optimizer: ModuleOptimizer,
) -> Result<(M, ModuleOptimizer)> {
    let module = checkpoint::assign_param_ids(module, &state.param_ids)?;
    if state.optimizer.is_none() {
        return Ok((module, optimizer));
    }
    let path = checkpoint::optimizer_path(weights);
    let optimizer = optimizer
        .load(&path)
        .map_err(|e| Error::format(&path, format!("optimiser state: {e}")))?;
    Ok((module, optimizer))
}

/// Saves Adam's moments as `X.optim.bpk` beside the weights `X.safetensors`; returns the file
/// name the sidecar records.
pub fn save_adam(optimizer: &ModuleOptimizer, weights: &Path) -> Result<Option<String>> {
    let path = checkpoint::optimizer_path(weights);
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    optimizer
        .save(&path)
        .map_err(|e| Error::Model(format!("{}: saving optimiser state: {e}", path.display())))?;
    Ok(path.file_name().map(|n| n.to_string_lossy().into_owned()))
}

/// One row of a run's loss log: what a step reports, as CSV and as plotted series.
pub trait LossRow: Clone {
    /// The CSV header line.
    const HEADER: &'static str;
    /// Title of the loss plot.
    const TITLE: &'static str;
    /// Steps completed when this row was written (1 after the first step).
    fn step(&self) -> usize;
    /// The loss the sidecar's `recent_loss` averages.
    fn headline(&self) -> f64;
    fn to_csv(&self) -> String;
    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self>;
    /// Wall-clock seconds of the step.
    fn seconds(&self) -> f64;
    /// Named values to plot (each drawn per step and as its moving average).
    fn series(&self) -> Vec<(&'static str, Option<f64>)>;
}

/// The rows of a loss log's text (after its header line).
pub fn read_rows<R: LossRow>(text: &str, path: &Path) -> Result<Vec<R>> {
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, line)| R::from_csv(line, path, i + 1))
        .collect()
}

/// Reads the `index`-th comma-separated field of a CSV row as `T`.
pub fn csv_field<T: std::str::FromStr>(
    fields: &[&str],
    index: usize,
    name: &str,
    path: &Path,
    line_number: usize,
) -> Result<T> {
    fields
        .get(index)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| Error::parse(path, line_number, format!("bad {name}")))
}

/// What a finished training run did (the teacher's, the refiner's or the occupancy network's).
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Step the run started from (0 unless resumed).
    pub first_step: usize,
    /// Steps completed in total.
    pub final_step: usize,
    /// Mean headline loss ([`LossRow::headline`]; the refiner's is its Chamfer distance) of
    /// the first and last tenth (at least one step) of this run's steps.
    pub initial_loss: f64,
    pub final_loss: f64,
    /// Median seconds per step of this run.
    pub seconds_per_step: f64,
    pub seconds: f64,
}

/// The skeleton of a training run: resume guard, step counting, CSV log, checkpoint schedule,
/// wall-clock total, loss plot and the sidecar's training state.
pub struct RunLog<R: LossRow> {
    config: RunConfig,
    artifacts: Artifacts,
    first_step: usize,
    step: usize,
    seconds_before: f64,
    run_start: Instant,
    file: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    history: Vec<R>,
}

impl<R: LossRow> RunLog<R> {
    /// Starts the log of a run that resumes after `first_step` steps (0: a fresh run) which took
    /// `seconds_before`. Refuses a finished run. A resumed run keeps the rows of the existing log
    /// up to its first step and appends.
    pub fn open(
        config: &RunConfig,
        artifacts: &Artifacts,
        first_step: usize,
        seconds_before: f64,
    ) -> Result<Self> {
        config.validate()?;
        if first_step >= config.steps {
            return Err(Error::invalid(format!(
                "checkpoint is already at step {first_step} of the {} requested",
                config.steps
            )));
        }
        let mut history = Vec::new();
        let file = match &artifacts.loss_csv {
            None => None,
            Some(path) => {
                if first_step > 0
                    && let Ok(text) = crate::input::read_text(path, "loss log")
                {
                    history = read_rows::<R>(&text, path)?;
                    history.retain(|row| row.step() <= first_step);
                }
                let mut bytes = format!("{}\n", R::HEADER);
                for row in &history {
                    bytes.push_str(&row.to_csv());
                    bytes.push('\n');
                }
                // The kept rows go through an atomic write, so an interrupted start never
                // loses the log of the run it resumes; new rows are appended after it.
                crate::atomic::write_file(path, bytes.as_bytes())?;
                let file = std::fs::OpenOptions::new()
                    .append(true)
                    .open(path)
                    .map_err(|e| Error::io(path, e))?;
                Some((path.clone(), std::io::BufWriter::new(file)))
            }
        };
        Ok(Self {
            config: config.clone(),
            artifacts: artifacts.clone(),
            first_step,
            step: first_step,
            seconds_before,
            run_start: Instant::now(),
            file,
            history,
        })
    }

    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    pub fn artifacts(&self) -> &Artifacts {
        &self.artifacts
    }

    /// Steps completed, counting those of a resumed run.
    pub fn completed_steps(&self) -> usize {
        self.step
    }

    /// The step this run started from (0 unless resumed).
    pub fn first_step(&self) -> usize {
        self.first_step
    }

    pub fn is_finished(&self) -> bool {
        self.step >= self.config.steps
    }

    /// The generator of the next step.
    pub fn rng(&self) -> ChaCha8Rng {
        step_rng(self.config.seed, self.step)
    }

    /// Learning rate of the next step.
    pub fn learning_rate(&self) -> f64 {
        self.config.learning_rate_at(self.step)
    }

    /// Every row so far, with those kept from the resumed run's log.
    pub fn history(&self) -> &[R] {
        &self.history
    }

    /// Rows of this run only.
    pub fn this_run(&self) -> &[R] {
        let kept = self
            .history
            .iter()
            .take_while(|r| r.step() <= self.first_step)
            .count();
        &self.history[kept..]
    }

    /// Mean headline loss of the first and of the last tenth (at least one step) of this run.
    fn loss_trend(&self) -> (f64, f64) {
        let run = self.this_run();
        let tenth = (run.len() / 10).max(1).min(run.len());
        let mean =
            |rows: &[R]| rows.iter().map(R::headline).sum::<f64>() / rows.len().max(1) as f64;
        (mean(&run[..tenth]), mean(&run[run.len() - tenth..]))
    }

    /// The run's summary, once it has finished.
    pub fn summary(&self) -> RunSummary {
        let (initial_loss, final_loss) = self.loss_trend();
        RunSummary {
            first_step: self.first_step,
            final_step: self.step,
            initial_loss,
            final_loss,
            seconds_per_step: self.median_step_seconds(),
            seconds: self.seconds(),
        }
    }

    /// Median seconds per step of this run.
    fn median_step_seconds(&self) -> f64 {
        let seconds: Vec<f64> = self.this_run().iter().map(R::seconds).collect();
        crate::bench::median(&seconds)
    }

    /// Wall-clock seconds of every run so far.
    pub fn seconds(&self) -> f64 {
        self.seconds_before + self.run_start.elapsed().as_secs_f64()
    }

    /// Records a finished step; true when a checkpoint is due (every `checkpoint_every` steps
    /// and after the last).
    pub fn record(&mut self, row: R) -> Result<bool> {
        if self.is_finished() {
            return Err(Error::invalid(format!(
                "training already finished its {} steps",
                self.config.steps
            )));
        }
        // Flushed row by row, so `tail -f` on the log follows a long run.
        if let Some((path, writer)) = &mut self.file {
            writeln!(writer, "{}", row.to_csv()).map_err(|e| Error::io(path.as_path(), e))?;
            writer.flush().map_err(|e| Error::io(path.as_path(), e))?;
        }
        self.history.push(row);
        self.step += 1;
        let every = self.config.checkpoint_every;
        Ok((every > 0 && self.step.is_multiple_of(every)) || self.is_finished())
    }

    /// After a checkpoint: the log reaches the disk and the plot is redrawn.
    pub fn checkpointed(&mut self) -> Result<()> {
        if let Some((path, writer)) = &mut self.file {
            writer.flush().map_err(|e| Error::io(path.as_path(), e))?;
        }
        if let Some(plot) = &self.artifacts.loss_plot {
            plot::plot_losses(&self.history, plot)?;
        }
        Ok(())
    }

    /// The sidecar's record of this run at the current step.
    pub fn training_state(&self, optimizer: Option<String>, param_ids: Vec<u64>) -> TrainingState {
        let recent = &self.history[self.history.len().saturating_sub(50)..];
        TrainingState {
            step: self.step,
            total_steps: self.config.steps,
            seed: self.config.seed,
            learning_rate: self.config.learning_rate,
            warmup_steps: self.config.warmup_steps,
            recent_loss: recent.iter().map(R::headline).sum::<f64>() / recent.len().max(1) as f64,
            seconds: self.seconds(),
            optimizer,
            param_ids,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn default_logs_go_beside_the_weights_and_keep_given_paths() {
        let a = Artifacts::new("out/student.safetensors").with_default_logs("distill");
        assert_eq!(
            a.loss_csv.as_deref(),
            Some(Path::new("out/student.distill.csv"))
        );
        assert_eq!(
            a.loss_plot.as_deref(),
            Some(Path::new("out/student.distill.png"))
        );
        let mut given = Artifacts::new("r.safetensors");
        given.loss_csv = Some("log.csv".into());
        let given = given.with_default_logs("refiner");
        assert_eq!(given.loss_csv.as_deref(), Some(Path::new("log.csv")));
    }
}
