//! Checkpoints: weights as SafeTensors (`X.safetensors`), the configuration and training state
//! as a JSON sidecar next to it (`X.json`), and for `--resume` the Adam state as burnpack
//! (`X.optim.bpk`). Adam keys its state by parameter id, which SafeTensors does not store, so
//! the sidecar lists the ids in module visiting order and resuming restores them.

use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

use super::config::ModelConfig;
use super::network::DiffusionNetwork;
use super::sampler::GuidanceInterval;

/// A model read from its weights file and the sidecar beside it (`X.safetensors`, `X.json`),
/// or from bytes compiled into the binary. The teacher or student, the refiner and the
/// occupancy network load the same way.
pub trait Loadable: Sized {
    /// `weights`, already read from `path`, with the sidecar beside `path` (so that the bytes
    /// a caller hashes are the bytes loaded).
    fn from_file_bytes(path: &Path, weights: &[u8]) -> Result<Self>;

    /// From bytes (a model embedded with `include_bytes!`).
    fn from_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self>;

    /// Reads `X.safetensors` and its `X.json` sidecar.
    fn load(path: &Path) -> Result<Self> {
        let bytes = crate::input::read(path, crate::input::MAX_MODEL_BYTES, "weights file")?;
        Self::from_file_bytes(path, &bytes)
    }
}

/// Tag written into every sidecar, so a wrong JSON file fails with a clear message.
pub const SIDECAR_FORMAT: &str = "lidar-mcap-diffusion/1";

/// What a checkpoint's network is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelRole {
    /// Trained with the denoising loss; sampled with many steps.
    #[default]
    Teacher,
    /// Distilled for few-step sampling.
    Student,
}

impl ModelRole {
    /// The role as the sidecar and the completion metadata spell it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Teacher => "teacher",
            Self::Student => "student",
        }
    }

    /// Sampling steps when the user names none: LiDiff's 50 for a teacher, ScoreLiDAR's 8 for
    /// a student.
    pub fn default_steps(self) -> usize {
        match self {
            Self::Teacher => 50,
            Self::Student => 8,
        }
    }

    /// Classifier-free guidance weight when the user names none, for a network of this role
    /// distilled against a teacher guided with `teacher_cfg` (the sidecar's record; `None`
    /// for a teacher and for students that predate it).
    ///
    /// - A teacher samples at LiDiff's w = 4.
    /// - A student distilled from the guided score `ε_u + W (ε_c − ε_u)` with W ≠ 1 carries
    ///   the guidance in its conditional branch, so it samples with w = 1: one forward a step.
    /// - A student distilled from the unguided teacher still gains from its unconditional
    ///   branch (the teacher's, untouched by distillation): on validation scans w = 2 beat
    ///   w = 1, 3 and 4 (docs/model.md, "The distilled student"), within the paper's 2.0-3.5.
    pub fn default_cfg(self, teacher_cfg: Option<f32>) -> f32 {
        match (self, teacher_cfg) {
            (Self::Teacher, _) => 4.0,
            (Self::Student, Some(w)) if w != 1.0 => 1.0,
            (Self::Student, _) => 2.0,
        }
    }
}

/// Where training stopped, for `--resume`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingState {
    /// Optimiser steps completed.
    pub step: usize,
    /// Steps the run was asked for.
    pub total_steps: usize,
    pub seed: u64,
    pub learning_rate: f64,
    pub warmup_steps: usize,
    /// Mean loss of the last logged window.
    pub recent_loss: f64,
    /// Wall-clock seconds spent training so far (all runs).
    pub seconds: f64,
    /// File name of the optimiser state next to the weights (none for inference-only files).
    pub optimizer: Option<String>,
    /// Parameter ids in module visiting order, to reattach the optimiser state.
    pub param_ids: Vec<u64>,
}

/// The JSON sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    pub format: String,
    pub role: ModelRole,
    pub config: ModelConfig,
    #[serde(default)]
    pub training: Option<TrainingState>,
    /// For a student, the guidance weight W of the teacher score it was distilled from
    /// (`distill --teacher-cfg`); it sets the student's default guidance
    /// ([`ModelRole::default_cfg`]). Absent in teachers and in students that predate it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher_cfg: Option<f32>,
    /// The timesteps this network is guided at when the user names none, chosen on validation
    /// drives (docs/model.md); absent means every step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guidance_interval: Option<GuidanceInterval>,
    /// The sampling steps and the diffusion samples per scan `complete` uses when the user
    /// names none, chosen with the interval on validation drives; absent means the role's
    /// steps ([`ModelRole::default_steps`]) and one sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub default_steps: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub default_samples: Option<usize>,
}

