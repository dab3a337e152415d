//! `sensor_msgs/msg/PointCloud2` ↔ [`Cloud`]. Decoding takes any layout a driver writes: x, y, z
//! of any numeric type (FLOAT32 or FLOAT64 in practice), optional intensity and label fields,
//! other fields (ring, time, …) ignored, padding between points and rows, either byte order
//! for the CDR and for the point data. Points with a non-finite coordinate (what `is_dense:
//! false` announces: no return) are dropped and counted. Encoding writes x, y, z and a packed
//! `rgb` as FLOAT32, the layout RViz and Foxglove colour points from.

use serde::{Deserialize, Serialize};

use super::{Header, Time, from_cdr, to_cdr};
use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::geometry::{MAX_COORDINATE_M, Point};
use crate::mcap_io::pointcloud::{Coloring, DecodedCloud, point_color};

/// `sensor_msgs/msg/PointField`; `datatype` uses ROS's numbering (INT8 = 1 … FLOAT64 = 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, its data borrowed from the message bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
    pub is_dense: bool,
}

pub const UINT16: u8 = 4;
pub const FLOAT32: u8 = 7;

/// Byte size of a ROS PointField datatype.
fn datatype_size(datatype: u8) -> Option<usize> {
    Some(match datatype {
        1 | 2 => 1,
        3 | 4 => 2,
        5..=7 => 4,
        8 => 8,
        _ => return None,
    })
}

/// One field of a point record: its offset, type and byte order.
#[derive(Debug, Clone, Copy)]
struct FieldReader {
    offset: usize,
    datatype: u8,
    big_endian: bool,
}

impl FieldReader {
    fn read(&self, record: &[u8]) -> f64 {
        let b = &record[self.offset..];
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let bytes: [u8; $n] = b[..$n].try_into().expect("checked against point_step");
                if self.big_endian {
                    <$t>::from_be_bytes(bytes) as f64
                } else {
                    <$t>::from_le_bytes(bytes) as f64
                }
            }};
        }
        match self.datatype {
            1 => b[0] as i8 as f64,
            2 => b[0] as f64,
            3 => num!(i16, 2),
            4 => num!(u16, 2),
            5 => num!(i32, 4),
            6 => num!(u32, 4),
            7 => num!(f32, 4),
            _ => num!(f64, 8),
        }
    }
}

/// Decodes a PointCloud2 message (with its CDR encapsulation). `what` names the message in
/// errors ("/velodyne_points message 3").
pub fn decode_point_cloud2(bytes: &[u8], what: &str) -> Result<DecodedCloud> {
    let msg: PointCloud2 = from_cdr(bytes, what)?;
    cloud_from_point_cloud2(&msg, what)
}

