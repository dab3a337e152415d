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
//! 3. The student takes one SGD step on `L_KL + λ_scene L_scene + λ_point L_point`. The KL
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

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer, SgdConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint::{
    self, ModelRole, SIDECAR_FORMAT, Sidecar, network_from_bytes, weights_to_bytes,
    write_atomically,
};
use crate::model::config::ModelConfig;
use crate::model::diffusion::{NoiseSchedule, denoising_loss};
use crate::model::kdtree::KdTree;
use crate::model::preprocess::{
    Augmentation, crop_ground_truth, crop_scan, farthest_point_sample, repeat_to_count,
};
use crate::model::unet::{Condition, Denoiser, DiffusionNetwork, SparseHierarchy};
use crate::model::{CompletionModel, SampleOptions, tensor_values};

use super::structural::{
    KeypointMode, KeypointSelection, point_wise_loss, scene_wise_loss, select_keypoints_in,
};
use super::{
    Artifacts, LossRow, RunConfig, RunLog, add_noise, csv_field, standard_normal, training_device,
};

/// Tag of the distillation state file.
pub const DISTILL_FORMAT: &str = "lidar-mcap-distill/1";

/// Settings of one distillation run. [`DistillConfig::new`] gives the paper's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillConfig {
    /// Iterations, the SGD learning rate of the student and the auxiliary model (paper: 3e-5,
    /// constant: no warm-up), seed and checkpoint period.
    #[serde(flatten)]
    pub run: RunConfig,
    /// `λ_scene` (paper: 0.5).
    pub scene_weight: f32,
    /// `λ_point` (paper: 0.01).
    pub point_weight: f32,
    /// The structural loss as a whole; off leaves the KL term alone (`--no-structural`).
    pub structural: bool,
    /// The scene-wise term (`--no-scene-wise`). Its value is reported even when off.
    pub scene_wise: bool,
    /// The point-wise term (`--no-point-wise`).
    pub point_wise: bool,
    /// Key-point selection rule (`--keypoints`).
    pub keypoints: KeypointMode,
    /// Fraction of the ground truth drawn as key-point candidates (paper: 1/10).
    pub keypoint_fraction: f32,
    /// Fraction of the candidates kept by curvature (paper: 1/3).
    pub curvature_keep: f32,
    /// Neighbourhood of the curvature (paper: K = 180).
    pub curvature_k: usize,
    /// Most key points per iteration; `None`: `scene_points / 30` of the teacher's preset, the
    /// paper's 1/30 of a ground truth as large as the completed scene (tiny 68, lite 833,
    /// lidiff 6000). The point-wise loss needs O(n) memory and O(n²) time (36 M pairs,
    /// ~0.1 s on 2 cores, at 6000); building the two n × n matrices instead would take
    /// 2·n²·4 bytes (288 MB at 6000, 5.5 MB at 833) before any autodiff copies.
    pub max_keypoints: Option<usize>,
    /// Student weights file (the other files go next to it), the student checkpoint to
    /// continue, the CSV log and the plot.
    #[serde(flatten)]
    pub artifacts: Artifacts,
}

impl DistillConfig {
    /// The paper's settings: SGD 3e-5, λ_scene 0.5, λ_point 0.01, curvature key points
    /// (1/10 then the top 1/3, K = 180), checkpoints every 50 iterations.
    pub fn new(steps: usize, output: impl Into<PathBuf>) -> Self {
        Self {
            run: RunConfig::distill(steps),
            scene_weight: 0.5,
            point_weight: 0.01,
            structural: true,
            scene_wise: true,
            point_wise: true,
            keypoints: KeypointMode::Curvature,
            keypoint_fraction: 0.1,
            curvature_keep: 1.0 / 3.0,
            curvature_k: 180,
            max_keypoints: None,
            artifacts: Artifacts::new(output),
        }
    }

    /// Whether the scene-wise term drives the student.
    pub fn uses_scene_wise(&self) -> bool {
        self.structural && self.scene_wise && self.scene_weight != 0.0
    }

