//! `complete`: copies every input record and adds, per scan, the completed scene on
//! `/completion/points` (same frame and timestamp as the scan, coloured by height so rerun shows
//! it) and a `lidar-mcap.completion` metadata record. With a refiner, `/completion/points` is the
//! refined scene and `/completion/coarse` the diffusion model's output before refinement. One
//! scan in flight at a time.

use std::path::Path;
use std::time::Instant;

use mcap::records::MessageHeader;

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::mcap_io::pairing::{RepeatedStamps, ScanPairer};
use crate::mcap_io::topics::{
    COMPLETION_COARSE_POINTS, COMPLETION_MAP_POINTS, COMPLETION_POINTS, LIDAR_FRAME, SCAN_POINTS,
};
use crate::mcap_io::write::CloudChannel;
use crate::mcap_io::{
    CloudEncoding, Coloring, DecodedCloud, InputEvent, McapOptions, McapOutput, decode_message,
};
use crate::model::occupancy::FillSettings;
use crate::model::{
    DEFAULT_FILL_DISTANCE, DEFAULT_FREE_SPACE_MARGIN, DEFAULT_SURFACE_CELL, GuidanceInterval,
    PipelineOptions, RefinerInput, SampleOptions, Solver, complete_scan,
};
use crate::stages::StageInput;
pub use crate::stages::accumulate::AccumulateOptions;
use crate::stages::accumulate::DriveMap;
use crate::stages::shard::{ScanRange, shard_record};

mod networks;
mod record;
mod write;

pub use crate::model::Loadable;
use networks::Networks;
pub use networks::{Named, NamedModel, NamedOccupancy, NamedRefiner};

/// How completions are coloured: by height, so that rerun shows them (it colours points only
/// from red/green/blue fields).
const HEIGHT: Coloring = Coloring::Height {
    min: -3.0,
    max: 4.0,
};

/// Options of the stage.
#[derive(Debug, Clone)]
pub struct CompleteOptions {
    pub topic: String,
    /// Sampling steps; `None`: the model role's default.
    pub steps: Option<usize>,
    /// Guidance weight; `None`: the model role's default.
    pub cfg_weight: Option<f32>,
    /// Timesteps the guidance applies at; `None`: the model's default (its sidecar's).
    pub guidance_interval: Option<GuidanceInterval>,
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
    /// Remove refined points in the scan's free space, with this margin in metres (`None`:
    /// keep them all).
    pub free_space_margin: Option<f32>,
    /// Diffusion samples pooled into the coarse scene; `None`: the model's default (its
    /// sidecar's `default_samples`, else 1).
    pub samples: Option<usize>,
    /// Move the refined points onto the local planes of the completion, with cells of this
    /// many metres (`None`: leave them where the refiner put them).
    pub surface_cell: Option<f32>,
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
            guidance_interval: None,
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
                fill_max_distance: None,
                agreement: None,
            },
            keep_scan: true,
            free_space_margin: Some(DEFAULT_FREE_SPACE_MARGIN),
            samples: None,
            surface_cell: Some(DEFAULT_SURFACE_CELL),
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
    /// How many of the steps were guided (the others ran one forward, w = 1).
    pub guided_steps: usize,
    /// Diffusion samples pooled per scan.
    pub samples: usize,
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
/// not used and may be `None`; the refiner is then required. `occupancy` (with its fill) adds
/// the occupancy stage's points to each refined diffusion completion.
pub fn run_complete(
    input: &Path,
    output: &Path,
    model: Option<&NamedModel>,
    refiner: Option<&NamedRefiner>,
    occupancy: Option<(&NamedOccupancy, FillSettings)>,
    options: &CompleteOptions,
    on_scan: &mut dyn FnMut(ScanProgress),
) -> Result<CompleteSummary> {
    check_options(options)?;
    let start = Instant::now();
    let networks = Networks::choose(model, refiner, occupancy, options)?;
    // The input is opened twice: once here for its summary (new ids above the input's, the scan
    // count, the scans' encoding), once for the streaming pass; a third time for the tf2 tree
    // of a ROS 2 log when accumulating.
    let input = StageInput::open(input)?;
    let mut run = Run::open(&input, output, networks, options)?;
    input.stream_while(run.start_at.map(|(offset, _)| offset), |event| {
        run.offer(event, on_scan)
    })?;
    run.finish(&input, start)
}

/// Refuses the option combinations that could only complete nothing or write a wrong file,
/// before any input is read.
fn check_options(options: &CompleteOptions) -> Result<()> {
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
    Ok(())
}

/// `--accumulate`'s state: scans then come through the pairer, completed when their pose is
/// known, and every completion goes into one map written at the end.
struct Accumulating {
    pairer: ScanPairer,
    drive: DriveMap,
    channel: CloudChannel,
}

