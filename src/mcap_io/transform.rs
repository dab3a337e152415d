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
    let translation_ok = [t.x, t.y, t.z]
        .iter()
        .all(|c| c.is_finite() && c.abs() <= crate::geometry::MAX_COORDINATE_M);
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if !(translation_ok && norm.is_finite() && norm > 1e-6) {
        return Err(Error::invalid(format!(
            "{what}: transform {} → {} is not a pose (translation ({}, {}, {}), rotation ({}, {}, {}, {}))",
            msg.parent_frame_id, msg.child_frame_id, t.x, t.y, t.z, q.x, q.y, q.z, q.w
        )));
    }
    let rotation =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
    Ok(DecodedTransform {
        parent: msg.parent_frame_id,
        child: msg.child_frame_id,
        timestamp_nanos: msg.timestamp.map(|t| t.total_nanos()).unwrap_or(0),
        parent_from_child: Pose::from_translation_rotation(
            nalgebra::Vector3::new(t.x, t.y, t.z),
            rotation,
        ),
    })
}
