//! [`Cloud`] ↔ `foxglove.PointCloud`. Encoding lays fields out packed (x, y, z, intensity as
//! FLOAT32; label, instance as UINT16; red, green, blue as UINT8) because rerun colours points only
//! from `red/green/blue` fields. Decoding accepts any layout a Foxglove producer may write.

use foxglove::messages::packed_element_field::NumericType;
use foxglove::messages::{
    PackedElementField, PointCloud, Pose as FoxglovePose, Quaternion, Timestamp, Vector3,
};

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::geometry::{Point, Pose};
use crate::labels;

/// How to colour points in the `red/green/blue` fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coloring {
    /// Label colours when labels exist, otherwise an intensity ramp, otherwise height.
    Auto,
    /// A ramp over z between `min` and `max` metres.
    Height { min: f32, max: f32 },
    /// One colour for every point.
    Uniform([u8; 3]),
}

/// Foxglove timestamp of `nanos` since the Unix epoch.
pub fn timestamp(nanos: u64) -> Timestamp {
    let sec = (nanos / 1_000_000_000).min(u32::MAX as u64) as u32;
    Timestamp::new(sec, (nanos % 1_000_000_000) as u32)
}

/// The identity pose with every member present: rerun's `rrd verify` rejects a PointCloud whose
/// `pose.position` is unset.
pub fn identity_pose() -> FoxglovePose {
    FoxglovePose {
        position: Some(Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn field(name: &str, offset: u32, ty: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.to_string(),
        offset,
        r#type: ty as i32,
    }
}

/// Encodes `cloud` as a PointCloud in `frame_id` at `timestamp_nanos`.
pub fn encode_cloud(
    cloud: &Cloud,
    frame_id: &str,
    timestamp_nanos: u64,
    coloring: Coloring,
) -> PointCloud {
    let n = cloud.len();
    let mut fields = vec![
        field("x", 0, NumericType::Float32),
        field("y", 4, NumericType::Float32),
        field("z", 8, NumericType::Float32),
    ];
    let mut offset = 12u32;
    let intensity_offset = cloud.intensity.as_ref().map(|_| {
        fields.push(field("intensity", offset, NumericType::Float32));
        offset += 4;
        offset - 4
    });
    let label_offset = cloud.labels.as_ref().map(|_| {
        fields.push(field("label", offset, NumericType::Uint16));
        fields.push(field("instance", offset + 2, NumericType::Uint16));
        offset += 4;
        offset - 4
    });
    let color_offset = offset;
    fields.push(field("red", offset, NumericType::Uint8));
    fields.push(field("green", offset + 1, NumericType::Uint8));
    fields.push(field("blue", offset + 2, NumericType::Uint8));
    let stride = offset + 3;

    // Each point's bytes written at fixed offsets of its slot (ingest encodes every scan here).
    let mut data = vec![0u8; n * stride as usize];
    // Labelled scans come in runs of one class: the last class's colour saves the table lookup.
    let mut last_color: Option<(u16, [u8; 3])> = None;
    for (i, slot) in data.chunks_exact_mut(stride as usize).enumerate() {
        let p = cloud.points[i];
        slot[0..4].copy_from_slice(&p[0].to_le_bytes());
        slot[4..8].copy_from_slice(&p[1].to_le_bytes());
        slot[8..12].copy_from_slice(&p[2].to_le_bytes());
        if let (Some(at), Some(v)) = (intensity_offset, &cloud.intensity) {
            let at = at as usize;
            slot[at..at + 4].copy_from_slice(&v[i].to_le_bytes());
        }
        let color = match (label_offset, &cloud.labels) {
            (Some(at), Some(v)) => {
                let (at, raw) = (at as usize, v[i]);
                let semantic = labels::semantic(raw);
                slot[at..at + 2].copy_from_slice(&semantic.to_le_bytes());
                slot[at + 2..at + 4].copy_from_slice(&labels::instance(raw).to_le_bytes());
                match (coloring, last_color) {
                    (Coloring::Auto, Some((class, rgb))) if class == semantic => rgb,
                    (Coloring::Auto, _) => {
                        let rgb = labels::color(semantic);
                        last_color = Some((semantic, rgb));
                        rgb
                    }
                    _ => point_color(cloud, i, coloring),
                }
            }
            _ => point_color(cloud, i, coloring),
        };
        let at = color_offset as usize;
        slot[at..at + 3].copy_from_slice(&color);
    }
    PointCloud {
        timestamp: Some(timestamp(timestamp_nanos)),
        frame_id: frame_id.to_string(),
        pose: Some(identity_pose()),
        point_stride: stride,
        fields,
        data: data.into(),
    }
}

/// The colour of point `i` of `cloud` under `coloring`, whichever encoding carries it.
pub fn point_color(cloud: &Cloud, i: usize, coloring: Coloring) -> [u8; 3] {
    let raw_label = cloud.labels.as_ref().map(|v| v[i]);
    let intensity = cloud.intensity.as_ref().map(|v| v[i]);
    let (zmin, zmax) = match coloring {
        Coloring::Height { min, max } => (min, max),
        _ => (-3.0, 5.0),
    };
    match (coloring, raw_label, intensity) {
        (Coloring::Uniform(c), _, _) => c,
        (Coloring::Auto, Some(raw), _) => labels::color(labels::semantic(raw)),
        (Coloring::Auto, None, Some(v)) => labels::intensity_color(v),
        _ => labels::ramp((cloud.points[i][2] - zmin) / (zmax - zmin)),
    }
}

/// How a channel's clouds are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudEncoding {
    /// `foxglove.PointCloud` in protobuf (what `ingest` writes).
    Protobuf,
    /// `sensor_msgs/msg/PointCloud2` in CDR (ROS 2 logs).
    Ros2,
}

/// Decodes a cloud message of either encoding, after checking its channel.
pub fn decode_message(
    channel: &super::ChannelInfo,
    data: &[u8],
    what: &str,
) -> Result<DecodedCloud> {
    match check_point_cloud_channel(channel)? {
        CloudEncoding::Protobuf => decode_cloud(data, what),
        CloudEncoding::Ros2 => super::ros2::decode_point_cloud2(data, what),
    }
}

/// A decoded PointCloud: the cloud in `frame_id` coordinates (the message's pose applied).
#[derive(Debug, Clone)]
pub struct DecodedCloud {
    pub frame_id: String,
    pub timestamp_nanos: u64,
    pub cloud: Cloud,
    /// Points dropped for a non-finite coordinate (a PointCloud2 with `is_dense: false`).
    pub dropped_non_finite: usize,
}

/// A field's byte size and a reader of its little-endian value as f64.
type FieldReader = (usize, fn(&[u8]) -> f64);

fn reader_for(ty: i32) -> Option<FieldReader> {
    let t = NumericType::try_from(ty).ok()?;
    Some(match t {
        NumericType::Uint8 => (1, |b| b[0] as f64),
        NumericType::Int8 => (1, |b| b[0] as i8 as f64),
        NumericType::Uint16 => (2, |b| u16::from_le_bytes([b[0], b[1]]) as f64),
        NumericType::Int16 => (2, |b| i16::from_le_bytes([b[0], b[1]]) as f64),
        NumericType::Uint32 => (4, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        NumericType::Int32 => (4, |b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        NumericType::Float32 => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        NumericType::Float64 => (8, |b| {
            f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
        }),
        NumericType::Unknown => return None,
    })
}

/// The encoding of `channel`'s clouds: protobuf `foxglove.PointCloud` or CDR
/// `sensor_msgs/msg/PointCloud2`. Anything else is an error naming the topic and what it
/// carries instead.
pub fn check_point_cloud_channel(channel: &super::ChannelInfo) -> Result<CloudEncoding> {
    use super::{ros2, topics};
    match (channel.schema_name(), channel.message_encoding.as_str()) {
        (topics::POINT_CLOUD_SCHEMA, topics::PROTOBUF) => Ok(CloudEncoding::Protobuf),
        (ros2::POINT_CLOUD2_SCHEMA, ros2::CDR) => Ok(CloudEncoding::Ros2),
        (name, encoding) => Err(Error::invalid(format!(
            "{}: schema {name:?} ({encoding}) is neither a protobuf foxglove.PointCloud nor a CDR sensor_msgs/msg/PointCloud2",
            channel.topic
        ))),
    }
}

/// Decodes a PointCloud message body. `what` names the message in errors ("/velodyne/points message 3").
pub fn decode_cloud(bytes: &[u8], what: &str) -> Result<DecodedCloud> {
    let msg: PointCloud = prost::Message::decode(bytes)
        .map_err(|e| Error::invalid(format!("{what}: not a foxglove.PointCloud: {e}")))?;
    cloud_from_message(&msg, what)
}

/// Converts a decoded PointCloud into a [`Cloud`], validating its layout.
pub fn cloud_from_message(msg: &PointCloud, what: &str) -> Result<DecodedCloud> {
    let stride = msg.point_stride as usize;
    let bad = |m: String| Error::invalid(format!("{what}: {m}"));
    if stride == 0 {
        return Err(bad("point_stride is 0".into()));
    }
    if !msg.data.len().is_multiple_of(stride) {
        return Err(bad(format!(
            "{} data bytes is not a multiple of point_stride {stride}",
            msg.data.len()
        )));
    }
    let n = msg.data.len() / stride;
    let find = |name: &str| -> Result<Option<FieldReader>> {
        let Some(f) = msg.fields.iter().find(|f| f.name == name) else {
            return Ok(None);
        };
        let (size, read) = reader_for(f.r#type)
            .ok_or_else(|| bad(format!("field {name} has unknown type {}", f.r#type)))?;
        if f.offset as usize + size > stride {
            return Err(bad(format!(
                "field {name} at offset {} does not fit in stride {stride}",
                f.offset
            )));
        }
        Ok(Some((f.offset as usize, read)))
    };
    let (x, y) = (find("x")?, find("y")?);
    let z = find("z")?;
    let (Some(x), Some(y)) = (x, y) else {
        return Err(bad("no x and y fields".into()));
    };
    let intensity_field = find("intensity")?;
    let label_field = find("label")?;
    let instance_field = find("instance")?;
    let data = &msg.data[..];
    let is_f32 = |name: &str| {
        msg.fields
            .iter()
            .any(|f| f.name == name && f.r#type == NumericType::Float32 as i32)
    };
    let points: Vec<Point> = match z {
        // The common layout (every producer we know): packed FLOAT32 x, y, z.
        Some(z) if is_f32("x") && is_f32("y") && is_f32("z") => {
            let f = |rec: &[u8], o: usize| {
                f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]])
            };
            data.chunks_exact(stride)
                .map(|rec| [f(rec, x.0), f(rec, y.0), f(rec, z.0)])
                .collect()
        }
        _ => data
            .chunks_exact(stride)
            .map(|rec| {
                [
                    (x.1)(&rec[x.0..]) as f32,
                    (y.1)(&rec[y.0..]) as f32,
                    z.map(|(o, r)| r(&rec[o..]) as f32).unwrap_or(0.0),
                ]
            })
            .collect(),
    };
    if let Some((i, p)) = crate::geometry::first_bad_point(&points) {
        return Err(bad(format!(
            "point {i} is {p:?}; coordinates must be finite and within ±{} m",
            crate::geometry::MAX_COORDINATE_M
        )));
    }
    let intensity =
        intensity_field.map(|(o, r)| (0..n).map(|i| r(&data[i * stride + o..]) as f32).collect());
    let labels = label_field.map(|(o, r)| {
        (0..n)
            .map(|i| {
                let semantic = r(&data[i * stride + o..]) as u32 & 0xFFFF;
                let instance = instance_field
                    .map(|(io, ir)| ir(&data[i * stride + io..]) as u32)
                    .unwrap_or(0);
                semantic | (instance << 16)
            })
            .collect()
    });
    let mut cloud = Cloud {
        points,
        intensity,
        labels,
    };
    if let Some(pose) = msg.pose.as_ref() {
        let frame_from_cloud = pose_from_message(pose);
        if frame_from_cloud != Pose::identity() {
            cloud = cloud.transformed(&frame_from_cloud);
        }
    }
    let timestamp_nanos = msg.timestamp.map(|t| t.total_nanos()).unwrap_or(0);
    Ok(DecodedCloud {
        frame_id: msg.frame_id.clone(),
        timestamp_nanos,
        cloud,
        dropped_non_finite: 0,
    })
}

/// A Foxglove pose as a [`Pose`] (missing members are identity).
pub fn pose_from_message(pose: &FoxglovePose) -> Pose {
    let t = pose
        .position
        .as_ref()
        .map(|v| nalgebra::Vector3::new(v.x, v.y, v.z))
        .unwrap_or_default();
    let q = pose
        .orientation
        .as_ref()
        .map(|q| {
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
        })
        .unwrap_or_else(nalgebra::UnitQuaternion::identity);
    if t == nalgebra::Vector3::zeros() && q == nalgebra::UnitQuaternion::identity() {
        return Pose::identity();
    }
    Pose::from_translation_rotation(t, q)
}

/// Points only, for stages that need no other field.
pub fn points_of(decoded: &DecodedCloud) -> &[Point] {
    &decoded.cloud.points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_labels() {
        let cloud = Cloud {
            points: vec![[1.0, 2.0, 3.0], [-4.5, 0.25, -1.0]],
            intensity: Some(vec![0.5, 0.0]),
            labels: Some(vec![40, (3 << 16) | 252]),
        };
        let msg = encode_cloud(&cloud, "velodyne", 1_500_000_000_123, Coloring::Auto);
        assert_eq!(msg.point_stride, 23);
        let bytes = prost::Message::encode_to_vec(&msg);
        let back = decode_cloud(&bytes, "test").unwrap();
        assert_eq!(back.cloud, cloud);
        assert_eq!(back.timestamp_nanos, 1_500_000_000_123);
        assert_eq!(back.frame_id, "velodyne");
    }

    #[test]
    fn rejects_bad_layouts() {
        let mut msg = encode_cloud(
            &Cloud::from_points(vec![[0.0; 3]; 3]),
            "velodyne",
            0,
            Coloring::Auto,
        );
        msg.data = msg.data.slice(0..msg.data.len() - 1);
        assert!(
            cloud_from_message(&msg, "m")
                .unwrap_err()
                .to_string()
                .contains("not a multiple")
        );
        assert!(decode_cloud(b"\xff\xff\xff", "m").is_err());
    }
}