impl Sidecar {
    /// A teacher's sidecar: `config` and the training state, no sampling defaults.
    pub fn teacher(config: ModelConfig, training: Option<TrainingState>) -> Self {
        Self {
            format: SIDECAR_FORMAT.to_string(),
            role: ModelRole::Teacher,
            config,
            training,
            teacher_cfg: None,
            guidance_interval: None,
            default_steps: None,
            default_samples: None,
        }
    }

    /// The guidance weight this network samples with when the user names none.
    pub fn default_cfg(&self) -> f32 {
        self.role.default_cfg(self.teacher_cfg)
    }

    /// The sampling steps when the user names none.
    pub fn default_steps(&self) -> usize {
        self.default_steps.unwrap_or(self.role.default_steps())
    }

    /// Diffusion samples pooled per scan when the user names none.
    pub fn default_samples(&self) -> usize {
        self.default_samples.unwrap_or(1)
    }

    /// The timesteps guided when the user names none.
    pub fn default_guidance_interval(&self) -> GuidanceInterval {
        self.guidance_interval.unwrap_or(GuidanceInterval::ALL)
    }
}

impl Sidecar {
    pub fn parse(json: &str, path: &Path) -> Result<Self> {
        let sidecar: Sidecar = serde_json::from_str(json)
            .map_err(|e| Error::format(path, format!("model sidecar: {e}")))?;
        if sidecar.format != SIDECAR_FORMAT {
            return Err(Error::format(
                path,
                format!(
                    "model sidecar format {:?}, expected {SIDECAR_FORMAT:?}",
                    sidecar.format
                ),
            ));
        }
        sidecar.config.validate()?;
        sidecar.check_sampling_defaults(path)?;
        Ok(sidecar)
    }

    /// The sampling defaults take the values `complete` would accept for them on the command
    /// line: a sidecar is edited by hand as often as it is written by a run.
    fn check_sampling_defaults(&self, path: &Path) -> Result<()> {
        let bad = |what: String| Err(Error::format(path, format!("model sidecar: {what}")));
        if let Some(GuidanceInterval { lo, hi }) = self.guidance_interval
            && lo > hi
        {
            return bad(format!(
                "guidance_interval {lo}..={hi} is empty (lo must be at most hi)"
            ));
        }
        if let Some(samples) = self.default_samples
            && !(1..=MAX_SAMPLES).contains(&samples)
        {
            return bad(format!(
                "default_samples {samples} is outside 1..={MAX_SAMPLES}"
            ));
        }
        if let Some(steps) = self.default_steps
            && let Err(e) = self.check_steps(steps)
        {
            return bad(format!(
                "default_steps {steps} is not a step count this {} samples with: {e}",
                self.role.name()
            ));
        }
        Ok(())
    }

    /// Whether this network samples with `steps` steps: a student with ScoreLiDAR's 1, 2, 4 or
    /// 8, any network with at least 1 and at most its diffusion steps.
    pub fn check_steps(&self, steps: usize) -> Result<()> {
        if steps == 0 {
            return Err(Error::invalid("sampling needs at least 1 step"));
        }
        if self.role == ModelRole::Student && ![1, 2, 4, 8].contains(&steps) {
            return Err(Error::invalid(format!(
                "a student model samples with 1, 2, 4 or 8 steps (the paper's schedules), not {steps}"
            )));
        }
        let diffusion_steps = self.config.diffusion_steps;
        if steps > diffusion_steps {
            return Err(Error::invalid(format!(
                "this model has {diffusion_steps} diffusion steps, so it samples with at most {diffusion_steps} steps, not {steps}"
            )));
        }
        Ok(())
    }
}

/// The most diffusion samples `complete --samples` pools per scan.
pub const MAX_SAMPLES: usize = 16;

/// `X.json` for `X.safetensors`.
pub fn sidecar_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// `X.optim.bpk` for `X.safetensors`.
pub fn optimizer_path(weights: &Path) -> PathBuf {
    weights.with_extension("optim.bpk")
}

