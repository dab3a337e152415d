//! `complete`: copies every input record and adds, per scan, the completed scene on
//! `/completion/points` (same frame and timestamp as the scan, coloured by height so rerun shows
//! it) and a `lidar-mcap.completion` metadata record. With a refiner, `/completion/points` is the
//! refined scene and `/completion/coarse` the diffusion model's output before refinement. One
//! scan in flight at a time.

use std::path::Path;
use std::time::Instant;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::input::hex_sha256;
use crate::mcap_io::pairing::RepeatedStamps;
use crate::mcap_io::records::{CommaList, CompletionRecord, Decimals};
use crate::mcap_io::topics::{
    COMPLETION_COARSE_POINTS, COMPLETION_MAP_POINTS, COMPLETION_POINTS, LIDAR_FRAME, SCAN_POINTS,
};
use crate::mcap_io::{
    CloudEncoding, Coloring, DecodedCloud, InputEvent, McapOptions, decode_message,
};
use crate::model::{
    CompletionModel, DEFAULT_FILL_DISTANCE, RefinerInput, RefinerModel, SampleOptions, Solver,
    complete_scan,
};
use crate::stages::StageInput;
pub use crate::stages::accumulate::AccumulateOptions;
use crate::stages::accumulate::DriveMap;
use crate::stages::shard::{ScanRange, shard_record};

mod default_model {
    include!(concat!(env!("OUT_DIR"), "/default_model.rs"));
}

/// How completions are coloured: by height, so that rerun shows them (it colours points only
/// from red/green/blue fields).
const HEIGHT: Coloring = Coloring::Height {
    min: -3.0,
    max: 4.0,
};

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
    /// Complete only the scans with these indices on `topic` (`--scans A..B`; with `limit`,
    /// both apply). A scan's seed and its messages' sequence numbers come from its index, so
    /// completing a range gives the same messages as completing everything.
    pub scans: Option<ScanRange>,
    /// Write only the new channels and a `lidar-mcap.shard` record, no copy of the input: a
    /// shard for `merge`.
    pub new_channels_only: bool,
    /// Write wall-clock timing into the metadata. Off by default: the same input and seed must
    /// give byte-identical files, and timings differ from run to run.
    pub record_timing: bool,
    /// The encoding of the new cloud channels; `None`: the scans' own (protobuf when the
    /// input's summary does not say).
    pub output_encoding: Option<CloudEncoding>,
    /// Accumulate every completion, moved into the world frame, into one voxel map written on
    /// `/completion/map` at the end.
    pub accumulate: Option<AccumulateOptions>,
    /// The fixed frame of a ROS 2 log's tf2 tree (`None`: world, then map, then odom); used
    /// only to place completions for `accumulate`.
    pub world_frame: Option<String>,
    /// What the refiner is given (no effect without a refiner).
    pub refiner_input: RefinerInput,
    /// The refined scene also holds the scan's own (cropped) points, as measured.
    pub keep_scan: bool,
    pub mcap: McapOptions,
}

impl CompleteOptions {
    /// The scans to complete: `--scans` and `--limit` together.
    pub fn scan_range(&self) -> ScanRange {
        let range = self.scans.unwrap_or(ScanRange::ALL);
        match self.limit {
            Some(n) => ScanRange {
                end: Some(range.end.map_or(n, |end| end.min(n)).max(range.start)),
                ..range
            },
            None => range,
        }
    }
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
            scans: None,
            new_channels_only: false,
            record_timing: false,
            output_encoding: None,
            accumulate: None,
            world_frame: None,
            refiner_input: RefinerInput::Anchored {
                fill_distance: DEFAULT_FILL_DISTANCE,
            },
            keep_scan: true,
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
    /// Points of `/completion/map` (`accumulate` only).
    pub map_points: Option<usize>,
    /// Points dropped for a non-finite coordinate (ROS 2 clouds with `is_dense: false`).
    pub dropped_non_finite_points: u64,
}

