//! What a distillation run is told and what it records: [`DistillConfig`] (the paper's settings
//! by default), the per-iteration [`DistillLosses`] row, and the `X.distill.json` state that
//! `--resume` reads back.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::config::ModelConfig;
use crate::model::sampler::GuidanceInterval;

use crate::model::training::structural::{KeypointMode, KeypointSelection};
use crate::model::training::{Artifacts, LossRow, RunConfig, csv_field};

/// Tag of the distillation state file.
pub const DISTILL_FORMAT: &str = "lidar-mcap-distill/1";

/// Settings of one distillation run. [`DistillConfig::new`] gives the paper's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillConfig {
    /// Iterations, the SGD learning rate of the student and the auxiliary model (paper: 3e-5,
    /// constant: no warm-up), seed and checkpoint period.
    #[serde(flatten)]
    pub run: RunConfig,
    /// Guidance weight W of the teacher score the student learns, `ε_u + W (ε_c − ε_u)`
    /// (`--teacher-cfg`; 1: the conditional score, as the paper). With W ≠ 1 the guidance is
    /// distilled into the student, which then samples with w = 1: one forward a step.
    #[serde(default = "unguided")]
    pub teacher_cfg: f32,
    /// Guidance distillation instead of score distillation (`--guided-regression`): the
    /// student's conditional noise prediction regresses onto the frozen model's guided one,
    /// `ε_u + W (ε_c − ε_u)` with W = `teacher_cfg`, at noisy ground truth of the sampling
    /// timesteps (Meng et al. 2023, stage one). No auxiliary model, no structural loss. The
    /// frozen model may be a student: a guided few-step student becomes a guidance-free one.
    #[serde(default)]
    pub guided_regression: bool,
    /// With `guided_regression`, the timesteps W applies at (`--guidance-interval`); the target
    /// at the others is the frozen model's conditional prediction, as a student sampled with
    /// that interval runs them. `None`: every timestep.
    #[serde(default)]
    pub guidance_interval: Option<GuidanceInterval>,
    /// A student checkpoint to start from instead of the teacher (`--student-init`): a
    /// guidance-free student can start from an unguided one. The auxiliary model still
    /// starts as the teacher.
    #[serde(default)]
    pub student_init: Option<PathBuf>,
    /// `λ_scene` (paper: 0.5).
    pub scene_weight: f32,
    /// `λ_point` (paper: 0.01).
    pub point_weight: f32,
    /// `λ_coverage` of the coverage term, the scene-wise term's reverse direction
    /// ([`coverage_loss`](crate::model::training::structural::coverage_loss); not in the
    /// paper: 0, off). Part of the structural loss, so `--no-structural` turns it off too.
    #[serde(default)]
    pub coverage_weight: f32,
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
            teacher_cfg: 1.0,
            guided_regression: false,
            guidance_interval: None,
            student_init: None,
            scene_weight: 0.5,
            point_weight: 0.01,
            coverage_weight: 0.0,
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

    /// Whether the coverage term drives the student.
    pub fn uses_coverage(&self) -> bool {
        self.structural && self.coverage_weight != 0.0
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
        if self.guidance_interval.is_some() && !self.guided_regression {
            return Err(Error::invalid(
                "a guidance interval applies to guided regression only",
            ));
        }
        for (name, weight) in [
            ("teacher guidance", self.teacher_cfg),
            ("scene-wise", self.scene_weight),
            ("point-wise", self.point_weight),
            ("coverage", self.coverage_weight),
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

fn unguided() -> f32 {
    1.0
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
    /// `kl + λ_scene·scene_wise + λ_point·point_wise + λ_coverage·coverage` over the terms in
    /// use.
    pub total_student: f64,
    pub auxiliary_timestep: usize,
    pub student_timestep: usize,
    /// Key points of the point-wise term (0 when off).
    pub keypoints: usize,
    /// Wall-clock seconds of this iteration.
    pub seconds: f64,
    /// `--guided-regression`: mean squared difference from the guided target (the only term).
    pub guidance: Option<f64>,
    /// The coverage term's value; `None` when off (and in logs from before it existed).
    pub coverage: Option<f64>,
}

impl fmt::Display for DistillLosses {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(guidance) = self.guidance {
            return write!(
                f,
                "guidance {guidance:.4} at t = {} ({:.2} s)",
                self.student_timestep, self.seconds
            );
        }
        write!(
            f,
            "auxiliary {:.4} kl {:.3e} scene {:.4}",
            self.auxiliary, self.kl, self.scene_wise
        )?;
        if let Some(point) = self.point_wise {
            write!(f, " point {point:.4}")?;
        }
        if let Some(coverage) = self.coverage {
            write!(f, " coverage {coverage:.4}")?;
        }
        // With the structural terms off the total is the KL term alone, far below 1e-4.
        write!(
            f,
            " total {:.4e} ({:.2} s)",
            self.total_student, self.seconds
        )
    }
}

impl DistillLosses {
    /// The header of logs written before the `guidance` column (the shipped student's).
    pub const HEADER_V1: &'static str = "step,auxiliary,kl,scene_wise,point_wise,total_student,\
auxiliary_timestep,student_timestep,keypoints,seconds";
    /// The header of logs written before the `coverage` column.
    pub const HEADER_V2: &'static str = "step,auxiliary,kl,scene_wise,point_wise,total_student,\
auxiliary_timestep,student_timestep,keypoints,seconds,guidance";
}

impl LossRow for DistillLosses {
    const HEADER: &'static str = "step,auxiliary,kl,scene_wise,point_wise,total_student,\
auxiliary_timestep,student_timestep,keypoints,seconds,guidance,coverage";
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
        // A guidance-regression row has no score-distillation terms to draw.
        if self.guidance.is_some() {
            return vec![("guidance", self.guidance)];
        }
        vec![
            ("auxiliary", Some(self.auxiliary)),
            ("kl", Some(self.kl)),
            ("scene-wise", Some(self.scene_wise)),
            ("point-wise", self.point_wise),
            ("total student", Some(self.total_student)),
            ("guidance", self.guidance),
            ("coverage", self.coverage),
        ]
    }

    fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{:.4},{},{}",
            self.step,
            self.auxiliary,
            self.kl,
            self.scene_wise,
            self.point_wise.map(|v| v.to_string()).unwrap_or_default(),
            self.total_student,
            self.auxiliary_timestep,
            self.student_timestep,
            self.keypoints,
            self.seconds,
            self.guidance.map(|v| v.to_string()).unwrap_or_default(),
            self.coverage.map(|v| v.to_string()).unwrap_or_default()
        )
    }

    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self> {
        let fields: Vec<&str> = line.split(',').collect();
        // Logs written before `guidance` existed have 10 fields, before `coverage` 11.
        if !(10..=12).contains(&fields.len()) {
            return Err(Error::parse(
                path,
                line_number,
                format!("expected 12 fields, got {}", fields.len()),
            ));
        }
        let float = |i: usize, name: &str| csv_field::<f64>(&fields, i, name, path, line_number);
        let integer =
            |i: usize, name: &str| csv_field::<usize>(&fields, i, name, path, line_number);
        let optional = |i: usize, name: &str| match fields.get(i) {
            Some(field) if !field.is_empty() => float(i, name).map(Some),
            _ => Ok(None),
        };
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
            guidance: optional(10, "guidance")?,
            coverage: optional(11, "coverage")?,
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

/// Reads `X.distill.json` for the student `X.safetensors`.
pub fn read_state(weights: &Path) -> Result<DistillState> {
    let path = state_path(weights);
    let json = crate::input::read_text(&path, "distillation state")?;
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
