//! The metadata records the stages write, as typed structs: one struct per record, used both to
//! write it ([`McapOutput::write_record`](super::McapOutput::write_record)) and to read it back
//! (`info`, `eval`), so a key is spelled once.
//!
//! MCAP metadata is a map of strings. Each field becomes the entry named after it, its value
//! written as Rust's `Display` prints it (`50`, `0.1`, `true`); `Option` fields are left out
//! when `None`, [`OrNone`] fields read `none`, [`Decimals`] fields have a fixed number of
//! decimals and [`CommaList`] fields are comma-joined. `tool_version` is added to every record
//! by the writer. These spellings are an interface (users' scripts read them): add, never
//! rename.

use std::collections::BTreeMap;
use std::fmt::Display;
use std::str::FromStr;

use super::topics::{
    COMPLETION_METADATA, DATASET_METADATA, EVAL_METADATA, MAP_METADATA, SHARD_METADATA,
};

/// The key every record carries: the version of the tool that wrote it.
pub const TOOL_VERSION_KEY: &str = "tool_version";

/// `lidar-mcap X.Y.Z`, the value of [`TOOL_VERSION_KEY`].
pub fn tool_version() -> String {
    format!("lidar-mcap {}", env!("CARGO_PKG_VERSION"))
}

/// A metadata record: its name and its conversion to and from MCAP's string map.
pub trait MetadataRecord: Sized {
    /// The record's name in the file (`lidar-mcap.map`).
    const NAME: &'static str;
    /// The record's entries, without `tool_version`.
    fn to_metadata(&self) -> BTreeMap<String, String>;
    /// Parses a record; an error names the entry that is missing or malformed.
    fn from_metadata(metadata: &BTreeMap<String, String>) -> Result<Self, String>;
    /// The entries in declaration order, for display.
    fn keys() -> &'static [&'static str];
}

/// Record `R` among a file's metadata records (of the file at `path`), parsed: `None` where
/// the file has none, an error naming the file and the entry where it is malformed. The one
/// lookup that `merge`, `eval` and `train-refiner` share.
pub fn find_record<R: MetadataRecord>(
    metadata: &[mcap::records::Metadata],
    path: &std::path::Path,
) -> crate::error::Result<Option<R>> {
    metadata
        .iter()
        .find(|m| m.name == R::NAME)
        .map(|m| {
            R::from_metadata(&m.metadata).map_err(|e| {
                crate::error::Error::format(path, format!("its {} record: {e}", R::NAME))
            })
        })
        .transpose()
}

/// How one field is written as a metadata value and parsed back.
pub trait MetadataValue: Sized {
    /// `None` leaves the entry out.
    fn to_value(&self) -> Option<String>;
    /// `None` for an entry that is not there.
    fn from_value(value: Option<&str>) -> Result<Self, String>;
}

macro_rules! display_values {
    ($($t:ty),*) => {$(
        impl MetadataValue for $t {
            fn to_value(&self) -> Option<String> {
                Some(self.to_string())
            }
            fn from_value(value: Option<&str>) -> Result<Self, String> {
                parse(value.ok_or("missing")?)
            }
        }
    )*};
}
display_values!(String, bool, u32, u64, usize, f32, f64);

fn parse<T: FromStr>(value: &str) -> Result<T, String>
where
    T::Err: Display,
{
    value.parse().map_err(|e| format!("{value:?}: {e}"))
}

impl<T: MetadataValue> MetadataValue for Option<T> {
    fn to_value(&self) -> Option<String> {
        self.as_ref().and_then(T::to_value)
    }
    fn from_value(value: Option<&str>) -> Result<Self, String> {
        value.map(|v| T::from_value(Some(v))).transpose()
    }
}

/// An optional value that is written as `none` when absent (the map's `max_z`, `cell_size`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrNone<T>(pub Option<T>);

impl<T: MetadataValue> MetadataValue for OrNone<T> {
    fn to_value(&self) -> Option<String> {
        Some(
            self.0
                .as_ref()
                .and_then(T::to_value)
                .unwrap_or_else(|| "none".into()),
        )
    }
    fn from_value(value: Option<&str>) -> Result<Self, String> {
        match value.ok_or("missing")? {
            "none" => Ok(Self(None)),
            v => T::from_value(Some(v)).map(|t| Self(Some(t))),
        }
    }
}