/// SafeTensors bytes of a module's weights (a diffusion network or a refiner).
pub fn weights_to_bytes<M: Module>(module: &M) -> Result<Vec<u8>> {
    let mut store = SafetensorsStore::from_bytes(None);
    module
        .save_into(&mut store)
        .map_err(|e| Error::Model(format!("serialising weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| Error::Model(format!("serialising weights: {e}")))?;
    canonical_header(bytes)
}

/// The safetensors file with its JSON header's keys in sorted order. burn writes the
/// `__metadata__` map in hash order, which changes from one process to the next, so the same
/// weights gave different bytes; the tensors, their offsets and the data are untouched.
fn canonical_header(bytes: Vec<u8>) -> Result<Vec<u8>> {
    let malformed = || Error::Model("serialising weights: malformed safetensors header".into());
    let length = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .ok_or_else(malformed)? as usize;
    let header = bytes.get(8..8 + length).ok_or_else(malformed)?;
    // serde_json's map is ordered by key (no preserve_order feature), so this sorts every
    // object, the metadata's included.
    let header: serde_json::Value = serde_json::from_slice(header).map_err(|_| malformed())?;
    let mut json = serde_json::to_vec(&header).map_err(|_| malformed())?;
    // The data starts 8-byte aligned, as the format recommends.
    while (8 + json.len()) % 8 != 0 {
        json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + bytes.len() - 8 - length);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&bytes[8 + length..]);
    Ok(out)
}

/// Loads the weights of `bytes` into `module`, which must have exactly their shape.
pub fn load_weights<M: Module>(module: &mut M, bytes: &[u8], what: &str) -> Result<()> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes.to_vec()));
    let applied = module
        .load_from(&mut store)
        .map_err(|e| Error::Model(format!("loading weights: {e}")))?;
    if !applied.missing.is_empty() || !applied.errors.is_empty() {
        return Err(Error::Model(format!(
            "weights do not fit the {what} configuration: {} missing, {} errors (first: {:?})",
            applied.missing.len(),
            applied.errors.len(),
            applied.missing.first().map(|m| &m.0)
        )));
    }
    Ok(())
}

/// [`load_weights`] from the weights file `path` (a checkpoint to resume or start from); the
/// errors name the file.
pub fn load_weights_file<M: Module>(module: &mut M, path: &Path, what: &str) -> Result<()> {
    let bytes = crate::input::read(path, crate::input::MAX_MODEL_BYTES, "weights file")?;
    load_weights(module, &bytes, what).map_err(|e| Error::format(path, e.to_string()))
}

/// A network of `config`'s shape on `device` with the weights of `bytes`.
pub fn network_from_bytes(
    bytes: &[u8],
    config: &ModelConfig,
    device: &Device,
) -> Result<DiffusionNetwork> {
    let mut network = DiffusionNetwork::new(config, 0, device)?;
    load_weights(&mut network, bytes, config.preset.name())?;
    Ok(network)
}

/// Writes `bytes` to `path` through the crate's one atomic writer, so an interrupted save
/// never leaves a truncated checkpoint behind.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::atomic::write_file(path, bytes)
}

/// Saves weights and sidecar.
pub fn save(network: &DiffusionNetwork, sidecar: &Sidecar, weights: &Path) -> Result<()> {
    save_module(network, sidecar, weights)
}

/// Saves any module's weights and its JSON sidecar `X.json`.
pub fn save_module<M: Module, S: Serialize>(module: &M, sidecar: &S, weights: &Path) -> Result<()> {
    write_atomically(weights, &weights_to_bytes(module)?)?;
    let json =
        serde_json::to_string_pretty(sidecar).map_err(|e| Error::Model(format!("sidecar: {e}")))?;
    write_atomically(&sidecar_path(weights), json.as_bytes())
}

/// Reads a sidecar from disk.
pub fn read_sidecar(weights: &Path) -> Result<Sidecar> {
    let path = sidecar_path(weights);
    let json = crate::input::read_text(&path, "sidecar")?;
    Sidecar::parse(&json, &path)
}

/// Loads weights and sidecar onto `device`.
pub fn load(weights: &Path, device: &Device) -> Result<(DiffusionNetwork, Sidecar)> {
    let sidecar = read_sidecar(weights)?;
    let bytes = crate::input::read(weights, crate::input::MAX_MODEL_BYTES, "weights file")?;
    let network = network_from_bytes(&bytes, &sidecar.config, device)
        .map_err(|e| Error::format(weights, e.to_string()))?;
    Ok((network, sidecar))
}

