//! `foxglove.FrameTransform` ↔ [`Pose`].

use foxglove::messages::{FrameTransform, Quaternion, Vector3};

use crate::error::{Error, Result};
use crate::geometry::Pose;

/// The transform `parent_from_child` published at `timestamp_nanos`.
pub fn encode_transform(
    parent: &str,
    child: &str,
    parent_from_child: &Pose,
    timestamp_nanos: u64,
) -> FrameTransform {
    let t = parent_from_child.translation();
    let q = parent_from_child.rotation();
    FrameTransform {
        timestamp: Some(super::pointcloud::timestamp(timestamp_nanos)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// A decoded transform.
#[derive(Debug, Clone)]
pub struct DecodedTransform {
    pub parent: String,
    pub child: String,
    pub timestamp_nanos: u64,
    pub parent_from_child: Pose,
}

pub fn decode_transform(bytes: &[u8], what: &str) -> Result<DecodedTransform> {
    let msg: FrameTransform = prost::Message::decode(bytes)
        .map_err(|e| Error::invalid(format!("{what}: not a foxglove.FrameTransform: {e}")))?;
    let t = msg.translation.unwrap_or_default();
    let q = msg.rotation.unwrap_or(Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    });
    let parent_from_child = checked_rigid(
        [t.x, t.y, t.z],
        [q.x, q.y, q.z, q.w],
        &msg.parent_frame_id,
        &msg.child_frame_id,
        what,
    )?;
    Ok(DecodedTransform {
        parent: msg.parent_frame_id,
        child: msg.child_frame_id,
        timestamp_nanos: msg.timestamp.map(|t| t.total_nanos()).unwrap_or(0),
        parent_from_child,
    })
}

/// The pose of a translation and an (unnormalised) quaternion `[x, y, z, w]` as a message
/// carries them, or an error naming the transform if they are not a pose (non-finite, beyond
/// the coordinate bound, or a zero quaternion).
pub fn checked_rigid(
    translation: [f64; 3],
    quaternion: [f64; 4],
    parent: &str,
    child: &str,
    what: &str,
) -> Result<Pose> {
    let [x, y, z] = translation;
    let [qx, qy, qz, qw] = quaternion;
    let translation_ok = translation
        .iter()
        .all(|c| c.is_finite() && c.abs() <= crate::geometry::MAX_COORDINATE_M);
    let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
    if !(translation_ok && norm.is_finite() && norm > 1e-6) {
        return Err(Error::invalid(format!(
            "{what}: transform {parent} → {child} is not a pose (translation ({x}, {y}, {z}), rotation ({qx}, {qy}, {qz}, {qw}))"
        )));
    }
    let rotation =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
    Ok(Pose::from_translation_rotation(
        nalgebra::Vector3::new(x, y, z),
        rotation,
    ))
}