    /// Whether the point-wise term drives the student (and key points are selected at all).
    pub fn uses_point_wise(&self) -> bool {
        self.structural && self.point_wise && self.point_weight != 0.0
    }

    /// The key-point rule for a teacher of `model`'s configuration.
    pub fn keypoint_selection(&self, model: &ModelConfig) -> KeypointSelection {
        KeypointSelection {
            mode: self.keypoints,
            fraction: self.keypoint_fraction,
            keep: self.curvature_keep,
            neighbours: self.curvature_k,
            max: self
                .max_keypoints
                .unwrap_or_else(|| default_max_keypoints(model)),
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.run.steps == 0 {
            return Err(Error::invalid("distillation needs at least one iteration"));
        }
        self.run.validate()?;
        for (name, weight) in [
            ("scene-wise", self.scene_weight),
            ("point-wise", self.point_weight),
        ] {
            if !(weight.is_finite() && weight >= 0.0) {
                return Err(Error::invalid(format!(
                    "{name} weight must be finite and >= 0, got {weight}"
                )));
            }
        }
        KeypointSelection {
            mode: self.keypoints,
            fraction: self.keypoint_fraction,
            keep: self.curvature_keep,
            neighbours: self.curvature_k,
            max: self.max_keypoints.unwrap_or(1),
        }
        .validate()
    }
}

/// Key points per iteration by default: `scene_points / 30` (see
/// [`DistillConfig::max_keypoints`]).
pub fn default_max_keypoints(model: &ModelConfig) -> usize {
    (model.scene_points / 30).max(1)
}

/// The losses of one iteration (serialised as the `/distill/losses` messages).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillLosses {
    /// Iterations completed (1 after the first).
    pub step: usize,
    /// Denoising loss of the auxiliary model on the detached student output.
    pub auxiliary: f64,
    /// The paper's estimate of `L_KL`: mean over coordinates of `(ε_θ − ε_φ)²`.
    pub kl: f64,
    /// Mean squared distance from each student point to its nearest ground-truth point (also
    /// reported when the term is off: it is a one-sided Chamfer distance, a convergence gauge).
    pub scene_wise: f64,
    /// Mean squared difference of the key points' distance matrices; `None` when off.
    pub point_wise: Option<f64>,
    /// `kl + λ_scene·scene_wise + λ_point·point_wise` over the terms in use.
    pub total_student: f64,
    pub auxiliary_timestep: usize,
    pub student_timestep: usize,
    /// Key points of the point-wise term (0 when off).
    pub keypoints: usize,
    /// Wall-clock seconds of this iteration.
    pub seconds: f64,
}

impl fmt::Display for DistillLosses {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "auxiliary {:.4} kl {:.3e} scene {:.4}",
            self.auxiliary, self.kl, self.scene_wise
        )?;
        if let Some(point) = self.point_wise {
            write!(f, " point {point:.4}")?;
        }
        // With the structural terms off the total is the KL term alone, far below 1e-4.
        write!(
            f,
            " total {:.4e} ({:.2} s)",
            self.total_student, self.seconds
        )
    }
}

impl LossRow for DistillLosses {
    const HEADER: &'static str = "step,auxiliary,kl,scene_wise,point_wise,total_student,\
auxiliary_timestep,student_timestep,keypoints,seconds";
    const TITLE: &'static str = "distillation losses";

    fn step(&self) -> usize {
        self.step
    }

    fn seconds(&self) -> f64 {
        self.seconds
    }

    fn headline(&self) -> f64 {
        self.total_student
    }

    fn series(&self) -> Vec<(&'static str, Option<f64>)> {
        vec![
            ("auxiliary", Some(self.auxiliary)),
            ("kl", Some(self.kl)),
            ("scene-wise", Some(self.scene_wise)),
            ("point-wise", self.point_wise),
            ("total student", Some(self.total_student)),
        ]
    }

    fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{:.4}",
            self.step,
            self.auxiliary,
            self.kl,
            self.scene_wise,
            self.point_wise.map(|v| v.to_string()).unwrap_or_default(),
            self.total_student,
            self.auxiliary_timestep,
            self.student_timestep,
            self.keypoints,
            self.seconds
        )
    }

    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self> {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 10 {
            return Err(Error::parse(
                path,
                line_number,
                format!("expected 10 fields, got {}", fields.len()),
            ));
        }
        let float = |i: usize, name: &str| csv_field::<f64>(&fields, i, name, path, line_number);
        let integer =
            |i: usize, name: &str| csv_field::<usize>(&fields, i, name, path, line_number);
        Ok(Self {
            step: integer(0, "step")?,
            auxiliary: float(1, "auxiliary")?,
            kl: float(2, "kl")?,
            scene_wise: float(3, "scene_wise")?,
            point_wise: if fields[4].is_empty() {
                None
            } else {
                Some(float(4, "point_wise")?)
            },
            total_student: float(5, "total_student")?,
            auxiliary_timestep: integer(6, "auxiliary_timestep")?,
            student_timestep: integer(7, "student_timestep")?,
            keypoints: integer(8, "keypoints")?,
            seconds: float(9, "seconds")?,
        })
    }
}

/// What `X.distill.json` records next to a student checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillState {
    pub format: String,
    /// The teacher this student was distilled from (as given on the command line).
    pub teacher: PathBuf,
    /// Iterations completed.
    pub step: usize,
    /// Wall-clock seconds spent so far (all runs).
    pub seconds: f64,
    /// File name of the auxiliary model's weights next to the student.
    pub auxiliary: String,
    /// The settings of the run that wrote it.
    pub config: DistillConfig,
}

/// `X.auxiliary.safetensors` for `X.safetensors`.
pub fn auxiliary_path(weights: &Path) -> PathBuf {
    weights.with_extension("auxiliary.safetensors")
}

/// `X.distill.json` for `X.safetensors`.
pub fn state_path(weights: &Path) -> PathBuf {
    weights.with_extension("distill.json")
}