/// Converts a PointCloud2 into a [`Cloud`], validating its layout.
pub fn cloud_from_point_cloud2(msg: &PointCloud2, what: &str) -> Result<DecodedCloud> {
    let bad = |m: String| Error::invalid(format!("{what}: {m}"));
    let n = msg.width as u64 * msg.height as u64;
    let step = msg.point_step as usize;
    if n > 0 && step == 0 {
        return Err(bad(format!(
            "point_step is 0 for {} × {} points",
            msg.width, msg.height
        )));
    }
    let row_bytes = msg.width as u64 * step as u64;
    if msg.height > 0 && (msg.row_step as u64) < row_bytes {
        return Err(bad(format!(
            "row_step {} is less than width {} × point_step {step}",
            msg.row_step, msg.width
        )));
    }
    let needed = if msg.height == 0 {
        0
    } else {
        (msg.height as u64 - 1) * msg.row_step as u64 + row_bytes
    };
    if (msg.data.len() as u64) < needed {
        return Err(bad(format!(
            "data is {} bytes; height {} × row_step {} needs {needed}",
            msg.data.len(),
            msg.height,
            msg.row_step
        )));
    }
    let find = |name: &str| -> Result<Option<FieldReader>> {
        let Some(f) = msg.fields.iter().find(|f| f.name == name) else {
            return Ok(None);
        };
        let size = datatype_size(f.datatype)
            .ok_or_else(|| bad(format!("field {name} has unknown datatype {}", f.datatype)))?;
        if f.offset as usize + size > step {
            return Err(bad(format!(
                "field {name} at offset {} ({size} bytes) does not fit in point_step {step}",
                f.offset
            )));
        }
        Ok(Some(FieldReader {
            offset: f.offset as usize,
            datatype: f.datatype,
            big_endian: msg.is_bigendian,
        }))
    };
    let (Some(x), Some(y), Some(z)) = (find("x")?, find("y")?, find("z")?) else {
        return Err(bad("no x, y and z fields".into()));
    };
    let intensity_field = find("intensity")?;
    let label_field = find("label")?;
    let instance_field = find("instance")?;

    let records = (0..msg.height as usize).flat_map(|row| {
        let start = row * msg.row_step as usize;
        msg.data[start..start + row_bytes as usize].chunks_exact(step.max(1))
    });
    let mut points: Vec<Point> = Vec::with_capacity(n.min(1 << 24) as usize);
    let mut intensity = intensity_field.map(|_| Vec::with_capacity(points.capacity()));
    let mut labels = label_field.map(|_| Vec::with_capacity(points.capacity()));
    let mut dropped = 0usize;
    for (i, rec) in records.enumerate() {
        let p = [x.read(rec), y.read(rec), z.read(rec)];
        if p.iter().any(|c| !c.is_finite()) {
            dropped += 1;
            continue;
        }
        if p.iter().any(|c| c.abs() > MAX_COORDINATE_M) {
            return Err(bad(format!(
                "point {i} is {p:?}; coordinates must be within ±{MAX_COORDINATE_M} m"
            )));
        }
        points.push([p[0] as f32, p[1] as f32, p[2] as f32]);
        if let (Some(v), Some(f)) = (intensity.as_mut(), intensity_field) {
            v.push(f.read(rec) as f32);
        }
        if let (Some(v), Some(f)) = (labels.as_mut(), label_field) {
            let semantic = f.read(rec) as u32 & 0xFFFF;
            let instance = instance_field.map(|f| f.read(rec) as u32).unwrap_or(0);
            v.push(semantic | (instance << 16));
        }
    }
    Ok(DecodedCloud {
        frame_id: msg.header.frame_id.clone(),
        timestamp_nanos: msg.header.stamp.nanos(what)?,
        cloud: Cloud {
            points,
            intensity,
            labels,
        },
        dropped_non_finite: dropped,
    })
}