/// A number written with `N` decimals (timings, means).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decimals<const N: usize>(pub f64);

impl<const N: usize> MetadataValue for Decimals<N> {
    fn to_value(&self) -> Option<String> {
        Some(format!("{:.*}", N, self.0))
    }
    fn from_value(value: Option<&str>) -> Result<Self, String> {
        parse(value.ok_or("missing")?).map(Self)
    }
}

/// A list written comma-joined (`999,874,749`); empty is the empty string.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommaList<T>(pub Vec<T>);

impl<T: Display + FromStr> MetadataValue for CommaList<T>
where
    T::Err: Display,
{
    fn to_value(&self) -> Option<String> {
        Some(
            self.0
                .iter()
                .map(T::to_string)
                .collect::<Vec<_>>()
                .join(","),
        )
    }
    fn from_value(value: Option<&str>) -> Result<Self, String> {
        let value = value.ok_or("missing")?;
        if value.is_empty() {
            return Ok(Self(Vec::new()));
        }
        value
            .split(',')
            .map(parse)
            .collect::<Result<_, _>>()
            .map(Self)
    }
}

/// Declares a record struct whose fields are its entries, in this order.
macro_rules! metadata_record {
    (
        $(#[$meta:meta])*
        pub struct $name:ident = $record:expr;
        { $($(#[$field_meta:meta])* pub $field:ident : $ty:ty,)* }
        $(extra $(#[$extra_meta:meta])* $extra:ident with prefix $prefix:literal)?
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name {
            $($(#[$field_meta])* pub $field: $ty,)*
            $($(#[$extra_meta])* pub $extra: BTreeMap<String, String>,)?
        }

        impl MetadataRecord for $name {
            const NAME: &'static str = $record;

            fn to_metadata(&self) -> BTreeMap<String, String> {
                let mut m = BTreeMap::new();
                $(if let Some(v) = MetadataValue::to_value(&self.$field) {
                    m.insert(stringify!($field).to_string(), v);
                })*
                $(for (k, v) in &self.$extra {
                    m.insert(format!("{}{k}", $prefix), v.clone());
                })?
                m
            }

            fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
                Ok(Self {
                    $($field: MetadataValue::from_value(
                        m.get(stringify!($field)).map(String::as_str),
                    )
                    .map_err(|e| format!("{} {}: {e}", $record, stringify!($field)))?,)*
                    $($extra: m
                        .iter()
                        .filter(|(k, _)| {
                            k.as_str() != TOOL_VERSION_KEY && !Self::keys().contains(&k.as_str())
                        })
                        .filter_map(|(k, v)| Some((k.strip_prefix($prefix)?.to_string(), v.clone())))
                        .collect(),)?
                })
            }

            fn keys() -> &'static [&'static str] {
                &[$(stringify!($field)),*]
            }
        }
    };
}

metadata_record! {
    /// `lidar-mcap.dataset`, written by `ingest`: where the scans came from.
    pub struct DatasetRecord = DATASET_METADATA;
    {
        /// `semantickitti` or `kitti360`.
        pub dataset: String,
        pub sequence: String,
        /// `first..last+1` of the scans read.
        pub frame_range: String,
        pub scan_count: usize,
        pub labels: bool,
        /// Scans skipped as unreadable, by number.
        pub skipped_frames: CommaList<usize>,
    }
    extra
    /// The sequence's calibration matrices (row-major 3×4, `calibration.NAME`).
    calibration with prefix "calibration."
}

metadata_record! {
    /// `lidar-mcap.map`, written by `map`: the settings of the map and what it kept.
    pub struct MapRecord = MAP_METADATA;
    {
        pub voxel_size: f32,
        /// `first` or `centroid`.
        pub voxel_mode: String,
        pub min_range: f32,
        pub min_scans_per_voxel: u32,
        /// `1 < label < 252`, or `none (no labels)`.
        pub label_filter: String,
        pub radius: f32,
        pub min_z: f32,
        pub max_z: OrNone<f32>,
        pub cell_size: OrNone<f32>,
        pub scans: usize,
        pub points_in: u64,
        pub points_kept: u64,
        pub map_points: usize,
        pub ground_truth_points_mean: Decimals<1>,
        /// Whether each scan's ground truth comes from the map of the other scans
        /// (`--leave-one-out`); absent in files written before the flag.
        pub leave_one_out: Option<bool>,
        /// Which rule kept the static voxels: `labels` (any scan had labels) or `min_scans`
        /// (`min_scans_per_voxel`); absent in files written before it was recorded.
        pub voxel_filter: Option<String>,
    }
}

metadata_record! {
    /// `lidar-mcap.completion`, written by `complete`: the model, the sampler and, with
    /// `--record-timing`, the timings.
    pub struct CompletionRecord = COMPLETION_METADATA;
    {
        pub model: Option<String>,
        pub model_sha256: Option<String>,
        /// `teacher` or `student`.
        pub role: Option<String>,
        pub preset: Option<String>,
        pub steps: Option<usize>,
        pub timesteps: Option<CommaList<usize>>,
        pub cfg_weight: Option<f32>,
        /// The timesteps guided with `cfg_weight` (`LO..=HI`, or `all`), and how many of the
        /// steps that made; absent in files written before the interval existed (all steps).
        pub guidance_interval: Option<String>,
        pub guided_steps: Option<usize>,
        /// Diffusion samples pooled per scan (absent in files written before `--samples`: 1).
        pub samples: Option<usize>,
        /// The DPM-Solver++ variant (`DpmSolverPp2MSde`).
        pub solver: Option<String>,
        pub seed: u64,
        pub scan_points: Option<usize>,
        /// The scan points the diffusion was conditioned on, when more than `scan_points`
        /// (a model trained with `train --condition-points`).
        pub condition_points: Option<usize>,
        pub scene_points: Option<usize>,
        pub scans: usize,
        /// `diffusion` (the model below made the coarse scene) or `scan` (`--no-diffusion`:
        /// the refiner ran on the scan's own points, and the model fields are left out).
        /// Absent in files written before `--no-diffusion`, which are all `diffusion`.
        pub coarse_source: Option<String>,
        pub refiner: Option<String>,
        pub refiner_sha256: Option<String>,
        pub refiner_preset: Option<String>,
        pub upsampling: Option<usize>,
        pub coarse_topic: Option<String>,
        /// What the refiner was given: `diffusion` (the coarse scene, as LiDiff), `scan` (the
        /// scan's own points) or `scan+diffusion` (the scan's points, and the diffusion's
        /// points at least `fill_distance` metres from the scan).
        pub refiner_input: Option<String>,
        pub fill_distance: Option<f32>,
        /// `--fill-max-distance`: diffusion points fill only closer than this to the scan.
        pub fill_max_distance: Option<f32>,
        /// `--agreement`: the fill kept in the voxels of `agreement_voxel` metres whose 3×3×3
        /// block holds points of at least this many samples, one point per voxel; absent
        /// without it.
        pub agreement: Option<usize>,
        pub agreement_voxel: Option<f32>,
        /// The most scan points the refiner was given (its `coarse_points`; a smaller crop is
        /// given whole).
        pub refiner_scan_points: Option<usize>,
        /// Whether `/completion/points` also holds the scan's own (cropped) points.
        pub includes_scan: Option<bool>,
        /// The margin of free-space carving, metres, and the refined points it removed over
        /// all scans; absent when the refined scene was not carved.
        pub free_space_margin: Option<f32>,
        pub carved_points: Option<u64>,
        /// The cell of surface projection, metres (the refined points moved onto the local
        /// planes of the completion); absent when they were left as refined.
        pub surface_cell: Option<f32>,
        /// The occupancy stage (`complete`'s default after the refiner): its network by name
        /// and hash, the probability above which a slice is filled, the clearance from the
        /// completion, and the points it added over all scans; absent without it.
        pub occupancy: Option<String>,
        pub occupancy_sha256: Option<String>,
        pub occupancy_threshold: Option<f32>,
        pub occupancy_clearance: Option<f32>,
        pub occupancy_points: Option<u64>,
        /// The probability below which, and the distance from the scan beyond which, the stage
        /// removed completed points, and how many it removed over all scans. With the prune off
        /// (threshold 0) the distance is absent.
        pub occupancy_prune_threshold: Option<f32>,
        pub occupancy_prune_distance: Option<f32>,
        pub occupancy_pruned_points: Option<u64>,
        pub seconds_per_scan_median: Option<Decimals<3>>,
        pub refine_seconds_per_scan_median: Option<Decimals<3>>,
        /// The occupancy stage's share, apart from the refiner's: a run's median less both is
        /// roughly what the diffusion took (the total also counts writing the scan's outputs).
        pub occupancy_seconds_per_scan_median: Option<Decimals<3>>,
        pub seconds_total: Option<Decimals<3>>,
        /// `complete --accumulate`: the topic, frame, voxel size and size of the drive's map.
        pub map_topic: Option<String>,
        pub world_frame: Option<String>,
        pub map_voxel_size: Option<f32>,
        pub map_points: Option<usize>,
        /// Points dropped for a non-finite coordinate (left out when none were).
        pub dropped_non_finite_points: Option<u64>,
        /// `complete --scans A..B`: the scan indices completed (left out when every scan was).
        pub scan_range: Option<String>,
    }
}

metadata_record! {
    /// `lidar-mcap.shard`, written by a stage run with `--new-channels-only`: the input it was
    /// made from and the scans it covers, so that `merge` can refuse a shard of another input
    /// or one that overlaps another.
    pub struct ShardRecord = SHARD_METADATA;
    {
        /// The stage that made it (`complete`).
        pub stage: String,
        /// The input's file name (for messages; the hash is what is checked).
        pub input: String,
        /// sha256 of the input's data-end record (the data section's CRC), summary section and
        /// footer (of the whole file when it has no summary): a fingerprint that reads no chunk.
        pub input_summary_sha256: String,
        pub scan_topic: String,
        /// `A..B`: the scan indices this shard was asked for, the end clamped to the input's
        /// scans.
        pub scan_range: String,
        /// Messages on `scan_topic` in the input (its summary's statistics).
        pub input_scans: usize,
        /// Scans this shard completed.
        pub scans: usize,
    }
}

metadata_record! {
    /// `lidar-mcap.eval`, written by `eval --write`: the topics compared and the sequence
    /// metrics (every column of the summary, as JSON values).
    pub struct EvalRecord = EVAL_METADATA;
    {
        pub prediction_topic: String,
        pub ground_truth_topic: String,
        pub emd_points: usize,
    }
    extra
    /// The sequence summary's columns (`cd`, `fscore`, `iou_0.5`, ...).
    metrics with prefix ""
}

/// The entries of a record read back in its declared order, then any others (a newer tool's,
/// or `tool_version`) in name order; `None` when the record does not parse as `R`.
pub fn ordered_entries<R: MetadataRecord>(
    metadata: &BTreeMap<String, String>,
) -> Option<Vec<(String, String)>> {
    let record = R::from_metadata(metadata).ok()?;
    let mut entries = record.to_metadata();
    let mut out: Vec<(String, String)> = R::keys()
        .iter()
        .filter_map(|k| entries.remove_entry(*k))
        .collect();
    for (k, v) in metadata {
        if !R::keys().contains(&k.as_str()) {
            out.push((k.clone(), v.clone()));
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn completion() -> CompletionRecord {
        CompletionRecord {
            coarse_source: Some("diffusion".into()),
            model: Some("embedded:lite-student".into()),
            model_sha256: Some("ab".into()),
            role: Some("student".into()),
            preset: Some("lite".into()),
            steps: Some(8),
            timesteps: Some(CommaList(vec![999, 874, 749])),
            cfg_weight: Some(2.0),
            guidance_interval: Some("0..=250".into()),
            guided_steps: Some(2),
            samples: Some(2),
            solver: Some("DpmSolverPp2MSde".into()),
            seed: 0,
            scan_points: Some(2500),
            condition_points: None,
            scene_points: Some(25000),
            scans: 3,
            refiner: None,
            refiner_sha256: None,
            refiner_preset: None,
            upsampling: None,
            coarse_topic: None,
            refiner_input: None,
            fill_distance: None,
            refiner_scan_points: None,
            fill_max_distance: None,
            agreement: None,
            agreement_voxel: None,
            includes_scan: None,
            free_space_margin: Some(0.3),
            carved_points: Some(1234),
            surface_cell: Some(0.2),
            occupancy: Some("lite-occupancy (embedded)".into()),
            occupancy_sha256: Some("cd".into()),
            occupancy_threshold: Some(0.6),
            occupancy_clearance: Some(0.5),
            occupancy_points: Some(42),
            occupancy_prune_threshold: Some(0.005),
            occupancy_prune_distance: Some(0.2),
            occupancy_pruned_points: Some(7),
            seconds_per_scan_median: Some(Decimals(1.25)),
            refine_seconds_per_scan_median: None,
            occupancy_seconds_per_scan_median: None,
            seconds_total: None,
            map_topic: None,
            world_frame: None,
            map_voxel_size: None,
            map_points: None,
            dropped_non_finite_points: None,
            scan_range: None,
        }
    }

    #[test]
    fn records_round_trip_with_the_written_spellings() {
        let record = completion();
        let m = record.to_metadata();
        assert_eq!(m["timesteps"], "999,874,749");
        assert_eq!(m["cfg_weight"], "2");
        assert_eq!(m["seconds_per_scan_median"], "1.250");
        assert!(!m.contains_key("refiner"), "None is left out");
        assert_eq!(CompletionRecord::from_metadata(&m).unwrap(), record);

        let map = MapRecord {
            voxel_size: 0.1,
            voxel_mode: "first".into(),
            min_range: 3.5,
            min_scans_per_voxel: 1,
            label_filter: "none (no labels)".into(),
            radius: 50.0,
            min_z: -4.0,
            max_z: OrNone(None),
            cell_size: OrNone(Some(0.25)),
            scans: 6,
            points_in: 10,
            points_kept: 9,
            map_points: 8,
            ground_truth_points_mean: Decimals(1234.0),
            leave_one_out: Some(true),
            voxel_filter: Some("min_scans".into()),
        };
        let m = map.to_metadata();
        assert_eq!(m["radius"], "50");
        assert_eq!(m["max_z"], "none");
        assert_eq!(m["cell_size"], "0.25");
        assert_eq!(m["ground_truth_points_mean"], "1234.0");
        assert_eq!(m["leave_one_out"], "true");
        assert_eq!(MapRecord::from_metadata(&m).unwrap(), map);
    }

    #[test]
    fn prefixed_entries_and_errors_name_the_entry() {
        let mut calibration = BTreeMap::new();
        calibration.insert("Tr".to_string(), "1 0 0 0".to_string());
        let record = DatasetRecord {
            dataset: "semantickitti".into(),
            sequence: "00".into(),
            frame_range: "0..6".into(),
            scan_count: 6,
            labels: true,
            skipped_frames: CommaList(Vec::new()),
            calibration,
        };
        let mut m = record.to_metadata();
        assert_eq!(m["calibration.Tr"], "1 0 0 0");
        assert_eq!(m["skipped_frames"], "");
        assert_eq!(DatasetRecord::from_metadata(&m).unwrap(), record);
        m.insert("scan_count".into(), "six".into());
        let e = DatasetRecord::from_metadata(&m).unwrap_err();
        assert!(e.contains("lidar-mcap.dataset scan_count"), "{e}");
        m.remove("scan_count");
        assert!(
            DatasetRecord::from_metadata(&m)
                .unwrap_err()
                .contains("missing")
        );
    }

    #[test]
    fn ordered_entries_follow_the_declaration_then_the_rest() {
        let mut m = completion().to_metadata();
        m.insert(TOOL_VERSION_KEY.into(), tool_version());
        let entries = ordered_entries::<CompletionRecord>(&m).unwrap();
        assert_eq!(entries[0].0, "model");
        assert_eq!(entries[2].0, "role");
        assert_eq!(entries.last().unwrap().0, TOOL_VERSION_KEY);
        assert_eq!(entries.len(), m.len());
        m.remove("seed");
        assert!(ordered_entries::<CompletionRecord>(&m).is_none());
    }
}