/// `0.5·||x − sg(x − g)||²`: a loss whose gradient with respect to `x` is exactly `g`, to
/// inject a gradient computed outside the graph (value `0.5·||g||²`, meaningless in itself).
pub fn gradient_surrogate(x: Tensor<2>, gradient: Tensor<2>) -> Tensor<1> {
    let target = (x.clone() - gradient).detach();
    (x - target).square().sum() * 0.5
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
        if teacher_sidecar.role != ModelRole::Teacher {
            return Err(Error::invalid(format!(
                "{}: is a {:?} checkpoint; distillation needs a teacher",
                teacher.display(),
                teacher_sidecar.role
            )));
        }
        let model = teacher_sidecar.config.clone();
        let (student, auxiliary, first_step, seconds_before) = match &config.artifacts.resume {
            None => {
                let (student, _) = checkpoint::load(teacher, &training)?;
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
                if sidecar.config != model {
                    return Err(Error::format(
                        path,
                        format!(
                            "student has a different configuration from the teacher (preset {:?} vs {:?})",
                            sidecar.config.preset, model.preset
                        ),
                    ));
                }
                let state = read_state(path)?;
                let auxiliary_file = path.with_file_name(&state.auxiliary);
                let bytes =
                    std::fs::read(&auxiliary_file).map_err(|e| Error::io(&auxiliary_file, e))?;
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
        let mut rng = self.log.rng();
        let iteration = self.log.completed_steps() + 1;
        let model = &self.model;
        let lr = self.log.learning_rate();

        let cropped = crop_scan(scan, model);
        let ground_truth = crop_ground_truth(ground_truth, model);
        if cropped.is_empty() || ground_truth.is_empty() {
            return Err(Error::invalid(format!(
                "scan or ground truth has no points inside {} m",
                model.max_range
            )));
        }
        let prepared = farthest_point_sample(&cropped, model.scan_points, &mut rng);
        let augmentation = Augmentation::random(&mut rng);
        let prepared = augmentation.apply_all(&prepared);
        let ground_truth = augmentation.apply_all(&ground_truth);
        // The frozen encoder: the teacher's, without autodiff. The autodiff copy of its
        // features is a constant leaf for the student and the auxiliary model.
        let condition = self
            .teacher
            .condition_encoder
            .encode(&prepared, model, &self.plain)?;
        let mut training_condition = condition.clone();
        training_condition.features = training_condition.features.autodiff();

        // 1. The student's one-step sample.
        let x_init = repeat_to_count(&prepared, model.scene_points);
        let points = x_init.len();
        let y = standard_normal(points * 3, &mut rng);
        let student_x0 = one_step_sample(
            &self.student.denoiser,
            &x_init,
            &y,
            &training_condition,
            model,
            &self.schedule,
        )?;
        let x0 = points_from_values(&tensor_values(student_x0.clone().detach())?);
        if x0.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Model(format!(
                "student output became non-finite at iteration {}",
                iteration
            )));
        }

        // 2. The auxiliary model learns the student's distribution: denoising on detached x̂0.
        let auxiliary_timestep = rng.random_range(0..model.diffusion_steps);
        let auxiliary_noise = standard_normal(points * 3, &mut rng);
        let x_t = add_noise(
            &x0,
            &auxiliary_noise,
            self.schedule.sigma(auxiliary_timestep) as f32,
        );
        let predicted = self.auxiliary.denoiser.forward(
            &x_t,
            auxiliary_timestep,
            &training_condition,
            model,
        )?;
        let noise = Tensor::<2>::from_data(
            TensorData::new(auxiliary_noise, [points, 3]),
            &predicted.device(),
        );
        let auxiliary_loss = denoising_loss(predicted, noise, model.regularization_weight);
        let auxiliary_value = auxiliary_loss.clone().into_scalar::<f32>() as f64;
        if !auxiliary_value.is_finite() {
            return Err(Error::Model(format!(
                "auxiliary loss became {auxiliary_value} at iteration {}",
                iteration
            )));
        }
        let grads = GradientsParams::from_grads(auxiliary_loss.backward(), &self.auxiliary);
        self.auxiliary = self
            .auxiliary_optimizer
            .step(lr, self.auxiliary.clone(), grads);

        // 3. The student: the KL gradient from teacher and auxiliary at one noisy x̂_t (one
        // voxel hierarchy serves both), plus the structural terms, all as a gradient on x̂0.
        let student_timestep = rng.random_range(0..model.diffusion_steps);
        let kl_noise = standard_normal(points * 3, &mut rng);
        let x_t = add_noise(&x0, &kl_noise, self.schedule.sigma(student_timestep) as f32);
        let hierarchy = SparseHierarchy::new(&x_t, model, &self.plain)?;
        let eps_teacher = tensor_values(self.teacher.denoiser.forward_hierarchy(
            &hierarchy,
            student_timestep,
            &condition,
            model,
        ))?;
        let eps_auxiliary = tensor_values(self.auxiliary.denoiser.valid().forward_hierarchy(
            &hierarchy,
            student_timestep,
            &condition,
            model,
        ))?;
        let kl = eps_teacher
            .iter()
            .zip(&eps_auxiliary)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / eps_teacher.len() as f64;
        let mut gradient: Vec<f32> = eps_teacher
            .iter()
            .zip(&eps_auxiliary)
            .map(|(a, b)| (a - b) / points as f32)
            .collect();

        let tree = KdTree::new(&ground_truth);
        let scene = scene_wise_loss(&x0, &ground_truth, &tree);
        let mut total = kl;
        if self.config.uses_scene_wise() {
            let weight = self.config.scene_weight;
            for (g, s) in gradient.iter_mut().zip(&scene.gradient) {
                *g += weight * s;
            }
            total += weight as f64 * scene.value;
        }
        let (point_wise, keypoints) = if self.config.uses_point_wise() {
            let keypoints = select_keypoints_in(&ground_truth, &tree, &self.selection, &mut rng);
            let point = point_wise_loss(&x0, &keypoints)?;
            let weight = self.config.point_weight;
            for (g, p) in gradient.iter_mut().zip(&point.gradient) {
                *g += weight * p;
            }
            total += weight as f64 * point.value;
            (Some(point.value), keypoints.len())
        } else {
            (None, 0)
        };
        if !(kl.is_finite() && scene.value.is_finite() && total.is_finite()) {
            return Err(Error::Model(format!(
                "student loss became {total} (kl {kl}, scene-wise {}) at iteration {}",
                scene.value, iteration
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
            kl,
            scene_wise: scene.value,
            point_wise,
            total_student: total,
            auxiliary_timestep,
            student_timestep,
            keypoints,
            seconds: start.elapsed().as_secs_f64(),
        };
        if self.log.record(losses.clone())? {
            self.save()?;
        }
        Ok(losses)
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
        }
    }

    /// The current student as an inference model (role `student`).
    pub fn student_model(&self) -> CompletionModel {
        CompletionModel::from_parts(self.student.valid(), self.student_sidecar(), Device::flex())
    }

    /// The current student's completion of a raw scan in `steps` steps (1, 2, 4 or 8 in the
    /// paper) on the evenly spaced timesteps from 999, without guidance (the student is trained
    /// without it). For other options use [`student_model`](Self::student_model).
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

/// Reads `X.distill.json` for the student `X.safetensors`.
pub fn read_state(weights: &Path) -> Result<DistillState> {
    let path = state_path(weights);
    let json = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let state: DistillState = serde_json::from_str(&json)
        .map_err(|e| Error::format(&path, format!("distillation state: {e}")))?;
    if state.format != DISTILL_FORMAT {
        return Err(Error::format(
            &path,
            format!(
                "distillation state format {:?}, expected {DISTILL_FORMAT:?}",
                state.format
            ),
        ));
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::checkpoint::parameter_values;
    use crate::model::synthetic::synthetic_pair;
    use crate::model::train::TrainingPair;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn tiny_teacher(dir: &Path) -> PathBuf {
        let config = ModelConfig::preset("tiny").unwrap();
        let network = DiffusionNetwork::new(&config, 7, &Device::flex()).unwrap();
        let path = dir.join("teacher.safetensors");
        let sidecar = Sidecar {
            format: SIDECAR_FORMAT.to_string(),
            role: ModelRole::Teacher,
            config,
            training: None,
        };
        checkpoint::save(&network, &sidecar, &path).unwrap();
        path
    }

    fn pairs() -> Vec<TrainingPair> {
        (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect()
    }

    #[test]
    fn surrogate_gradient_equals_g_and_the_research_codes_is_zero() {
        let device = training_device();
        let x0: Vec<f32> = (0..12).map(|i| (i as f32 * 0.37).sin() * 4.0).collect();
        let g: Vec<f32> = (0..12).map(|i| (i as f32 * 0.91).cos() - 0.2).collect();
        let x = Tensor::<2>::from_data(TensorData::new(x0.clone(), [4, 3]), &device).require_grad();
        let gt = Tensor::<2>::from_data(TensorData::new(g.clone(), [4, 3]), &device);
        let grads = gradient_surrogate(x.clone(), gt).backward();
        let found = tensor_values(x.grad(&grads).unwrap()).unwrap();
        for (a, b) in found.iter().zip(&g) {
            assert!((a - b).abs() < 1e-6, "{found:?} vs {g:?}");
        }
        // ScoreLiDAR's public surrogate ((ε_θ − ε_φ)·(x_t − x0)).mean() with x_t = x0 + σε:
        // the ε predictions are constants, and x_t − x0 does not depend on x0.
        let x = Tensor::<2>::from_data(TensorData::new(x0, [4, 3]), &device).require_grad();
        let noise = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 12], [4, 3]), &device);
        let eps_difference = Tensor::<2>::from_data(TensorData::new(g, [4, 3]), &device);
        let x_t = x.clone() + noise * 0.9;
        let public = (eps_difference * (x_t - x.clone())).mean();
        let grads = public.backward();
        let zero = x
            .grad(&grads)
            .map(|t| tensor_values(t).unwrap())
            .unwrap_or_else(|| vec![0.0; 12]);
        assert!(zero.iter().all(|&v| v == 0.0), "{zero:?}");
    }

    #[test]
    fn the_training_sampler_is_the_one_step_completion() {
        let dir = tempfile::tempdir().unwrap();
        let teacher = tiny_teacher(dir.path());
        let model = CompletionModel::load(&teacher).unwrap();
        let pair = &pairs()[0];
        let mut options = SampleOptions::new(1);
        options.cfg_weight = 1.0;
        options.seed = 11;
        let completed = model.complete(&pair.scan, &options).unwrap();
        // complete()'s inputs for this seed: the prepared scan, and y from seed + 1.
        let config = model.config();
        let prepared = model.prepare_scan(&pair.scan, 11).unwrap();
        let x_init = repeat_to_count(&prepared, config.scene_points);
        let y = standard_normal(x_init.len() * 3, &mut ChaCha8Rng::seed_from_u64(12));
        let condition = model
            .network()
            .condition_encoder
            .encode(&prepared, config, &Device::flex())
            .unwrap();
        let sampled = one_step_sample(
            &model.network().denoiser,
            &x_init,
            &y,
            &condition,
            config,
            model.schedule(),
        )
        .unwrap();
        let sampled = points_from_values(&tensor_values(sampled).unwrap());
        assert_eq!(sampled.len(), completed.len());
        let worst = sampled
            .iter()
            .zip(&completed)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "largest difference {worst} m");
    }

    #[test]
    fn distilling_a_tiny_teacher_runs_saves_and_reloads_as_a_student() {
        let dir = tempfile::tempdir().unwrap();
        let teacher = tiny_teacher(dir.path());
        let output = dir.path().join("student.safetensors");
        let mut config = DistillConfig::new(4, &output);
        config.run.checkpoint_every = 2;
        config.run.learning_rate = 1e-3;
        config.artifacts.loss_csv = Some(dir.path().join("losses.csv"));
        config.artifacts.loss_plot = Some(dir.path().join("losses.png"));
        let mut distiller = Distiller::new(&teacher, config).unwrap();
        let initial = parameter_values(&distiller.student);
        let pairs = pairs();
        for i in 0..4 {
            let pair = &pairs[i % pairs.len()];
            let losses = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
            eprintln!("{losses}");
            assert_eq!(losses.step, i + 1);
            assert!(losses.auxiliary.is_finite() && losses.kl.is_finite());
            assert!(losses.scene_wise.is_finite() && losses.scene_wise > 0.0);
            let point = losses.point_wise.unwrap();
            assert!(point.is_finite() && point > 0.0);
            // tiny: 2048 scene points → at most 68 key points.
            assert!(losses.keypoints > 0 && losses.keypoints <= 68);
            assert!(losses.total_student.is_finite());
        }
        assert!(distiller.is_finished());
        let pair = &pairs[0];
        assert!(distiller.step(&pair.scan, &pair.ground_truth).is_err());
        assert_ne!(parameter_values(&distiller.student), initial);

        // The checkpoint loads as a student and samples in 1, 2, 4 and 8 steps.
        let student = CompletionModel::load(&output).unwrap();
        assert_eq!(student.role(), ModelRole::Student);
        assert_eq!(student.sidecar().training.as_ref().unwrap().step, 4);
        for steps in [1, 2, 4, 8] {
            let mut options = SampleOptions::new(steps);
            options.cfg_weight = 2.0;
            let completed = student.complete(&pair.scan, &options).unwrap();
            assert_eq!(completed.len(), student.config().scene_points);
            assert!(completed.iter().flatten().all(|v| v.is_finite()));
        }
        let one = distiller.student_sample(&pair.scan, 1, 3).unwrap();
        let mut options = SampleOptions::new(1);
        options.cfg_weight = 1.0;
        options.seed = 3;
        assert_eq!(one, student.complete(&pair.scan, &options).unwrap());
        // The condition encoder stayed the teacher's.
        let teacher_model = CompletionModel::load(&teacher).unwrap();
        assert_eq!(
            parameter_values(&student.network().condition_encoder),
            parameter_values(&teacher_model.network().condition_encoder)
        );
        let csv = std::fs::read_to_string(dir.path().join("losses.csv")).unwrap();
        assert_eq!(csv.lines().count(), 5);
        assert!(
            std::fs::metadata(dir.path().join("losses.png"))
                .unwrap()
                .len()
                > 1000
        );
        assert!(auxiliary_path(&output).exists());
        assert_eq!(read_state(&output).unwrap().step, 4);
        // A student is not a teacher.
        assert!(
            Distiller::new(
                &output,
                DistillConfig::new(4, dir.path().join("x.safetensors"))
            )
            .is_err()
        );
    }

    #[test]
    fn the_kl_term_alone_changes_the_student() {
        let dir = tempfile::tempdir().unwrap();
        let teacher = tiny_teacher(dir.path());
        let mut config = DistillConfig::new(2, dir.path().join("student.safetensors"));
        config.structural = false;
        config.run.learning_rate = 1e-2;
        config.run.checkpoint_every = 0;
        let mut distiller = Distiller::new(&teacher, config).unwrap();
        let initial = parameter_values(&distiller.student.denoiser);
        let pair = &pairs()[0];
        for _ in 0..2 {
            let losses = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
            assert_eq!(losses.point_wise, None);
            assert_eq!(losses.keypoints, 0);
            assert!(losses.kl > 0.0);
            assert_eq!(losses.total_student, losses.kl);
        }
        let after = parameter_values(&distiller.student.denoiser);
        let change = initial
            .iter()
            .zip(&after)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(change > 1e-7, "largest weight change {change}");
    }

    #[test]
    fn resuming_reproduces_an_uninterrupted_run() {
        let dir = tempfile::tempdir().unwrap();
        let teacher = tiny_teacher(dir.path());
        let pairs = pairs();
        // One iteration per scan, cycling: the scan follows from the iteration number.
        let run_until = |distiller: &mut Distiller, until: usize| {
            while distiller.completed_steps() < until {
                let pair = &pairs[distiller.completed_steps() % pairs.len()];
                distiller.step(&pair.scan, &pair.ground_truth).unwrap();
            }
        };
        let mut straight = DistillConfig::new(4, dir.path().join("straight.safetensors"));
        straight.run.learning_rate = 1e-3;
        straight.run.checkpoint_every = 2;
        let mut straight_run = Distiller::new(&teacher, straight.clone()).unwrap();
        run_until(&mut straight_run, 4);

        let mut half = straight.clone();
        half.artifacts.output = dir.path().join("half.safetensors");
        half.artifacts.loss_csv = Some(dir.path().join("half.csv"));
        let mut stopped = Distiller::new(&teacher, half.clone()).unwrap();
        run_until(&mut stopped, 3);
        // Interrupted after iteration 3: the checkpoint on disk is iteration 2's.
        drop(stopped);
        let mut resumed = half.clone();
        resumed.artifacts.resume = Some(half.artifacts.output.clone());
        let mut resumed_run = Distiller::new(&teacher, resumed).unwrap();
        assert_eq!(resumed_run.first_step(), 2);
        run_until(&mut resumed_run, 4);
        assert_eq!(
            parameter_values(&straight_run.student),
            parameter_values(&resumed_run.student)
        );
        assert_eq!(
            parameter_values(&straight_run.auxiliary),
            parameter_values(&resumed_run.auxiliary)
        );
        // The resumed log keeps rows 1-2 and continues; row 3 of the interrupted run is gone.
        let csv = std::fs::read_to_string(dir.path().join("half.csv")).unwrap();
        let steps: Vec<&str> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(steps, vec!["1", "2", "3", "4"]);
        assert_eq!(resumed_run.history().len(), 4);
        // A finished run cannot be resumed.
        let mut again = half.clone();
        again.artifacts.resume = Some(half.artifacts.output.clone());
        assert!(Distiller::new(&teacher, again).is_err());
    }
}
