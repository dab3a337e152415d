//! ScoreLiDAR distillation (paper §4): a one-step student `G` learns from a frozen teacher
//! `ε_θ` through variational score distillation, helped by an auxiliary diffusion model `ε_φ`
//! that tracks the student's own output distribution, plus the structural loss of
//! [`structural`](super::structural).
//!
//! One iteration, for one scan and its ground truth (batch 1):
//!
//! 1. The student denoises `x_T = x_init + y`, `y ~ N(0, I)`, in one step from `T − 1 = 999`
//!    to `x̂0 = x_T − σ_T ε̂_G`, exactly the one-step case of [`CompletionModel::complete`]
//!    (no guidance).
//! 2. The auxiliary model takes one SGD step on the denoising loss of the *detached* `x̂0` at a
//!    uniform timestep.
//! 3. The student takes one SGD step on `L_KL + λ_scene L_scene + λ_point L_point` (and
//!    `λ_coverage L_coverage` with `--coverage-weight`). The KL
//!    term's gradient on `x̂0` is `g = ε_θ(x̂_t) − ε_φ(x̂_t)` at a uniform timestep (normalised
//!    by the number of points, like the scene-wise mean). It enters through the surrogate
//!    [`gradient_surrogate`] `0.5·||x̂0 − sg(x̂0 − g)||²`, whose gradient is `g`; the research
//!    code's `((ε_θ − ε_φ)·(x_t − x0)).mean()` has an identically zero gradient (`x_t − x0`
//!    does not depend on `x0`), so its student learned from the structural terms alone.
//!
//! The teacher and the condition encoder are frozen: the condition is encoded once per
//! iteration by the teacher, without autodiff, and every network reads that same condition.
//! The teacher runs on the plain Flex device, so it never builds an autodiff graph.
//! SGD without momentum (the paper's "default parameters") keeps no optimiser state, so a
//! checkpoint is the student, the auxiliary model and the step; every random draw of step `s`
//! comes from a generator seeded by (seed, s), so a resumed run repeats an uninterrupted one.
//!
//! Files written for `-o student.safetensors`: `student.safetensors` + `student.json` (the
//! student, role `student`, loadable by [`CompletionModel::load`]),
//! `student.auxiliary.safetensors` (the auxiliary model's weights, for `--resume`) and
//! `student.distill.json` (the distillation state).

mod config;
mod guidance;
#[cfg(test)]
mod tests;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer, SgdConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint::{
    self, ModelRole, SIDECAR_FORMAT, Sidecar, network_from_bytes, weights_to_bytes,
    write_atomically,
};
use crate::model::config::ModelConfig;
use crate::model::diffusion::{NoiseSchedule, denoising_loss};
use crate::model::network::{Condition, Denoiser, DiffusionNetwork, SparseHierarchy};
use crate::model::preprocess::{
    Augmentation, condition_sample, crop_ground_truth, crop_scan, repeat_to_count,
};
use crate::model::{CompletionModel, SampleOptions, tensor_values};
use crate::spatial::KdTree;

use crate::model::training::structural::{
    COVERAGE_HUBER, KeypointSelection, coverage_loss, point_wise_loss, scene_wise_loss,
    select_keypoints_in,
};
use crate::model::training::{RunLog, add_noise, standard_normal, training_device};

pub use config::{
    DISTILL_FORMAT, DistillConfig, DistillLosses, DistillState, auxiliary_path,
    default_max_keypoints, read_state, state_path,
};

/// `0.5·||x − sg(x − g)||²`: a loss whose gradient with respect to `x` is exactly `g`, to
/// inject a gradient computed outside the graph (value `0.5·||g||²`, meaningless in itself).
pub fn gradient_surrogate(x: Tensor<2>, gradient: Tensor<2>) -> Tensor<1> {
    let target = (x.clone() - gradient).detach();
    (x - target).square().sum() * 0.5
}

/// A student (to start from or to resume) must have the teacher's configuration.
fn same_configuration(path: &Path, student: &ModelConfig, teacher: &ModelConfig) -> Result<()> {
    if student == teacher {
        return Ok(());
    }
    Err(Error::format(
        path,
        format!(
            "student has a different configuration from the teacher (preset {:?} vs {:?})",
            student.preset, teacher.preset
        ),
    ))
}

