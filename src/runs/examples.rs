//! Training examples read from MCAP files: scan / ground-truth pairs of `map` outputs for the
//! teacher and the student, and coarse completion / scan / ground-truth triples of `complete`
//! outputs for the refiner, cropped as the networks use them so that hundreds of scans fit in
//! memory. One streaming pass per file, joined by timestamp through [`crate::mcap_io::pairing`].

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::mcap_io::InputEvent;
use crate::mcap_io::pairing::{CloudPair, StampJoin, TopicPairer, Unpaired, for_each_pair};
use crate::mcap_io::pointcloud::decode_message;
use crate::mcap_io::read::for_each_event;
use crate::model::occupancy::OccupancyConfig;
use crate::model::pipeline::refiner_input;
use crate::model::preprocess::{crop_ground_truth, crop_scan};
use crate::model::training::occupancy::OccupancyExamples;
use crate::model::{ModelConfig, RefinerConfig, RefinerExample, RefinerInput, TrainingPair};

/// Scan / ground-truth pairs of a file, cropped to what `config`'s model uses (so hundreds of
/// scans fit in memory), appended to `pairs`. Returns the timestamps left without a partner.
pub fn load_training_pairs(
    input: &Path,
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &ModelConfig,
    pairs: &mut Vec<TrainingPair>,
) -> Result<Unpaired> {
    for_each_pair(input, scan_topic, ground_truth_topic, |pair| {
        pairs.push(TrainingPair {
            scan: crop_scan(&pair.first.points, config),
            ground_truth: crop_ground_truth(&pair.second.points, config),
        });
        Ok(())
    })
}

/// Occupancy training cells of a `map` output: for each scan / ground-truth pair, up to
/// `cells` cells of the scan's crop, drawn by a generator seeded with `seed` and the scan's
/// place among `examples.scans` (so the same files in the same order give the same cells).
/// Returns the timestamps left without a partner.
pub fn load_occupancy_examples(
    input: &Path,
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &OccupancyConfig,
    cells: usize,
    seed: u64,
    examples: &mut OccupancyExamples,
) -> Result<Unpaired> {
    use rand::SeedableRng;
    for_each_pair(input, scan_topic, ground_truth_topic, |pair| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(crate::model::item_seed(
            seed,
            examples.scans as u64,
        ));
        examples.add_scan(
            &pair.first.points,
            &pair.second.points,
            config,
            cells,
            &mut rng,
        );
        Ok(())
    })
}

/// Refiner training examples of a `complete` output: each coarse completion (`coarse_topic`)
/// with the scan (`scan_topic`) and ground truth (`ground_truth_topic`) of the same timestamp,
/// the scan and ground truth cropped to the refiner's range. One streaming pass: completions are
/// paired with their ground truth as [`for_each_pair`] does, and scans wait by timestamp for
/// their pair (or a pair for its scan). `samples` is how many diffusion samples each coarse
/// completion pools (the file's completion record says), which `--agreement` splits them by.
/// Returns the number of completions left without a scan or ground truth.
#[allow(clippy::too_many_arguments)]
pub fn load_refiner_examples(
    input: &Path,
    coarse_topic: &str,
    scan_topic: &str,
    ground_truth_topic: &str,
    config: &RefinerConfig,
    refiner_input: RefinerInput,
    samples: usize,
    examples: &mut Vec<RefinerExample>,
) -> Result<usize> {
    let before = examples.len();
    let mut pairer = TopicPairer::new(coarse_topic, ground_truth_topic);
    // Scans (cropped) joined with coarse / ground-truth pairs.
    let mut scans: StampJoin<Vec<Point>, CloudPair> = StampJoin::default();
    let mut seen_scans = 0usize;
    for_each_event(input, |event| {
        if let InputEvent::Message { channel, data, .. } = &event
            && channel.topic == scan_topic
        {
            let scan =
                decode_message(channel, data, &format!("{scan_topic} message {seen_scans}"))?;
            seen_scans += 1;
            let cropped = config.crop_scan(&scan.cloud.points);
            if let Some((scan, pair)) = scans.first(scan.timestamp_nanos, cropped) {
                examples.push(refiner_example(pair, scan, config, refiner_input, samples)?);
            }
            return Ok(());
        }
        if let Some(pair) = pairer.offer(&event)?
            && let Some((scan, pair)) = scans.second(pair.timestamp_nanos, pair)
        {
            examples.push(refiner_example(pair, scan, config, refiner_input, samples)?);
        }
        Ok(())
    })?;
    let unpaired = pairer.finish()?;
    if seen_scans == 0 {
        return Err(Error::invalid(format!("no messages on {scan_topic}")));
    }
    if examples.len() == before {
        return Err(Error::invalid(format!(
            "{}: no {coarse_topic} message has a {scan_topic} scan and {ground_truth_topic} \
             with its timestamp (is it a `complete` output of a `map` output?)",
            input.display()
        )));
    }
    Ok(unpaired.first_only.len() + scans.finish().second_only.len())
}

fn refiner_example(
    pair: CloudPair,
    scan: Vec<Point>,
    config: &RefinerConfig,
    input: RefinerInput,
    samples: usize,
) -> Result<RefinerExample> {
    // As `complete` composes it; the scan's sample is seeded by the scan's stamp.
    let coarse = match input {
        RefinerInput::Diffusion => pair.first.points,
        _ => refiner_input(
            input,
            &pair.first.points,
            samples,
            &scan,
            config.coarse_points,
            pair.timestamp_nanos,
        )?,
    };
    Ok(RefinerExample {
        coarse,
        scan,
        ground_truth: config.crop_ground_truth(&pair.second.points),
    })
}