struct IdCollector(Vec<u64>);

impl ModuleVisitor for IdCollector {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

/// Parameter ids in visiting order.
pub fn param_ids<M: Module>(module: &M) -> Vec<u64> {
    let mut collector = IdCollector(Vec::new());
    module.visit(&mut collector);
    collector.0
}

struct ValueCollector(Vec<f32>);

impl ModuleVisitor for ValueCollector {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Ok(values) = param.val().into_data().try_into_vec_as::<f32>() {
            self.0.extend(values);
        }
    }
}

/// Every parameter value in visiting order (to compare two networks).
pub fn parameter_values<M: Module>(module: &M) -> Vec<f32> {
    let mut collector = ValueCollector(Vec::new());
    module.visit(&mut collector);
    collector.0
}

struct IdAssigner<'a> {
    ids: &'a [u64],
    next: usize,
}

impl ModuleMapper for IdAssigner<'_> {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if let Some(&id) = self.ids.get(self.next) {
            param.id = ParamId::from(id);
        }
        self.next += 1;
        param
    }
}

/// Gives the module's parameters the ids of `ids` (visiting order), as saved by [`param_ids`].
pub fn assign_param_ids<M: Module>(module: M, ids: &[u64]) -> Result<M> {
    let count = param_ids(&module).len();
    if count != ids.len() {
        return Err(Error::Model(format!(
            "checkpoint lists {} parameter ids, the network has {count}",
            ids.len()
        )));
    }
    Ok(module.map(&mut IdAssigner { ids, next: 0 }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped student's sidecar with `edit` applied, parsed.
    fn student_with(edit: impl FnOnce(&mut serde_json::Value)) -> Result<Sidecar> {
        let mut json: serde_json::Value =
            serde_json::from_str(include_str!("../../models/lite-student.json")).unwrap();
        edit(&mut json);
        Sidecar::parse(&json.to_string(), Path::new("student.json"))
    }

    /// burn writes the header's metadata in hash order, which differs between maps: the same
    /// weights serialised again must give the same bytes, and load back.
    #[test]
    fn the_same_weights_give_the_same_bytes() {
        use crate::model::Preset;
        use crate::model::refine::{RefinerConfig, RefinerNetwork};
        let config = RefinerConfig::preset(Preset::Tiny);
        let device = Device::default();
        let network = RefinerNetwork::new(&config, 3, &device).unwrap();
        let first = weights_to_bytes(&network).unwrap();
        for _ in 0..8 {
            assert_eq!(weights_to_bytes(&network).unwrap(), first);
        }
        let length = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&first[8..8 + length]).unwrap();
        assert!(
            header.starts_with(r#"{"__metadata__":{"format":"#),
            "{header}"
        );
        let mut loaded = RefinerNetwork::new(&config, 4, &device).unwrap();
        load_weights(&mut loaded, &first, "tiny").unwrap();
        assert_eq!(weights_to_bytes(&loaded).unwrap(), first);
    }

    #[test]
    fn sampling_defaults_are_read_and_checked() {
        let shipped = student_with(|_| {}).unwrap();
        assert_eq!((shipped.default_steps(), shipped.default_samples()), (4, 2));
        assert_eq!(
            shipped.default_guidance_interval(),
            GuidanceInterval { lo: 0, hi: 375 }
        );
        // Without the keys: the role's steps, one sample, every step guided.
        let bare = student_with(|j| {
            for key in ["default_steps", "default_samples", "guidance_interval"] {
                j.as_object_mut().unwrap().remove(key);
            }
        })
        .unwrap();
        assert_eq!((bare.default_steps(), bare.default_samples()), (8, 1));
        assert_eq!(bare.default_guidance_interval(), GuidanceInterval::ALL);
        for (key, value, says) in [
            (
                "guidance_interval",
                serde_json::json!({"lo": 900, "hi": 5}),
                "is empty",
            ),
            ("default_samples", serde_json::json!(0), "outside 1..=16"),
            ("default_samples", serde_json::json!(17), "outside 1..=16"),
            ("default_steps", serde_json::json!(3), "not a step count"),
            ("default_steps", serde_json::json!(0), "not a step count"),
        ] {
            let err = student_with(|j| j[key] = value.clone())
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(says) && err.contains("student.json"),
                "{key}: {err}"
            );
        }
    }
}
