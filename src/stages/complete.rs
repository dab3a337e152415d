//! `complete`: copies every input record and adds, per scan, the completed scene on
//! `/completion/points` (same frame and timestamp as the scan, coloured by height so rerun shows
//! it) and a `lidar-mcap.completion` metadata record. With a refiner, `/completion/points` is the
//! refined scene and `/completion/coarse` the diffusion model's output before refinement. One
//! scan in flight at a time.

use std::path::Path;
use std::time::Instant;

use foxglove::messages::PointCloud;
use sha2::{Digest, Sha256};

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::pointcloud::{check_point_cloud_channel, decode_cloud};
use crate::mcap_io::records::{CommaList, CompletionRecord, Decimals};
use crate::mcap_io::topics::{
    COMPLETION_COARSE_POINTS, COMPLETION_POINTS, LIDAR_FRAME, SCAN_POINTS,
};
use crate::mcap_io::{Coloring, InputEvent, McapOptions, encode_cloud};
use crate::model::{CompletionModel, RefinerModel, SampleOptions, Solver};
use crate::stages::StageInput;

mod default_model {
    include!(concat!(env!("OUT_DIR"), "/default_model.rs"));
}

/// A network that can be loaded from a file or from embedded bytes.
pub trait Loadable: Sized {
    fn load_path(path: &Path) -> Result<Self>;
    fn load_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self>;
}

impl Loadable for CompletionModel {
    fn load_path(path: &Path) -> Result<Self> {
        CompletionModel::load(path)
    }
    fn load_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self> {
        CompletionModel::from_bytes(weights, sidecar_json)
    }
}

impl Loadable for RefinerModel {
    fn load_path(path: &Path) -> Result<Self> {
        RefinerModel::load(path)
    }
    fn load_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self> {
        RefinerModel::from_bytes(weights, sidecar_json)
    }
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
            model: M::load_bytes(weights, sidecar)?,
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
            model: M::load_path(path)?,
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

fn hex_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Options of the stage.
#[derive(Debug, Clone)]
pub struct CompleteOptions {
    pub topic: String,
    /// Sampling steps; `None`: the model role's default.
    pub steps: Option<usize>,
    /// Guidance weight; `None`: the model role's default.
    pub cfg_weight: Option<f32>,
    pub seed: u64,
    pub solver: Solver,
    /// Complete only the first N scans (the rest are still copied); `None` completes all.
    pub limit: Option<usize>,
    /// Write wall-clock timing into the metadata. Off by default: the same input and seed must
    /// give byte-identical files, and timings differ from run to run.
    pub record_timing: bool,
    pub mcap: McapOptions,
}

impl Default for CompleteOptions {
    fn default() -> Self {
        Self {
            topic: SCAN_POINTS.to_string(),
            steps: None,
            cfg_weight: None,
            seed: 0,
            solver: Solver::DpmSolverPp2MSde,
            limit: None,
            record_timing: false,
            mcap: McapOptions::default(),
        }
    }
}

/// Reported after every completed scan.
#[derive(Debug, Clone, Copy)]
pub struct ScanProgress {
    /// Scans completed so far.
    pub done: usize,
    /// Scans on the topic according to the input's summary (0 if unknown).
    pub total: usize,
    /// Wall-clock seconds of this scan.
    pub seconds: f64,
}

/// What the stage did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CompleteSummary {
    pub scans: usize,
    /// The sampling steps and guidance weight used (the role's defaults where not given).
    pub steps: usize,
    pub cfg_weight: f32,
    pub seconds_per_scan_median: f64,
    pub seconds: f64,
    pub output_bytes: u64,
}