/// Completes every scan of `input` with `model` and, when given, refines each completion with
/// `refiner`. Without diffusion (`options.refiner_input` is [`RefinerInput::Scan`]) `model` is
/// not used and may be `None`; the refiner is then required.
pub fn run_complete(
    input: &Path,
    output: &Path,
    model: Option<&NamedModel>,
    refiner: Option<&NamedRefiner>,
    options: &CompleteOptions,
    on_scan: &mut dyn FnMut(ScanProgress),
) -> Result<CompleteSummary> {
    if options.limit == Some(0) {
        return Err(Error::invalid(
            "--limit 0 completes nothing; give at least 1 (or leave it out for every scan)",
        ));
    }
    if options.new_channels_only && options.accumulate.is_some() {
        return Err(Error::invalid(
            "--accumulate needs every scan's completion; a shard (--new-channels-only) has only its own",
        ));
    }
    let start = Instant::now();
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
            options.seed,
            options.solver,
        )?,
        None => SampleOptions {
            timesteps: Vec::new(),
            cfg_weight: 1.0,
            seed: options.seed,
            solver: options.solver,
        },
    };
    let steps = sampling.timesteps.len();
    let max_range = match (model, refiner) {
        (Some(m), _) => m.model.config().max_range,
        (None, Some(r)) => r.model.config().max_range,
        (None, None) => unreachable!("checked above"),
    };
    // The input is opened twice: once here for its summary (new ids above the input's, the scan
    // count, the scans' encoding), once for the streaming pass; a third time for the tf2 tree
    // of a ROS 2 log when accumulating.
    let input = StageInput::open(input)?;
    let range = options.scan_range();
    let input_scans = input.messages_on(&options.topic);
    let total = range.len_of(input_scans);
    let encoding = options
        .output_encoding
        .or_else(|| input.cloud_encoding(&options.topic))
        .unwrap_or(CloudEncoding::Protobuf);
    let mut out = input.output(
        output,
        &options.mcap,
        &[
            COMPLETION_POINTS,
            COMPLETION_COARSE_POINTS,
            COMPLETION_MAP_POINTS,
        ],
    )?;
    let pass_through = !options.new_channels_only;
    // A shard reads only the chunks that hold its scans, where the summary says how many there
    // are (the shard record needs the count) and where they are (its chunk and message
    // indexes): N shards read the input about once between them, not (N + 1) / 2 times.
    let stop_early = !pass_through && input_scans > 0;
    let start_at = if stop_early {
        input.seek_to_scan(&options.topic, range.start)?
    } else {
        None
    };
    let channel = out.add_cloud_channel(COMPLETION_POINTS, encoding)?;
    // The channel the diffusion's coarse scene goes to, when it is refined.
    let coarse_channel = match (refiner, model) {
        (Some(_), Some(_)) => Some(out.add_cloud_channel(COMPLETION_COARSE_POINTS, encoding)?),
        _ => None,
    };
    // Accumulating needs each scan's pose: scans then come through the pairer, completed when
    // their pose is known; otherwise straight from their messages, and no pose is needed.
    let mut accumulating = match &options.accumulate {
        Some(acc) => {
            acc.config.validate()?;
            Some((
                input.scan_pairer(&options.topic, options.world_frame.as_deref())?,
                DriveMap::new(max_range),
                out.add_cloud_channel(COMPLETION_MAP_POINTS, encoding)?,
            ))
        }
        None => None,
    };
    // `index`: scans seen on the topic so far (the next one's index); `scans`: completed.
    let mut index = start_at.map_or(0, |(_, before)| before);
    let mut scans = 0usize;
    let mut seen_topic = false;
    let mut dropped = 0u64;
    let mut per_scan = Vec::new();
    let mut refine_seconds = Vec::new();
    // The scans a completion is paired with by stamp later (`eval`, `merge`) must be unique.
    let mut repeats = RepeatedStamps::default();
    input.stream_while(start_at.map(|(offset, _)| offset), |event| {
        if stop_early && range.is_past(index) {
            return Ok(false);
        }
        if pass_through {
            out.copy(&event)?;
        }
        let InputEvent::Message {
            channel: ch,
            header,
            data,
        } = &event
        else {
            return Ok(true);
        };
        let (header, scan, pose) = match accumulating.as_mut() {
            Some((pairer, ..)) => {
                seen_topic |= ch.topic == options.topic;
                let Some(posed) = pairer.offer(&event)? else {
                    return Ok(true);
                };
                let pose = (posed.world_from_lidar, posed.world_frame);
                let scan = DecodedCloud {
                    frame_id: posed.frame_id,
                    timestamp_nanos: posed.timestamp_nanos,
                    cloud: posed.cloud,
                    dropped_non_finite: 0,
                };
                (posed.header, scan, Some(pose))
            }
            None => {
                if ch.topic != options.topic {
                    return Ok(true);
                }
                seen_topic = true;
                if !range.contains(index) {
                    index += 1;
                    return Ok(true);
                }
                let scan = decode_message(ch, data, &format!("{} message {index}", ch.topic))?;
                repeats.check(&ch.topic, index as u64, scan.timestamp_nanos)?;
                dropped += scan.dropped_non_finite as u64;
                (*header, scan, None)
            }
        };
        let this = index;
        index += 1;
        if !range.contains(this) {
            return Ok(true);
        }
        let t0 = Instant::now();
        let sample = SampleOptions {
            seed: options.seed.wrapping_add(this as u64),
            ..sampling.clone()
        };
        let at = |e: Error| {
            Error::invalid(format!(
                "{} message {this} at {} ns: {e}",
                options.topic, scan.timestamp_nanos
            ))
        };
        let completion = complete_scan(
            model.map(|m| &m.model),
            refiner.map(|r| &r.model),
            &scan.cloud.points,
            &sample,
            options.refiner_input,
            options.keep_scan,
        )
        .map_err(at)?;
        let frame = if scan.frame_id.is_empty() {
            LIDAR_FRAME
        } else {
            &scan.frame_id
        };
        if refiner.is_some() {
            refine_seconds.push(completion.refine_seconds);
        }
        if let (Some(channel), Some(coarse)) = (coarse_channel, completion.coarse) {
            out.write_cloud(
                channel,
                this as u32,
                header.log_time,
                &Cloud::from_points(coarse),
                frame,
                scan.timestamp_nanos,
                HEIGHT,
            )?;
        }
        let completed = Cloud::from_points(completion.points);
        out.write_cloud(
            channel,
            this as u32,
            header.log_time,
            &completed,
            frame,
            scan.timestamp_nanos,
            HEIGHT,
        )?;
        if let (Some((_, drive, _)), Some((world_from_lidar, world)), Some(acc)) =
            (accumulating.as_mut(), pose, &options.accumulate)
        {
            drive.insert(
                &completed,
                &world_from_lidar,
                &world,
                scan.timestamp_nanos,
                &acc.config,
            );
        }
        let secs = t0.elapsed().as_secs_f64();
        per_scan.push(secs);
        scans += 1;
        on_scan(ScanProgress {
            done: scans,
            total,
            seconds: secs,
        });
        Ok(true)
    })?;
    if !seen_topic {
        return Err(Error::invalid(format!(
            "{}: no messages on {} (choose the scan topic with --topic)",
            input.path().display(),
            options.topic
        )));
    }
    let mut map_record = None;
    if let (Some((pairer, drive, map_channel)), Some(acc)) = (accumulating, &options.accumulate) {
        pairer.finish()?;
        dropped += pairer.dropped_non_finite();
        let (map, stamp, world) = drive
            .finish(acc)
            .ok_or_else(|| Error::invalid("--accumulate: no scan was completed"))?;
        for (i, cloud) in map.clouds(acc.max_points_per_message, false).enumerate() {
            out.write_cloud(map_channel, i as u32, stamp, &cloud, &world, stamp, HEIGHT)?;
        }
        map_record = Some((world, acc.config.voxel_size, map.len()));
    }
    // The scans on the topic: all were counted, unless the shard stopped early.
    let seen = if stop_early { input_scans } else { index };
    if scans == 0 {
        return Err(Error::invalid(format!(
            "--scans {range}: none of the {seen} scans on {} is in the range",
            options.topic
        )));
    }
    let median = crate::bench::median(&per_scan);
    let config = model.map(|m| m.model.config());
    let refiner_config = refiner.map(|r| r.model.config());
    let refiner_input = refiner.map(|_| options.refiner_input);
    let timing = |seconds: f64| options.record_timing.then_some(Decimals(seconds));
    out.write_record(&CompletionRecord {
        coarse_source: Some(if model.is_some() { "diffusion" } else { "scan" }.into()),
        model: model.map(|m| m.name.clone()),
        model_sha256: model.map(|m| m.sha256.clone()),
        role: model.map(|m| m.model.role().name().into()),
        preset: config.map(|c| c.preset.to_string()),
        steps: model.map(|_| steps),
        timesteps: model.map(|_| CommaList(sampling.timesteps.clone())),
        cfg_weight: model.map(|_| sampling.cfg_weight),
        solver: model.map(|_| format!("{:?}", options.solver)),
        seed: options.seed,
        scan_points: config.map(|c| c.scan_points),
        scene_points: config.map(|c| c.scene_points),
        scans,
        refiner: refiner.map(|r| r.name.clone()),
        refiner_sha256: refiner.map(|r| r.sha256.clone()),
        refiner_preset: refiner_config.map(|c| c.preset.to_string()),
        upsampling: refiner_config.map(|c| c.upsampling),
        coarse_topic: coarse_channel.map(|_| COMPLETION_COARSE_POINTS.into()),
        refiner_input: refiner_input.map(|i| i.name().into()),
        fill_distance: match refiner_input {
            Some(RefinerInput::Anchored { fill_distance }) => Some(fill_distance),
            _ => None,
        },
        includes_scan: refiner.map(|_| options.keep_scan),
        refiner_scan_points: match refiner_input {
            Some(RefinerInput::Diffusion) | None => None,
            Some(_) => refiner_config.map(|c| c.coarse_points),
        },
        seconds_per_scan_median: timing(median),
        refine_seconds_per_scan_median: refiner
            .and_then(|_| timing(crate::bench::median(&refine_seconds))),
        seconds_total: timing(start.elapsed().as_secs_f64()),
        map_topic: map_record.as_ref().map(|_| COMPLETION_MAP_POINTS.into()),
        world_frame: map_record.as_ref().map(|m| m.0.clone()),
        map_voxel_size: map_record.as_ref().map(|m| m.1),
        map_points: map_record.as_ref().map(|m| m.2),
        dropped_non_finite_points: (dropped > 0).then_some(dropped),
        scan_range: options.scans.map(|_| {
            let (start, end) = range.clamped(seen);
            format!("{start}..{end}")
        }),
    })?;
    if options.new_channels_only {
        out.write_record(&shard_record(
            "complete",
            input.path(),
            &options.topic,
            range,
            seen,
            scans,
        )?)?;
    }
    let output_bytes = out.finish()?;
    Ok(CompleteSummary {
        scans,
        steps,
        cfg_weight: sampling.cfg_weight,
        seconds_per_scan_median: median,
        seconds: start.elapsed().as_secs_f64(),
        output_bytes,
        map_points: map_record.map(|m| m.2),
        dropped_non_finite_points: dropped,
    })
}