/// Encodes `cloud` as a little-endian PointCloud2 in `frame_id` at `timestamp_nanos`, one
/// unordered row, in the layout `encode_cloud` gives a foxglove.PointCloud: x, y, z (FLOAT32),
/// intensity (FLOAT32) and label, instance (UINT16) where the cloud has them, then `rgb`
/// (0x00RRGGBB in a FLOAT32's bits, the convention RViz and Foxglove colour points from).
pub fn encode_point_cloud2(
    cloud: &Cloud,
    frame_id: &str,
    timestamp_nanos: u64,
    coloring: Coloring,
) -> Result<Vec<u8>> {
    let field = |name: &str, offset: u32, datatype: u8| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let mut fields = vec![
        field("x", 0, FLOAT32),
        field("y", 4, FLOAT32),
        field("z", 8, FLOAT32),
    ];
    let mut step = 12;
    if cloud.intensity.is_some() {
        fields.push(field("intensity", step, FLOAT32));
        step += 4;
    }
    if cloud.labels.is_some() {
        fields.push(field("label", step, UINT16));
        fields.push(field("instance", step + 2, UINT16));
        step += 4;
    }
    fields.push(field("rgb", step, FLOAT32));
    step += 4;
    let mut data = Vec::with_capacity(cloud.len() * step as usize);
    for (i, p) in cloud.points.iter().enumerate() {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(v) = &cloud.intensity {
            data.extend_from_slice(&v[i].to_le_bytes());
        }
        if let Some(v) = &cloud.labels {
            data.extend_from_slice(&crate::labels::semantic(v[i]).to_le_bytes());
            data.extend_from_slice(&crate::labels::instance(v[i]).to_le_bytes());
        }
        let [r, g, b] = point_color(cloud, i, coloring);
        let packed = (r as u32) << 16 | (g as u32) << 8 | b as u32;
        data.extend_from_slice(&packed.to_le_bytes());
    }
    let too_many = || Error::invalid(format!("{} points do not fit one PointCloud2", cloud.len()));
    let width = u32::try_from(cloud.len()).map_err(|_| too_many())?;
    let row_step = u32::try_from(data.len()).map_err(|_| too_many())?;
    to_cdr(&PointCloud2 {
        header: Header {
            stamp: Time::from_nanos(timestamp_nanos),
            frame_id: frame_id.into(),
        },
        height: 1,
        width,
        fields,
        is_bigendian: false,
        point_step: step,
        row_step,
        data: &data,
        is_dense: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message<'a>(
        fields: Vec<PointField>,
        step: u32,
        data: &'a [u8],
        big: bool,
    ) -> PointCloud2<'a> {
        let width = data.len() as u32 / step.max(1);
        PointCloud2 {
            header: Header {
                stamp: Time {
                    sec: 10,
                    nanosec: 20,
                },
                frame_id: "lidar".into(),
            },
            height: 1,
            width,
            fields,
            is_bigendian: big,
            point_step: step,
            row_step: width * step,
            data,
            is_dense: false,
        }
    }

    fn f(name: &str, offset: u32, datatype: u8) -> PointField {
        PointField {
            name: name.into(),
            offset,
            datatype,
            count: 1,
        }
    }

    #[test]
    fn round_trips_what_it_writes() {
        let cloud = Cloud::from_points(vec![[1.0, -2.0, 3.5], [0.0, 0.25, -1.0]]);
        let bytes = encode_point_cloud2(
            &cloud,
            "velodyne",
            1_000_000_007,
            Coloring::Uniform([1, 2, 3]),
        )
        .unwrap();
        let back = decode_point_cloud2(&bytes, "m").unwrap();
        assert_eq!(back.cloud.points, cloud.points);
        assert_eq!(back.frame_id, "velodyne");
        assert_eq!(back.timestamp_nanos, 1_000_000_007);
        let msg: PointCloud2 = from_cdr(&bytes, "m").unwrap();
        let rgb = u32::from_le_bytes(msg.data[12..16].try_into().unwrap());
        assert_eq!(rgb, 0x010203);
    }

    #[test]
    fn labels_and_intensity_survive_the_round_trip() {
        let cloud = Cloud {
            points: vec![[1.0, 2.0, 3.0], [-4.5, 0.25, -1.0]],
            intensity: Some(vec![0.5, 0.0]),
            labels: Some(vec![40, (3 << 16) | 252]),
        };
        let bytes = encode_point_cloud2(&cloud, "velodyne", 5, Coloring::Auto).unwrap();
        assert_eq!(decode_point_cloud2(&bytes, "m").unwrap().cloud, cloud);
    }

    #[test]
    fn reads_float64_big_endian_padded_layouts_and_drops_nan_points() {
        // x, y, z FLOAT64 big-endian, a ring UINT16 and 6 bytes of padding: 32-byte points.
        let mut data = Vec::new();
        for p in [[1.5f64, 2.0, -3.0], [f64::NAN, 0.0, 0.0], [4.0, 5.0, 6.25]] {
            for c in p {
                data.extend_from_slice(&c.to_be_bytes());
            }
            data.extend_from_slice(&7u16.to_be_bytes());
            data.extend_from_slice(&[0; 6]);
        }
        let fields = vec![f("x", 0, 8), f("y", 8, 8), f("z", 16, 8), f("ring", 24, 4)];
        let msg = message(fields, 32, &data, true);
        let decoded = cloud_from_point_cloud2(&msg, "m").unwrap();
        assert_eq!(
            decoded.cloud.points,
            vec![[1.5, 2.0, -3.0], [4.0, 5.0, 6.25]]
        );
        assert_eq!(decoded.dropped_non_finite, 1);
        assert_eq!(decoded.timestamp_nanos, 10_000_000_020);
    }

    #[test]
    fn reads_intensity_and_labels_and_row_padding() {
        // Two rows of one 16-byte point each, rows padded to 20 bytes.
        let mut data = Vec::new();
        for (p, i, l) in [([1f32, 2., 3.], 0.5f32, 40u16), ([4., 5., 6.], 1.0, 10)] {
            for c in p {
                data.extend_from_slice(&c.to_le_bytes());
            }
            data.extend_from_slice(&((i * 255.0) as u8).to_le_bytes());
            data.extend_from_slice(&[0]);
            data.extend_from_slice(&l.to_le_bytes());
            data.extend_from_slice(&[9; 4]);
        }
        let fields = vec![
            f("x", 0, 7),
            f("y", 4, 7),
            f("z", 8, 7),
            f("intensity", 12, 2),
            f("label", 14, 4),
        ];
        let mut msg = message(fields, 16, &data, false);
        msg.width = 1;
        msg.height = 2;
        msg.row_step = 20;
        let decoded = cloud_from_point_cloud2(&msg, "m").unwrap();
        assert_eq!(decoded.cloud.points, vec![[1., 2., 3.], [4., 5., 6.]]);
        assert_eq!(decoded.cloud.intensity, Some(vec![127.0, 255.0]));
        assert_eq!(decoded.cloud.labels, Some(vec![40, 10]));
    }

    #[test]
    fn bad_layouts_are_errors_that_name_the_message() {
        let data = [0u8; 24];
        let xyz = || vec![f("x", 0, 7), f("y", 4, 7), f("z", 8, 7)];
        let cases: Vec<(PointCloud2, &str)> = vec![
            (
                PointCloud2 {
                    point_step: 0,
                    width: 2,
                    ..message(xyz(), 12, &data, false)
                },
                "point_step is 0",
            ),
            (
                message(
                    vec![f("x", 0, 7), f("y", 4, 7), f("z", 10, 7)],
                    12,
                    &data,
                    false,
                ),
                "does not fit",
            ),
            (
                message(vec![f("x", 0, 7), f("y", 4, 7)], 12, &data, false),
                "no x, y and z",
            ),
            (
                message(
                    vec![f("x", 0, 9), f("y", 4, 7), f("z", 8, 7)],
                    12,
                    &data,
                    false,
                ),
                "unknown datatype 9",
            ),
            (
                PointCloud2 {
                    width: 3,
                    ..message(xyz(), 12, &data, false)
                },
                "row_step",
            ),
            (
                PointCloud2 {
                    height: 5,
                    ..message(xyz(), 12, &data, false)
                },
                "needs",
            ),
        ];
        for (msg, expected) in cases {
            let e = cloud_from_point_cloud2(&msg, "/points message 4")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("/points message 4") && e.contains(expected),
                "{e}"
            );
        }
        let bytes = encode_point_cloud2(
            &Cloud::from_points(vec![[0.0; 3]; 4]),
            "f",
            0,
            Coloring::Auto,
        )
        .unwrap();
        for cut in [3, 10, 30, bytes.len() - 1] {
            let e = decode_point_cloud2(&bytes[..cut], "/points message 0").unwrap_err();
            assert!(e.to_string().contains("/points message 0"), "{e}");
        }
    }
}