impl Accumulating {
    /// `None` unless accumulating. The map's channel is registered after the scene channels,
    /// so that those keep their ids with or without a map.
    fn open(
        input: &StageInput,
        options: &CompleteOptions,
        max_range: f32,
        out: &mut McapOutput,
        encoding: CloudEncoding,
    ) -> Result<Option<Self>> {
        let Some(acc) = &options.accumulate else {
            return Ok(None);
        };
        acc.config.validate()?;
        Ok(Some(Self {
            pairer: input.scan_pairer(&options.topic, options.world_frame.as_deref())?,
            drive: DriveMap::new(max_range),
            channel: out.add_cloud_channel(COMPLETION_MAP_POINTS, encoding)?,
        }))
    }
}

/// A scan taken from the stream, with its pose when accumulating.
struct StreamedScan {
    header: MessageHeader,
    scan: DecodedCloud,
    /// (world from lidar, world frame).
    pose: Option<(Pose, String)>,
}

/// What the streaming pass has counted so far.
#[derive(Default)]
struct Tally {
    /// Scans seen on the topic so far (the next one's index).
    index: usize,
    /// Scans completed.
    scans: usize,
    seen_topic: bool,
    dropped: u64,
    per_scan: Vec<f64>,
    refine_seconds: Vec<f64>,
    occupancy_seconds: Vec<f64>,
    carved_points: u64,
    occupancy_points: u64,
    occupancy_pruned_points: u64,
    /// The scans a completion is paired with by stamp later (`eval`, `merge`) must be unique.
    repeats: RepeatedStamps,
}

/// One run of the stage: the output being written and the state carried from scan to scan.
struct Run<'a> {
    options: &'a CompleteOptions,
    networks: Networks<'a>,
    range: ScanRange,
    /// Scans on the topic according to the input's summary (0 if unknown).
    input_scans: usize,
    /// Scans to complete, for progress.
    total: usize,
    /// A shard copies nothing of the input.
    pass_through: bool,
    stop_early: bool,
    /// Where a shard starts reading: (chunk offset, scans before it).
    start_at: Option<(u64, usize)>,
    out: McapOutput,
    channel: CloudChannel,
    /// The channel the diffusion's coarse scene goes to, when it is refined.
    coarse_channel: Option<CloudChannel>,
    accumulating: Option<Accumulating>,
    tally: Tally,
}

impl<'a> Run<'a> {
    /// Creates the output and its channels before the streaming pass, so that the new ids sit
    /// above the input's and a shard knows where its scans begin.
    fn open(
        input: &StageInput,
        output: &Path,
        networks: Networks<'a>,
        options: &'a CompleteOptions,
    ) -> Result<Self> {
        let range = options.scan_range();
        let input_scans = input.messages_on(&options.topic);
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
        // A shard reads only the chunks that hold its scans, where the summary says how many
        // there are (the shard record needs the count) and where they are (its chunk and
        // message indexes): N shards read the input about once between them, not (N + 1) / 2
        // times.
        let stop_early = !pass_through && input_scans > 0;
        let start_at = if stop_early {
            input.seek_to_scan(&options.topic, range.start)?
        } else {
            None
        };
        let channel = out.add_cloud_channel(COMPLETION_POINTS, encoding)?;
        let coarse_channel = match (networks.refiner, networks.model) {
            (Some(_), Some(_)) => Some(out.add_cloud_channel(COMPLETION_COARSE_POINTS, encoding)?),
            _ => None,
        };
        let accumulating =
            Accumulating::open(input, options, networks.max_range, &mut out, encoding)?;
        Ok(Self {
            options,
            networks,
            range,
            input_scans,
            total: range.len_of(input_scans),
            pass_through,
            stop_early,
            start_at,
            out,
            channel,
            coarse_channel,
            accumulating,
            tally: Tally {
                index: start_at.map_or(0, |(_, before)| before),
                ..Tally::default()
            },
        })
    }

    /// One event of the streaming pass: copied unless this is a shard, and completed when it
    /// brings a scan of the range. `false` stops a shard once it is past its last scan.
    fn offer(&mut self, event: InputEvent, on_scan: &mut dyn FnMut(ScanProgress)) -> Result<bool> {
        if self.stop_early && self.range.is_past(self.tally.index) {
            return Ok(false);
        }
        if self.pass_through {
            self.out.copy(&event)?;
        }
        let Some(scan) = self.next_scan(&event)? else {
            return Ok(true);
        };
        let this = self.tally.index;
        self.tally.index += 1;
        if self.range.contains(this) {
            self.complete(this, scan, on_scan)?;
        }
        Ok(true)
    }