fn points_from_values(values: &[f32]) -> Vec<Point> {
    values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// The student's one-step sample `x̂0 = x_init + y − σ_T ε̂` from `x_T = x_init + y` at the
/// last timestep, `[points, 3]` on the denoiser's device (differentiable there). Training adds
/// unscaled noise (`x_t = x0 + σ_t ε`), so this is the data prediction of the variance-exploding
/// process that [`super::sampler::dpm_solver_pp`] integrates, and equals its one-step result.
pub fn one_step_sample(
    denoiser: &Denoiser,
    x_init: &[Point],
    y: &[f32],
    condition: &Condition,
    config: &ModelConfig,
    schedule: &NoiseSchedule,
) -> Result<Tensor<2>> {
    let timestep = schedule.steps() - 1;
    let sigma = schedule.sigma(timestep) as f32;
    let x_t = add_noise(x_init, y, 1.0);
    let eps = denoiser.forward(&x_t, timestep, condition, config)?;
    let x_t = Tensor::<2>::from_data(
        TensorData::new(
            x_t.into_iter().flatten().collect::<Vec<f32>>(),
            [x_init.len(), 3],
        ),
        &eps.device(),
    );
    Ok(x_t - eps * sigma)
}

/// One prepared example: the augmented anchor and ground truth and the frozen condition, plain
/// and as an autodiff constant.
struct Example {
    /// The points the scene starts from (the condition's are encoded in `condition`).
    anchor: Vec<Point>,
    ground_truth: Vec<Point>,
    condition: Condition,
    training_condition: Condition,
}

/// The KL term's value, its gradient on `x̂0` (flattened `[points, 3]`) and its timestep.
struct KlGradient {
    value: f64,
    gradient: Vec<f32>,
    timestep: usize,
}

/// The structural terms of one iteration: their values, the key points used, and their
/// weighted sum as it enters the student's loss.
struct Structural {
    scene_wise: f64,
    point_wise: Option<f64>,
    coverage: Option<f64>,
    keypoints: usize,
    weighted: f64,
}

/// A distillation run: the frozen teacher (inference only), the student and the auxiliary
/// model (autodiff), their SGD optimisers and the iteration count.
pub struct Distiller {
    config: DistillConfig,
    model: ModelConfig,
    schedule: NoiseSchedule,
    selection: KeypointSelection,
    teacher_path: PathBuf,
    plain: Device,
    teacher: DiffusionNetwork,
    student: DiffusionNetwork,
    auxiliary: DiffusionNetwork,
    student_optimizer: ModuleOptimizer,
    auxiliary_optimizer: ModuleOptimizer,
    log: RunLog<DistillLosses>,
}

impl fmt::Debug for Distiller {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Distiller")
            .field("teacher", &self.teacher_path)
            .field("preset", &self.model.preset)
            .field("step", &self.log.completed_steps())
            .field("steps", &self.config.run.steps)
            .finish_non_exhaustive()
    }
}

impl Distiller {
    /// Loads the teacher and starts the student and the auxiliary model as copies of it, or,
    /// with `config.resume`, continues the run saved there (with this `config`'s settings).
    pub fn new(teacher: &Path, config: DistillConfig) -> Result<Self> {
        config.validate()?;
        let plain = Device::flex();
        let training = training_device();
        let (teacher_network, teacher_sidecar) = checkpoint::load(teacher, &plain)?;
        if teacher_sidecar.role != ModelRole::Teacher && !config.guided_regression {
            return Err(Error::invalid(format!(
                "{}: is a {:?} checkpoint; distillation needs a teacher",
                teacher.display(),
                teacher_sidecar.role
            )));
        }
        let model = teacher_sidecar.config.clone();
        let (student, auxiliary, first_step, seconds_before) = match &config.artifacts.resume {
            None => {
                let start = config.student_init.as_deref().unwrap_or(teacher);
                let (student, sidecar) = checkpoint::load(start, &training)?;
                same_configuration(start, &sidecar.config, &model)?;
                let (auxiliary, _) = checkpoint::load(teacher, &training)?;
                (student, auxiliary, 0, 0.0)
            }
            Some(path) => {
                let (student, sidecar) = checkpoint::load(path, &training)?;
                if sidecar.role != ModelRole::Student {
                    return Err(Error::format(
                        path,
                        "not a student checkpoint: cannot resume distillation from it",
                    ));
                }
                same_configuration(path, &sidecar.config, &model)?;
                let state = read_state(path)?;
                let auxiliary_file = path.with_file_name(&state.auxiliary);
                let bytes = crate::input::read(
                    &auxiliary_file,
                    crate::input::MAX_MODEL_BYTES,
                    "weights file",
                )?;
                let auxiliary = network_from_bytes(&bytes, &model, &training)
                    .map_err(|e| Error::format(&auxiliary_file, e.to_string()))?;
                (student, auxiliary, state.step, state.seconds)
            }
        };
        let log = RunLog::open(&config.run, &config.artifacts, first_step, seconds_before)?;
        Ok(Self {
            schedule: NoiseSchedule::from_config(&model),
            selection: config.keypoint_selection(&model),
            teacher_path: teacher.to_path_buf(),
            plain,
            teacher: teacher_network,
            student,
            auxiliary,
            student_optimizer: SgdConfig::new().init(),
            auxiliary_optimizer: SgdConfig::new().init(),
            log,
            model,
            config,
        })
    }

