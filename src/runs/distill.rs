//! `distill`: ScoreLiDAR distillation as a stage. Reads scans with their ground truth from MCAP
//! files, runs one [`Distiller`] iteration per scan (batch 1, cycling over epochs), and optionally
//! writes a trace MCAP a user can watch in a viewer: the scan and ground truth of every traced
//! iteration, the student's one-step completion (`/distill/student_points`) every N iterations,
//! and every iteration's loss terms (`/distill/losses`, JSON, plottable in Foxglove).

use std::path::Path;

use foxglove::messages::PointCloud;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::topics::{
    DISTILL_LOSSES, DISTILL_STUDENT_POINTS, GROUND_TRUTH_POINTS, LIDAR_FRAME, SCAN_POINTS,
};
use crate::mcap_io::{Coloring, McapOptions, McapOutput, encode_cloud};
use crate::model::{DistillLosses, Distiller, TrainingPair};

/// JSON Schema of `/distill/losses`.
pub const LOSSES_JSON_SCHEMA: &str = include_str!("../../schemas/lidar-mcap.DistillLosses.json");

/// Trace timeline: one iteration every 100 ms from t = 0, so a viewer plays the run back.
const TRACE_PERIOD_NANOS: u64 = 100_000_000;

/// Where the trace goes and how often the student's completion is drawn.
pub struct TraceOptions<'a> {
    pub path: &'a Path,
    pub every: usize,
}

/// Runs the distillation loop over `pairs` until the configured step count.
pub fn run_distill(
    distiller: &mut Distiller,
    pairs: &[TrainingPair],
    trace: Option<TraceOptions<'_>>,
    on_step: &mut dyn FnMut(&DistillLosses),
) -> Result<()> {
    if pairs.is_empty() {
        return Err(Error::invalid(
            "distillation needs at least one scan / ground-truth pair",
        ));
    }
    let mut out = match &trace {
        Some(t) => {
            let mut o = McapOutput::create(t.path, &McapOptions::default())?;
            let scans = o.add_foxglove_channel::<PointCloud>(SCAN_POINTS)?;
            let gt = o.add_foxglove_channel::<PointCloud>(GROUND_TRUTH_POINTS)?;
            let student = o.add_foxglove_channel::<PointCloud>(DISTILL_STUDENT_POINTS)?;
            let losses = o.add_json_channel(
                DISTILL_LOSSES,
                "lidar-mcap.DistillLosses",
                LOSSES_JSON_SCHEMA,
            )?;
            Some((o, [scans, gt, student, losses], t.every.max(1)))
        }
        None => None,
    };
    while !distiller.is_finished() {
        let iteration = distiller.completed_steps();
        // The scan follows from the step count, so a resumed run continues on the right scan.
        let pair = &pairs[iteration % pairs.len()];
        let losses = distiller.step(&pair.scan, &pair.ground_truth)?;
        on_step(&losses);
        if let Some((o, [scans, gt, student, loss_channel], every)) = out.as_mut() {
            let time = iteration as u64 * TRACE_PERIOD_NANOS;
            let seq = iteration as u32;
            let json = serde_json::to_vec(&losses).map_err(|e| Error::invalid(e.to_string()))?;
            o.write_raw(
                &mcap::records::MessageHeader {
                    channel_id: *loss_channel,
                    sequence: seq,
                    log_time: time,
                    publish_time: time,
                },
                &json,
            )?;
            if iteration.is_multiple_of(*every) || distiller.is_finished() {
                let sample = distiller.student_sample(&pair.scan, 1, iteration as u64)?;
                let color = Coloring::Height {
                    min: -3.0,
                    max: 4.0,
                };
                let frame = LIDAR_FRAME;
                o.write_proto(
                    *scans,
                    seq,
                    time,
                    &encode_cloud(
                        &Cloud::from_points(pair.scan.clone()),
                        frame,
                        time,
                        Coloring::Uniform([200, 200, 200]),
                    ),
                )?;
                o.write_proto(
                    *gt,
                    seq,
                    time,
                    &encode_cloud(
                        &Cloud::from_points(pair.ground_truth.clone()),
                        frame,
                        time,
                        Coloring::Uniform([80, 160, 255]),
                    ),
                )?;
                o.write_proto(
                    *student,
                    seq,
                    time,
                    &encode_cloud(&Cloud::from_points(sample), frame, time, color),
                )?;
            }
        }
    }
    if let Some((o, _, _)) = out {
        o.finish()?;
    }
    Ok(())
}
