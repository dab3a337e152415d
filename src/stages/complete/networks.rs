//! The networks of a completion: loading them (from a file or embedded in the binary) with the
//! name and hash the output records, and choosing which of them a run uses.

use std::path::Path;

use crate::error::{Error, Result};
use crate::input::hex_sha256;
use crate::model::Loadable;
use crate::model::occupancy::{FillSettings, OccupancyModel};
use crate::model::pipeline::OccupancyStage;
use crate::model::{CompletionModel, RefinerInput, RefinerModel, SampleOptions, sample_count};

use super::CompleteOptions;

mod default_model {
    include!(concat!(env!("OUT_DIR"), "/default_model.rs"));
}

/// A network with the name and hash recorded in the output.
pub struct Named<M> {
    pub name: String,
    /// sha256 of the weights, hex.
    pub sha256: String,
    pub model: M,
}

/// The diffusion model (teacher or student) of a completion.
pub type NamedModel = Named<CompletionModel>;
/// The refiner of a completion.
pub type NamedRefiner = Named<RefinerModel>;
/// The occupancy network of a completion.
pub type NamedOccupancy = Named<OccupancyModel>;

/// (name, weights, sidecar JSON) of a network compiled into this binary.
type Embedded = Option<(&'static str, &'static [u8], &'static str)>;

impl<M: Loadable> Named<M> {
    fn from_embedded(embedded: Embedded) -> Result<Option<Self>> {
        let Some((name, weights, sidecar)) = embedded else {
            return Ok(None);
        };
        Ok(Some(Self {
            name: format!("{name} (embedded)"),
            sha256: hex_sha256(weights),
            model: M::from_bytes(weights, sidecar)?,
        }))
    }

    pub fn load(path: &Path) -> Result<Self> {
        let bytes = crate::input::read(path, crate::input::MAX_MODEL_BYTES, "weights file")?;
        Ok(Self {
            name: path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("model")
                .to_string(),
            sha256: hex_sha256(&bytes),
            model: M::from_file_bytes(path, &bytes)?,
        })
    }
}

impl Named<CompletionModel> {
    /// The diffusion model compiled into this binary, if any.
    pub fn embedded() -> Result<Option<Self>> {
        Self::from_embedded(default_model::DEFAULT_MODEL)
    }

    /// The name of the embedded model, without loading it.
    pub fn embedded_name() -> Option<&'static str> {
        default_model::DEFAULT_MODEL.map(|(name, _, _)| name)
    }
}

impl Named<RefinerModel> {
    /// The refiner compiled into this binary, if any.
    pub fn embedded() -> Result<Option<Self>> {
        Self::from_embedded(default_model::DEFAULT_REFINER)
    }
}

impl Named<OccupancyModel> {
    /// The occupancy network compiled into this binary, if any.
    pub fn embedded() -> Result<Option<Self>> {
        Self::from_embedded(default_model::DEFAULT_OCCUPANCY)
    }
}

impl Networks<'_> {
    /// The occupancy stage as the pipeline takes it.
    pub(super) fn occupancy_stage(&self) -> Option<OccupancyStage<'_>> {
        self.occupancy.map(|(named, fill)| OccupancyStage {
            model: &named.model,
            fill,
        })
    }
}

/// The networks a run uses and how the diffusion samples: settled once, since every scan
/// samples the same way (only the seed follows the scan's index).
pub(super) struct Networks<'a> {
    /// `None` without diffusion: the refiner alone runs, on the scan's points.
    pub(super) model: Option<&'a NamedModel>,
    pub(super) refiner: Option<&'a NamedRefiner>,
    /// The occupancy stage and its fill, where it runs ([`OccupancyStage::runs_with`]).
    pub(super) occupancy: Option<(&'a NamedOccupancy, FillSettings)>,
    pub(super) sampling: SampleOptions,
    /// Diffusion samples pooled per scan (`--samples`, or the model's default).
    pub(super) samples: usize,
    /// The range the scans are cropped to, which the map of `--accumulate` covers.
    pub(super) max_range: f32,
}

impl<'a> Networks<'a> {
    /// Without diffusion the refiner is all there is, so it is required and the diffusion
    /// model (and its sampling defaults) is ignored; with diffusion the model is required.
    pub(super) fn choose(
        model: Option<&'a NamedModel>,
        refiner: Option<&'a NamedRefiner>,
        occupancy: Option<(&'a NamedOccupancy, FillSettings)>,
        options: &CompleteOptions,
    ) -> Result<Self> {
        if !options.refiner_input.uses_diffusion() && refiner.is_none() {
            return Err(Error::invalid("--no-diffusion needs a refiner"));
        }
        let diffusion = options.refiner_input.uses_diffusion() || refiner.is_none();
        let model = if diffusion {
            Some(model.ok_or_else(|| Error::invalid("no diffusion model to complete with"))?)
        } else {
            None
        };
        let sampling = match model {
            Some(m) => m.model.sample_options(
                options.steps,
                options.cfg_weight,
                options.guidance_interval,
                options.seed,
                options.solver,
            )?,
            None => SampleOptions::without_diffusion(options.seed, options.solver),
        };
        let max_range = match (model, refiner) {
            (Some(m), _) => m.model.config().max_range,
            (None, Some(r)) => r.model.config().max_range,
            (None, None) => unreachable!("checked above"),
        };
        let samples = sample_count(model.map(|m| &m.model), options.samples);
        // Checked once here, so a bad --agreement fails before the output is begun.
        if let (
            RefinerInput::Anchored {
                agreement: Some(agreement),
                ..
            },
            Some(_),
        ) = (options.refiner_input, refiner)
        {
            agreement.check(samples)?;
        }
        if let Some((_, fill)) = occupancy {
            fill.validate()?;
        }
        Ok(Self {
            model,
            refiner,
            occupancy: occupancy
                .filter(|_| OccupancyStage::runs_with(model.is_some(), refiner.is_some())),
            sampling,
            samples,
            max_range,
        })
    }
}