    pub fn config(&self) -> &DistillConfig {
        &self.config
    }

    /// The teacher's (and the student's) model configuration.
    pub fn model_config(&self) -> &ModelConfig {
        &self.model
    }

    /// Iterations completed, counting those of a resumed run.
    pub fn completed_steps(&self) -> usize {
        self.log.completed_steps()
    }

    /// The iteration this run started from (0 unless resumed).
    pub fn first_step(&self) -> usize {
        self.log.first_step()
    }

    pub fn is_finished(&self) -> bool {
        self.log.is_finished()
    }

    /// The losses of every iteration so far (with those of the resumed run's log).
    pub fn history(&self) -> &[DistillLosses] {
        self.log.history()
    }

    /// One iteration on a raw sensor-frame scan and its ground truth: the inputs are cropped,
    /// the scan farthest-point sampled and both augmented alike, as in training. Saves a
    /// checkpoint every `checkpoint_every` iterations and after the last.
    pub fn step(&mut self, scan: &[Point], ground_truth: &[Point]) -> Result<DistillLosses> {
        if self.is_finished() {
            return Err(Error::invalid(format!(
                "distillation already finished its {} iterations",
                self.config.run.steps
            )));
        }
        let start = Instant::now();
        // Every draw of this iteration comes from this one generator, in this order: sampling
        // and augmentation, the student's noise, the auxiliary step, the KL step, key points.
        let mut rng = self.log.rng();
        let iteration = self.log.completed_steps() + 1;
        let lr = self.log.learning_rate();
        let example = self.prepare(scan, ground_truth, &mut rng)?;
        if self.config.guided_regression {
            let (value, timestep) = self.regression_step(&example, lr, iteration, &mut rng)?;
            let losses = DistillLosses {
                step: iteration,
                auxiliary: 0.0,
                kl: 0.0,
                scene_wise: 0.0,
                point_wise: None,
                total_student: value,
                auxiliary_timestep: 0,
                student_timestep: timestep,
                keypoints: 0,
                seconds: start.elapsed().as_secs_f64(),
                guidance: Some(value),
                coverage: None,
            };
            if self.log.record(losses.clone())? {
                self.save()?;
            }
            return Ok(losses);
        }

        // 1. The student's one-step sample.
        let x_init = repeat_to_count(&example.anchor, self.model.scene_points);
        let points = x_init.len();
        let y = standard_normal(points * 3, &mut rng);
        let student_x0 = one_step_sample(
            &self.student.denoiser,
            &x_init,
            &y,
            &example.training_condition,
            &self.model,
            &self.schedule,
        )?;
        let x0 = points_from_values(&tensor_values(student_x0.clone().detach())?);
        if x0.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Model(format!(
                "student output became non-finite at iteration {iteration}"
            )));
        }

        // 2. The auxiliary model learns the student's distribution.
        let (auxiliary_value, auxiliary_timestep) =
            self.auxiliary_step(&x0, &example.training_condition, lr, iteration, &mut rng)?;

        // 3. The student: the KL gradient plus the structural terms, all as a gradient on x̂0.
        let kl = self.kl_gradient(&x0, &example.condition, &mut rng)?;
        let student_timestep = kl.timestep;
        let mut gradient = kl.gradient;
        let structural =
            self.add_structural(&x0, &example.ground_truth, &mut gradient, &mut rng)?;
        let total = kl.value + structural.weighted;
        if !(kl.value.is_finite() && structural.scene_wise.is_finite() && total.is_finite()) {
            return Err(Error::Model(format!(
                "student loss became {total} (kl {}, scene-wise {}) at iteration {iteration}",
                kl.value, structural.scene_wise
            )));
        }
        let gradient =
            Tensor::<2>::from_data(TensorData::new(gradient, [points, 3]), &student_x0.device());
        let surrogate = gradient_surrogate(student_x0, gradient);
        let grads = GradientsParams::from_grads(surrogate.backward(), &self.student);
        self.student = self.student_optimizer.step(lr, self.student.clone(), grads);

        let losses = DistillLosses {
            step: iteration,
            auxiliary: auxiliary_value,
            kl: kl.value,
            scene_wise: structural.scene_wise,
            point_wise: structural.point_wise,
            total_student: total,
            auxiliary_timestep,
            student_timestep,
            keypoints: structural.keypoints,
            seconds: start.elapsed().as_secs_f64(),
            guidance: None,
            coverage: structural.coverage,
        };
        if self.log.record(losses.clone())? {
            self.save()?;
        }
        Ok(losses)
    }

    /// Crops, samples and augments one example and encodes its scan with the frozen encoder
    /// (the teacher's, without autodiff).
    fn prepare(
        &self,
        scan: &[Point],
        ground_truth: &[Point],
        rng: &mut ChaCha8Rng,
    ) -> Result<Example> {
        let model = &self.model;
        let cropped = crop_scan(scan, model);
        let ground_truth = crop_ground_truth(ground_truth, model);
        if cropped.is_empty() || ground_truth.is_empty() {
            return Err(Error::invalid(format!(
                "scan or ground truth has no points inside {} m",
                model.max_range
            )));
        }
        let sampled = condition_sample(&cropped, model, rng);
        let augmentation = Augmentation::random(rng);
        let anchor = augmentation.apply_all(&sampled.anchor);
        let ground_truth = augmentation.apply_all(&ground_truth);
        let condition = self.teacher.condition_encoder.encode(
            &augmentation.apply_all(&sampled.condition),
            model,
            &self.plain,
        )?;
        // The autodiff copy of the features is a constant leaf for the student and the
        // auxiliary model.
        let mut training_condition = condition.clone();
        training_condition.features = training_condition.features.autodiff();
        Ok(Example {
            anchor,
            ground_truth,
            condition,
            training_condition,
        })
    }

    /// One SGD step of the auxiliary model on the denoising loss of the *detached* `x̂0` at a
    /// uniform timestep; returns the loss and the timestep.
    fn auxiliary_step(
        &mut self,
        x0: &[Point],
        condition: &Condition,
        lr: f64,
        iteration: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, usize)> {
        let model = &self.model;
        let timestep = rng.random_range(0..model.diffusion_steps);
        let noise = standard_normal(x0.len() * 3, rng);
        let x_t = add_noise(x0, &noise, self.schedule.sigma(timestep) as f32);
        let predicted = self
            .auxiliary
            .denoiser
            .forward(&x_t, timestep, condition, model)?;
        let noise =
            Tensor::<2>::from_data(TensorData::new(noise, [x0.len(), 3]), &predicted.device());
        let loss = denoising_loss(predicted, noise, model.regularization_weight);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(Error::Model(format!(
                "auxiliary loss became {value} at iteration {iteration}"
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.auxiliary);
        self.auxiliary = self
            .auxiliary_optimizer
            .step(lr, self.auxiliary.clone(), grads);
        Ok((value, timestep))
    }

    /// The KL term at one noisy `x̂_t` of a uniform timestep: `g = (ε_θ − ε_φ) / points` on
    /// `x̂0`, from the teacher and the auxiliary model on one shared voxel hierarchy. With
    /// `--teacher-cfg W ≠ 1` the teacher's score is the guided `ε_u + W (ε_c − ε_u)`, so the
    /// student learns the guided distribution (the auxiliary model, which only tracks the
    /// student, stays conditional).
    fn kl_gradient(
        &self,
        x0: &[Point],
        condition: &Condition,
        rng: &mut ChaCha8Rng,
    ) -> Result<KlGradient> {
        let model = &self.model;
        let timestep = rng.random_range(0..model.diffusion_steps);
        let noise = standard_normal(x0.len() * 3, rng);
        let x_t = add_noise(x0, &noise, self.schedule.sigma(timestep) as f32);
        let hierarchy = SparseHierarchy::new(&x_t, model, &self.plain)?;
        let teacher = &self.teacher.denoiser;
        let conditional = teacher.forward_hierarchy(&hierarchy, timestep, condition, model);
        let w = self.config.teacher_cfg;
        let guided = if w == 1.0 {
            conditional
        } else {
            let unconditional = Condition::unconditional(model, &self.plain);
            let unguided = teacher.forward_hierarchy(&hierarchy, timestep, &unconditional, model);
            unguided.clone() + (conditional - unguided) * w
        };
        let eps_teacher = tensor_values(guided)?;
        let eps_auxiliary = tensor_values(
            self.auxiliary
                .denoiser
                .valid()
                .forward_hierarchy(&hierarchy, timestep, condition, model),
        )?;
        let value = eps_teacher
            .iter()
            .zip(&eps_auxiliary)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / eps_teacher.len() as f64;
        let gradient = eps_teacher
            .iter()
            .zip(&eps_auxiliary)
            .map(|(a, b)| (a - b) / x0.len() as f32)
            .collect();
        Ok(KlGradient {
            value,
            gradient,
            timestep,
        })
    }

    /// Adds the weighted structural gradients (scene-wise, point-wise, coverage) to `gradient`;
    /// the scene-wise value is computed even when off, the student's k-d tree once if needed.
    fn add_structural(
        &self,
        x0: &[Point],
        ground_truth: &[Point],
        gradient: &mut [f32],
        rng: &mut ChaCha8Rng,
    ) -> Result<Structural> {
        let tree = KdTree::new(ground_truth);
        let scene = scene_wise_loss(x0, ground_truth, &tree);
        let student = std::cell::OnceCell::new();
        let student_tree = || student.get_or_init(|| KdTree::new(x0));
        let mut weighted = 0.0;
        if self.config.uses_scene_wise() {
            let weight = self.config.scene_weight;
            for (g, s) in gradient.iter_mut().zip(&scene.gradient) {
                *g += weight * s;
            }
            weighted += weight as f64 * scene.value;
        }
        let (point_wise, keypoints) = if self.config.uses_point_wise() {
            let keypoints = select_keypoints_in(ground_truth, &tree, &self.selection, rng);
            let point = point_wise_loss(x0, student_tree(), &keypoints)?;
            let weight = self.config.point_weight;
            for (g, p) in gradient.iter_mut().zip(&point.gradient) {
                *g += weight * p;
            }
            weighted += weight as f64 * point.value;
            (Some(point.value), keypoints.len())
        } else {
            (None, 0)
        };
        let coverage = self.config.uses_coverage().then(|| {
            let coverage = coverage_loss(x0, student_tree(), ground_truth, COVERAGE_HUBER);
            let weight = self.config.coverage_weight;
            for (g, c) in gradient.iter_mut().zip(&coverage.gradient) {
                *g += weight * c;
            }
            weighted += weight as f64 * coverage.value;
            coverage.value
        });
        Ok(Structural {
            scene_wise: scene.value,
            point_wise,
            coverage,
            keypoints,
            weighted,
        })
    }

    fn student_sidecar(&self) -> Sidecar {
        Sidecar {
            format: SIDECAR_FORMAT.to_string(),
            role: ModelRole::Student,
            config: self.model.clone(),
            // Plain SGD keeps no optimiser state.
            training: Some(
                self.log
                    .training_state(None, checkpoint::param_ids(&self.student)),
            ),
            teacher_cfg: Some(self.config.teacher_cfg),
            guidance_interval: None,
            default_steps: None,
            default_samples: None,
        }
    }

    /// The current student as an inference model (role `student`).
    pub fn student_model(&self) -> CompletionModel {
        CompletionModel::from_parts(self.student.valid(), self.student_sidecar(), Device::flex())
    }

    /// The current student's completion of a raw scan in `steps` steps (1, 2, 4 or 8 in the
    /// paper) on the evenly spaced timesteps from 999, without guidance (the one-step sample
    /// it is trained on has none). For other options use [`student_model`](Self::student_model).
    pub fn student_sample(&self, scan: &[Point], steps: usize, seed: u64) -> Result<Vec<Point>> {
        let mut options = SampleOptions::new(steps);
        options.cfg_weight = 1.0;
        options.seed = seed;
        self.student_model().complete(scan, &options)
    }

    /// Writes the student checkpoint, the auxiliary weights and the distillation state (and
    /// redraws the loss plot), each file through a temporary file.
    pub fn save(&mut self) -> Result<()> {
        let output = &self.config.artifacts.output;
        checkpoint::save(&self.student.valid(), &self.student_sidecar(), output)?;
        let auxiliary = auxiliary_path(output);
        write_atomically(&auxiliary, &weights_to_bytes(&self.auxiliary.valid())?)?;
        let state = DistillState {
            format: DISTILL_FORMAT.to_string(),
            teacher: self.teacher_path.clone(),
            step: self.log.completed_steps(),
            seconds: self.log.seconds(),
            auxiliary: auxiliary
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            config: self.config.clone(),
        };
        let json = serde_json::to_string_pretty(&state)
            .map_err(|e| Error::Model(format!("distillation state: {e}")))?;
        write_atomically(&state_path(output), json.as_bytes())?;
        self.log.checkpointed()
    }
}
