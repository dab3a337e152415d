//! Every topic, frame and metadata name the tool reads or writes. Users' layouts, our checks and the
//! README rely on these spellings: add, never rename.

/// Input scans, one `foxglove.PointCloud` per scan in the sensor frame.
pub const SCAN_POINTS: &str = "/velodyne/points";
/// `world → velodyne` per scan (`foxglove.FrameTransform`), same timestamp as the scan.
pub const TRANSFORMS: &str = "/tf";
/// Per-scan ground truth cropped from the static map, in the sensor frame.
pub const GROUND_TRUTH_POINTS: &str = "/ground_truth/points";
/// The whole static map in the world frame.
pub const MAP_POINTS: &str = "/map/points";
/// The completed scene per scan: the refined scene when a refiner ran, else the diffusion
/// model's output.
pub const COMPLETION_POINTS: &str = "/completion/points";
/// The diffusion model's coarse completion before refinement (only when a refiner ran).
pub const COMPLETION_COARSE_POINTS: &str = "/completion/coarse";
/// The whole drive's completions in the world frame, accumulated in `map`'s voxel map
/// (`complete --accumulate`), written at the end in messages of at most 2M points.
pub const COMPLETION_MAP_POINTS: &str = "/completion/map";
/// Per-frame metric values written by `eval --write`.
pub const EVAL_METRICS: &str = "/eval/metrics";
/// The student's completed scene during distillation.
pub const DISTILL_STUDENT_POINTS: &str = "/distill/student_points";
/// Distillation loss terms.
pub const DISTILL_LOSSES: &str = "/distill/losses";

/// The world frame (the first scan's LiDAR frame for SemanticKITTI, KITTI-360's map frame).
pub const WORLD_FRAME: &str = "world";
/// The LiDAR sensor frame.
pub const LIDAR_FRAME: &str = "velodyne";

/// Metadata record names.
pub const DATASET_METADATA: &str = "lidar-mcap.dataset";
pub const MAP_METADATA: &str = "lidar-mcap.map";
pub const COMPLETION_METADATA: &str = "lidar-mcap.completion";
pub const EVAL_METADATA: &str = "lidar-mcap.eval";
/// What a shard (`--new-channels-only`) was made from and which scans it holds; `merge` reads it.
pub const SHARD_METADATA: &str = "lidar-mcap.shard";

/// Schema names and encodings of the Foxglove types we write.
pub const POINT_CLOUD_SCHEMA: &str = "foxglove.PointCloud";
pub const FRAME_TRANSFORM_SCHEMA: &str = "foxglove.FrameTransform";
pub const PROTOBUF: &str = "protobuf";
pub const JSON: &str = "json";
pub const JSON_SCHEMA: &str = "jsonschema";