    /// The scan an event brings, if any. Accumulating, the pairer decides (a scan is ready
    /// once its pose is known, and the pairer numbers, checks and counts the scans itself);
    /// otherwise a scan outside the range is counted and passed over without being decoded.
    fn next_scan(&mut self, event: &InputEvent) -> Result<Option<StreamedScan>> {
        let InputEvent::Message {
            channel: ch,
            header,
            data,
        } = event
        else {
            return Ok(None);
        };
        let tally = &mut self.tally;
        let topic = &self.options.topic;
        if let Some(acc) = self.accumulating.as_mut() {
            tally.seen_topic |= ch.topic == *topic;
            let Some(posed) = acc.pairer.offer(event)? else {
                return Ok(None);
            };
            return Ok(Some(StreamedScan {
                header: posed.header,
                scan: DecodedCloud {
                    frame_id: posed.frame_id,
                    timestamp_nanos: posed.timestamp_nanos,
                    cloud: posed.cloud,
                    dropped_non_finite: 0,
                },
                pose: Some((posed.world_from_lidar, posed.world_frame)),
            }));
        }
        if ch.topic != *topic {
            return Ok(None);
        }
        tally.seen_topic = true;
        let index = tally.index;
        if !self.range.contains(index) {
            tally.index += 1;
            return Ok(None);
        }
        let scan = decode_message(ch, data, &format!("{} message {index}", ch.topic))?;
        tally
            .repeats
            .check(&ch.topic, index as u64, scan.timestamp_nanos)?;
        tally.dropped += scan.dropped_non_finite as u64;
        Ok(Some(StreamedScan {
            header: *header,
            scan,
            pose: None,
        }))
    }

    /// Completes scan `this`, writes its scenes and adds it to the map. Its seed is `--seed`
    /// plus its index, so that any split into shards samples every scan as one run would.
    fn complete(
        &mut self,
        this: usize,
        StreamedScan { header, scan, pose }: StreamedScan,
        on_scan: &mut dyn FnMut(ScanProgress),
    ) -> Result<()> {
        let t0 = Instant::now();
        let (options, networks) = (self.options, &self.networks);
        let sample = SampleOptions {
            seed: options.seed.wrapping_add(this as u64),
            ..networks.sampling.clone()
        };
        let at = |e: Error| {
            Error::invalid(format!(
                "{} message {this} at {} ns: {e}",
                options.topic, scan.timestamp_nanos
            ))
        };
        let completion = complete_scan(
            networks.model.map(|m| &m.model),
            networks.refiner.map(|r| &r.model),
            networks.occupancy_stage(),
            &scan.cloud.points,
            &sample,
            &PipelineOptions {
                input: options.refiner_input,
                keep_scan: options.keep_scan,
                free_space_margin: options.free_space_margin,
                samples: networks.samples,
                surface_cell: options.surface_cell,
            },
        )
        .map_err(at)?;
        if networks.refiner.is_some() {
            self.tally.refine_seconds.push(completion.refine_seconds);
        }
        if networks.occupancy.is_some() {
            self.tally
                .occupancy_seconds
                .push(completion.occupancy_seconds);
        }
        self.tally.carved_points += completion.carved_points as u64;
        self.tally.occupancy_points += completion.occupancy_points as u64;
        self.tally.occupancy_pruned_points += completion.occupancy_pruned_points as u64;
        let completed = self.write_scenes(this, &header, &scan, completion)?;
        if let (Some(acc), Some((world_from_lidar, world)), Some(settings)) =
            (self.accumulating.as_mut(), pose, &options.accumulate)
        {
            acc.drive.insert(
                &completed,
                &world_from_lidar,
                &world,
                scan.timestamp_nanos,
                &settings.config,
            );
        }
        let secs = t0.elapsed().as_secs_f64();
        self.tally.per_scan.push(secs);
        self.tally.scans += 1;
        on_scan(ScanProgress {
            done: self.tally.scans,
            total: self.total,
            seconds: secs,
        });
        Ok(())
    }

    /// After the pass: the map, the completion record (and a shard's record), then the file.
    /// The checks come in this order so that a wrong topic is named as such rather than as an
    /// empty range.
    fn finish(mut self, input: &StageInput, start: Instant) -> Result<CompleteSummary> {
        if !self.tally.seen_topic {
            return Err(Error::invalid(format!(
                "{}: no messages on {} (choose the scan topic with --topic)",
                input.path().display(),
                self.options.topic
            )));
        }
        let map = self.write_map()?;
        // The scans on the topic: all were counted, unless the shard stopped early.
        let seen = if self.stop_early {
            self.input_scans
        } else {
            self.tally.index
        };
        if self.tally.scans == 0 {
            return Err(Error::invalid(format!(
                "--scans {}: none of the {seen} scans on {} is in the range",
                self.range, self.options.topic
            )));
        }
        let median = crate::bench::median(&self.tally.per_scan);
        let record = self.record(map.as_ref(), seen, median, start);
        self.out.write_record(&record)?;
        if self.options.new_channels_only {
            self.out.write_record(&shard_record(
                "complete",
                input.path(),
                &self.options.topic,
                self.range,
                seen,
                self.tally.scans,
            )?)?;
        }
        let output_bytes = self.out.finish()?;
        Ok(CompleteSummary {
            scans: self.tally.scans,
            steps: self.networks.sampling.timesteps.len(),
            cfg_weight: self.networks.sampling.cfg_weight,
            guided_steps: self.networks.sampling.guided_steps(),
            samples: self.networks.samples,
            seconds_per_scan_median: median,
            seconds: start.elapsed().as_secs_f64(),
            output_bytes,
            map_points: map.map(|m| m.points),
            dropped_non_finite_points: self.tally.dropped,
        })
    }
}
