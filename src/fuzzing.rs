//! The fuzz targets' bodies: each feeds arbitrary bytes to one parser the tool runs on user
//! input and must return (an error is fine) without panicking, aborting or hanging. The
//! libFuzzer targets in `fuzz/` call these, and `tests/fuzz_smoke.rs` runs them on stable over
//! the seeds and their mutations, so CI exercises the same code without a sanitizer build.

use std::io::Cursor;
use std::path::Path;

use crate::dataset::{decode_labels, decode_scan_bin, kitti360, semantickitti};
use crate::mcap_io::McapInput;
use crate::mcap_io::pairing::{ScanPairer, TopicPairer};
use crate::mcap_io::summary::{ids_above, messages_on, summary_and_metadata_of};
use crate::model::{CompletionModel, Loadable, RefinerModel};

/// A target's body.
pub type Target = fn(&[u8]);

/// Every target, by name (the names of the `fuzz/` binaries).
pub const TARGETS: [(&str, Target); 9] = [
    ("mcap_stream", mcap_stream),
    ("mcap_summary", mcap_summary),
    ("point_cloud", point_cloud),
    ("frame_transform", frame_transform),
    ("point_cloud2", point_cloud2),
    ("tf_message", tf_message),
    ("kitti_binary", kitti_binary),
    ("kitti_text", kitti_text),
    ("model_loader", model_loader),
];

/// The streaming MCAP reader as the stages use it: every event, offered to the scan / pose
/// join (`map`, `complete`) and the topic join (`eval`, `train`), which decode the clouds.
pub fn mcap_stream(data: &[u8]) {
    let mut input = McapInput::new(Cursor::new(data), "fuzz.mcap".into());
    let mut scans = ScanPairer::new("/velodyne/points");
    let mut pairs = TopicPairer::new("/completion/points", "/ground_truth/points");
    while let Some(event) = input.next_event() {
        let Ok(event) = event else { return };
        let _ = scans.offer(&event);
        let _ = pairs.offer(&event);
    }
    let _ = scans.finish();
    let _ = pairs.finish();
}

/// The summary-section reader (`info`, and every stage before its streaming pass).
pub fn mcap_summary(data: &[u8]) {
    if let Ok(Some((summary, _))) = summary_and_metadata_of(Path::new("fuzz.mcap"), data) {
        let _ = ids_above(Some(&summary));
        let _ = messages_on(Some(&summary), "/velodyne/points");
    }
}

/// The foxglove.PointCloud decoder.
pub fn point_cloud(data: &[u8]) {
    let _ = crate::mcap_io::decode_cloud(data, "fuzz");
}

/// The foxglove.FrameTransform decoder.
pub fn frame_transform(data: &[u8]) {
    let _ = crate::mcap_io::transform::decode_transform(data, "fuzz");
}

/// The ROS 2 `sensor_msgs/msg/PointCloud2` (CDR) decoder.
pub fn point_cloud2(data: &[u8]) {
    let _ = crate::mcap_io::ros2::decode_point_cloud2(data, "fuzz");
}

/// The ROS 2 `tf2_msgs/msg/TFMessage` (CDR) decoder, and the tf2 tree built from its
/// transforms and queried from every frame it names.
pub fn tf_message(data: &[u8]) {
    let Ok(transforms) = crate::mcap_io::ros2::decode_tf_message(data, "fuzz") else {
        return;
    };
    let mut tree = crate::mcap_io::ros2::TfTree::default();
    for (i, tf) in transforms.iter().enumerate() {
        let _ = tree.insert(tf.clone(), i % 2 == 0, "fuzz");
    }
    tree.sort();
    for tf in &transforms {
        let _ = tree.world_frame(None, &tf.child);
        let _ = tree.lookup(&tf.parent, &tf.child, tf.timestamp_nanos.wrapping_add(1));
    }
}

/// The KITTI `.bin` scan and `.label` decoders.
pub fn kitti_binary(data: &[u8]) {
    let path = Path::new("fuzz.bin");
    let _ = decode_scan_bin(path, data);
    let _ = decode_labels(path, data, data.len() / 4);
}

/// The text parsers of both layouts (SemanticKITTI `calib.txt`, `poses.txt`, `times.txt`;
/// KITTI-360 `timestamps.txt`, `poses.txt`, `calib_cam_to_velo.txt`, `calib_cam_to_pose.txt`);
/// the first byte picks the parser.
pub fn kitti_text(data: &[u8]) {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    let path = Path::new("fuzz.txt");
    match which % 7 {
        0 => drop(semantickitti::parse_calib(path, &text)),
        1 => drop(semantickitti::parse_poses(path, &text)),
        2 => drop(semantickitti::parse_times(path, &text)),
        3 => drop(kitti360::parse_timestamps(path, &text)),
        4 => drop(kitti360::parse_frame_poses(path, &text)),
        5 => drop(kitti360::parse_single_matrix(path, &text)),
        _ => drop(kitti360::parse_cam_to_pose(path, &text)),
    }
}

/// The safetensors + sidecar loaders of the diffusion model and the refiner. The input is a
/// 4-byte little-endian sidecar length, the sidecar JSON, then the weights.
pub fn model_loader(data: &[u8]) {
    let Some((len, rest)) = data.split_first_chunk::<4>() else {
        return;
    };
    let len = (u32::from_le_bytes(*len) as usize).min(rest.len());
    let (sidecar, weights) = rest.split_at(len);
    let sidecar = String::from_utf8_lossy(sidecar);
    let _ = CompletionModel::from_bytes(weights, &sidecar);
    let _ = RefinerModel::from_bytes(weights, &sidecar);
}