/// Completes every scan of `input` with `model` and, when given, refines each completion with
/// `refiner`.
pub fn run_complete(
    input: &Path,
    output: &Path,
    model: &NamedModel,
    refiner: Option<&NamedRefiner>,
    options: &CompleteOptions,
    on_scan: &mut dyn FnMut(ScanProgress),
) -> Result<CompleteSummary> {
    if options.limit == Some(0) {
        return Err(Error::invalid(
            "--limit 0 completes nothing; give at least 1 (or leave it out for every scan)",
        ));
    }
    let start = Instant::now();
    let sampling = model.model.sample_options(
        options.steps,
        options.cfg_weight,
        options.seed,
        options.solver,
    )?;
    let steps = sampling.timesteps.len();
    // The input is opened twice: once here for its summary (new ids above the input's, the scan
    // count), once for the streaming pass.
    let input = StageInput::open(input)?;
    let mut total = input.messages_on(&options.topic);
    if let Some(limit) = options.limit {
        total = total.min(limit);
    }
    let mut out = input.output(
        output,
        &options.mcap,
        &[COMPLETION_POINTS, COMPLETION_COARSE_POINTS],
    )?;
    let channel = out.add_foxglove_channel::<PointCloud>(COMPLETION_POINTS)?;
    // The refiner with the channel its coarse input goes to.
    let refining = match refiner {
        Some(r) => Some((
            r,
            out.add_foxglove_channel::<PointCloud>(COMPLETION_COARSE_POINTS)?,
        )),
        None => None,
    };
    let mut scans = 0usize;
    let mut seen_topic = false;
    let mut per_scan = Vec::new();
    let mut refine_seconds = Vec::new();
    input.stream(|event| {
        out.copy(&event)?;
        let InputEvent::Message {
            channel: ch,
            header,
            data,
        } = &event
        else {
            return Ok(());
        };
        if ch.topic != options.topic {
            return Ok(());
        }
        seen_topic = true;
        if options.limit.is_some_and(|n| scans >= n) {
            return Ok(());
        }
        check_point_cloud_channel(ch)?;
        let t0 = Instant::now();
        let scan = decode_cloud(data, &format!("{} message {scans}", ch.topic))?;
        let sample = SampleOptions {
            seed: options.seed.wrapping_add(scans as u64),
            ..sampling.clone()
        };
        let completed = model
            .model
            .complete(&scan.cloud.points, &sample)
            .map_err(|e| {
                Error::invalid(format!(
                    "{} message {scans} at {} ns: {e}",
                    ch.topic, scan.timestamp_nanos
                ))
            })?;
        let frame = if scan.frame_id.is_empty() {
            LIDAR_FRAME
        } else {
            &scan.frame_id
        };
        let encode = |points: Vec<crate::geometry::Point>| {
            encode_cloud(
                &Cloud::from_points(points),
                frame,
                scan.timestamp_nanos,
                Coloring::Height {
                    min: -3.0,
                    max: 4.0,
                },
            )
        };
        let completed = match refining {
            Some((refiner, coarse_channel)) => {
                let t_refine = Instant::now();
                let refined = refiner
                    .model
                    .refine(&completed, &scan.cloud.points)
                    .map_err(|e| {
                        Error::invalid(format!(
                            "{} message {scans} at {} ns: refining: {e}",
                            ch.topic, scan.timestamp_nanos
                        ))
                    })?;
                refine_seconds.push(t_refine.elapsed().as_secs_f64());
                out.write_proto(
                    coarse_channel,
                    scans as u32,
                    header.log_time,
                    &encode(completed),
                )?;
                refined
            }
            None => completed,
        };
        out.write_proto(channel, scans as u32, header.log_time, &encode(completed))?;
        let secs = t0.elapsed().as_secs_f64();
        per_scan.push(secs);
        scans += 1;
        on_scan(ScanProgress {
            done: scans,
            total,
            seconds: secs,
        });
        Ok(())
    })?;
    if !seen_topic {
        return Err(Error::invalid(format!(
            "{}: no messages on {} (choose the scan topic with --topic)",
            input.path().display(),
            options.topic
        )));
    }
    let median = crate::bench::median(&per_scan);
    let config = model.model.config();
    let refiner_config = refiner.map(|r| r.model.config());
    let timing = |seconds: f64| options.record_timing.then_some(Decimals(seconds));
    out.write_record(&CompletionRecord {
        model: model.name.clone(),
        model_sha256: model.sha256.clone(),
        role: model.model.role().name().into(),
        preset: config.preset.to_string(),
        steps,
        timesteps: CommaList(sampling.timesteps.clone()),
        cfg_weight: sampling.cfg_weight,
        solver: format!("{:?}", options.solver),
        seed: options.seed,
        scan_points: config.scan_points,
        scene_points: config.scene_points,
        scans,
        refiner: refiner.map(|r| r.name.clone()),
        refiner_sha256: refiner.map(|r| r.sha256.clone()),
        refiner_preset: refiner_config.map(|c| c.preset.to_string()),
        upsampling: refiner_config.map(|c| c.upsampling),
        coarse_topic: refiner.map(|_| COMPLETION_COARSE_POINTS.into()),
        seconds_per_scan_median: timing(median),
        refine_seconds_per_scan_median: refiner
            .and_then(|_| timing(crate::bench::median(&refine_seconds))),
        seconds_total: timing(start.elapsed().as_secs_f64()),
    })?;
    let output_bytes = out.finish()?;
    Ok(CompleteSummary {
        scans,
        steps,
        cfg_weight: sampling.cfg_weight,
        seconds_per_scan_median: median,
        seconds: start.elapsed().as_secs_f64(),
        output_bytes,
    })
}
