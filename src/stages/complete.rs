//! `complete`: copies every input record and adds, per scan, the completed scene on
//! `/completion/points` (same frame and timestamp as the scan, coloured by height so rerun shows
//! it) and a `lidar-mcap.completion` metadata record. One scan in flight at a time.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use foxglove::messages::PointCloud;
use sha2::{Digest, Sha256};

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::pointcloud::decode_cloud;
use crate::mcap_io::topics::{
    COMPLETION_METADATA, COMPLETION_POINTS, LIDAR_FRAME, POINT_CLOUD_SCHEMA, SCAN_POINTS,
};
use crate::mcap_io::{Coloring, InputEvent, McapOptions, encode_cloud};
use crate::model::{CompletionModel, ModelRole, SampleOptions, Solver, evenly_spaced_timesteps};
use crate::stages::copy::{StageOutput, for_each_event};

mod default_model {
    include!(concat!(env!("OUT_DIR"), "/default_model.rs"));
}

/// A model with the name and hash recorded in the output.
pub struct NamedModel {
    pub name: String,
    /// sha256 of the weights, hex.
    pub sha256: String,
    pub model: CompletionModel,
}

impl NamedModel {
    /// The model compiled into this binary, if any.
    pub fn embedded() -> Result<Option<Self>> {
        let Some((name, weights, sidecar)) = default_model::DEFAULT_MODEL else {
            return Ok(None);
        };
        Ok(Some(Self {
            name: format!("{name} (embedded)"),
            sha256: hex_sha256(weights),
            model: CompletionModel::from_bytes(weights, sidecar)?,
        }))
    }

    /// The name of the embedded model, without loading it.
    pub fn embedded_name() -> Option<&'static str> {
        default_model::DEFAULT_MODEL.map(|(name, _, _)| name)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Ok(Self {
            name: path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("model")
                .to_string(),
            sha256: hex_sha256(&bytes),
            model: CompletionModel::load(path)?,
        })
    }
}

fn hex_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The timesteps for `steps` sampling steps: ScoreLiDAR's lists for a student (linspace from 999:
/// 8 → 999, 874, …, 125), the same even spacing for a teacher at any count.
pub fn timesteps_for(model: &CompletionModel, steps: usize) -> Result<Vec<usize>> {
    if steps == 0 {
        return Err(Error::invalid("--steps must be at least 1"));
    }
    if model.role() == ModelRole::Student && ![1, 2, 4, 8].contains(&steps) {
        return Err(Error::invalid(format!(
            "a student model samples with 1, 2, 4 or 8 steps (the paper's schedules), not {steps}"
        )));
    }
    Ok(evenly_spaced_timesteps(
        model.config().diffusion_steps,
        steps,
    ))
}

/// Options of the stage.
#[derive(Debug, Clone)]
pub struct CompleteOptions {
    pub topic: String,
    pub steps: usize,
    pub cfg_weight: f32,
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
            steps: 8,
            cfg_weight: 2.0,
            seed: 0,
            solver: Solver::DpmSolverPp2MSde,
            limit: None,
            record_timing: false,
            mcap: McapOptions::default(),
        }
    }
}

/// What the stage did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CompleteSummary {
    pub scans: usize,
    pub seconds_per_scan_median: f64,
    pub seconds: f64,
    pub output_bytes: u64,
}

pub fn run_complete(
    input: &Path,
    output: &Path,
    model: &NamedModel,
    options: &CompleteOptions,
    on_scan: &mut dyn FnMut(usize, f64),
) -> Result<CompleteSummary> {
    let start = Instant::now();
    let timesteps = timesteps_for(&model.model, options.steps)?;
    let mut out = StageOutput::create(input, output, &options.mcap)?;
    let channel = out.add_foxglove_channel::<PointCloud>(COMPLETION_POINTS)?;
    let mut scans = 0usize;
    let mut seen_topic = false;
    let mut per_scan = Vec::new();
    for_each_event(input, |event| {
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
        if ch.schema_name() != POINT_CLOUD_SCHEMA || ch.message_encoding != "protobuf" {
            return Err(Error::invalid(format!(
                "{}: schema {:?} ({}) is not a protobuf foxglove.PointCloud",
                ch.topic,
                ch.schema_name(),
                ch.message_encoding
            )));
        }
        let t0 = Instant::now();
        let scan = decode_cloud(data, &format!("{} message {scans}", ch.topic))?;
        let sample = SampleOptions {
            timesteps: timesteps.clone(),
            cfg_weight: options.cfg_weight,
            seed: options.seed.wrapping_add(scans as u64),
            solver: options.solver,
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
        let msg = encode_cloud(
            &Cloud::from_points(completed),
            frame,
            scan.timestamp_nanos,
            Coloring::Height {
                min: -3.0,
                max: 4.0,
            },
        );
        out.write_proto(channel, scans as u32, header.log_time, &msg)?;
        let secs = t0.elapsed().as_secs_f64();
        per_scan.push(secs);
        scans += 1;
        on_scan(scans, secs);
        Ok(())
    })?;
    if !seen_topic {
        return Err(Error::invalid(format!(
            "{}: no messages on {} (choose the scan topic with --topic)",
            input.display(),
            options.topic
        )));
    }
    let median = crate::bench::median(&per_scan);
    let config = model.model.config();
    let mut meta = BTreeMap::new();
    meta.insert("model".into(), model.name.clone());
    meta.insert("model_sha256".into(), model.sha256.clone());
    meta.insert(
        "role".into(),
        format!("{:?}", model.model.role()).to_lowercase(),
    );
    meta.insert("preset".into(), config.preset.clone());
    meta.insert("steps".into(), options.steps.to_string());
    meta.insert(
        "timesteps".into(),
        timesteps
            .iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join(","),
    );
    meta.insert("cfg_weight".into(), options.cfg_weight.to_string());
    meta.insert("solver".into(), format!("{:?}", options.solver));
    meta.insert("seed".into(), options.seed.to_string());
    meta.insert("scan_points".into(), config.scan_points.to_string());
    meta.insert("scene_points".into(), config.scene_points.to_string());
    meta.insert("scans".into(), scans.to_string());
    if options.record_timing {
        meta.insert("seconds_per_scan_median".into(), format!("{median:.3}"));
        meta.insert(
            "seconds_total".into(),
            format!("{:.3}", start.elapsed().as_secs_f64()),
        );
    }
    meta.insert(
        "tool_version".into(),
        format!("lidar-mcap {}", env!("CARGO_PKG_VERSION")),
    );
    out.write_metadata(COMPLETION_METADATA, meta)?;
    let output_bytes = out.finish()?;
    Ok(CompleteSummary {
        scans,
        seconds_per_scan_median: median,
        seconds: start.elapsed().as_secs_f64(),
        output_bytes,
    })
}
