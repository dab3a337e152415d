//! ROS 2 messages in MCAP: `sensor_msgs/msg/PointCloud2` clouds and `tf2_msgs/msg/TFMessage`
//! transforms, CDR-encoded (rosbag2's default storage, kitti2mcap, Autoware, Foxglove's bridge).
//!
//! CDR itself is `cdr-encoding` (the serde codec RustDDS and ros2-client use); this module adds
//! what a bag adds around it: the 4-byte encapsulation header that says the byte order, and the
//! message definitions a `ros2msg` schema carries.

pub mod point_cloud2;
pub mod tf;

use byteorder::{BigEndian, LittleEndian};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub use point_cloud2::{decode_point_cloud2, encode_point_cloud2};
pub use tf::{TfTree, decode_tf_message};

/// Schema encoding of ROS 2 message definitions, and the message encoding of their messages.
pub const ROS2MSG: &str = "ros2msg";
pub const CDR: &str = "cdr";
pub const POINT_CLOUD2_SCHEMA: &str = "sensor_msgs/msg/PointCloud2";
pub const TF_MESSAGE_SCHEMA: &str = "tf2_msgs/msg/TFMessage";
/// Where ROS 2 publishes transforms that change, and those that never do.
pub const TF_TOPIC: &str = "/tf";
pub const TF_STATIC_TOPIC: &str = "/tf_static";

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch; a stamp before 1970 (negative `sec`) is an error.
    pub fn nanos(&self, what: &str) -> Result<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return Err(Error::invalid(format!(
                "{what}: stamp {}.{:09} s is not a time after 1970",
                self.sec, self.nanosec
            )));
        }
        Ok(self.sec as u64 * 1_000_000_000 + self.nanosec as u64)
    }

    pub fn from_nanos(nanos: u64) -> Self {
        Self {
            sec: (nanos / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (nanos % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// Byte order of a CDR payload, from its encapsulation header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    Little,
    Big,
}

/// Decodes a CDR message: the encapsulation header (`00 01` little-endian, `00 00` big-endian,
/// then two option bytes) and the payload after it, which is aligned from its own start.
pub fn from_cdr<'de, T: Deserialize<'de>>(bytes: &'de [u8], what: &str) -> Result<T> {
    let (order, payload) = encapsulation(bytes, what)?;
    let decoded = match order {
        ByteOrder::Little => cdr_encoding::from_bytes::<T, LittleEndian>(payload),
        ByteOrder::Big => cdr_encoding::from_bytes::<T, BigEndian>(payload),
    };
    decoded
        .map(|(value, _)| value)
        .map_err(|e| Error::invalid(format!("{what}: not a valid CDR message: {e}")))
}

/// The byte order and payload of a CDR message.
pub fn encapsulation<'a>(bytes: &'a [u8], what: &str) -> Result<(ByteOrder, &'a [u8])> {
    let Some((head, payload)) = bytes.split_first_chunk::<4>() else {
        return Err(Error::invalid(format!(
            "{what}: {} bytes is too short for a CDR message (4-byte encapsulation header)",
            bytes.len()
        )));
    };
    let order = match [head[0], head[1]] {
        [0, 1] => ByteOrder::Little,
        [0, 0] => ByteOrder::Big,
        id => {
            return Err(Error::invalid(format!(
                "{what}: encapsulation {:02x}{:02x} is not plain CDR (00 00 big-endian or 00 01 little-endian)",
                id[0], id[1]
            )));
        }
    };
    Ok((order, payload))
}

/// Encodes `value` as a little-endian CDR message with its encapsulation header.
pub fn to_cdr<T: Serialize>(value: &T) -> Result<Vec<u8>> {
    let mut bytes = vec![0, 1, 0, 0];
    let payload = cdr_encoding::to_vec::<T, LittleEndian>(value)
        .map_err(|e| Error::invalid(format!("encoding CDR: {e}")))?;
    bytes.extend_from_slice(&payload);
    Ok(bytes)
}

/// The `ros2msg` schema of `sensor_msgs/msg/PointCloud2`: its definition and those of the types
/// it uses, in the concatenated form rosbag2 writes (readers such as `mcap-ros2-support` and
/// Foxglove decode messages from it).
pub const POINT_CLOUD2_DEFINITION: &str = "\
std_msgs/Header header
uint32 height
uint32 width
sensor_msgs/PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8=1
uint8 UINT8=2
uint8 INT16=3
uint8 UINT16=4
uint8 INT32=5
uint8 UINT32=6
uint8 FLOAT32=7
uint8 FLOAT64=8
string name
uint32 offset
uint8 datatype
uint32 count
";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encapsulation_names_the_byte_order_and_refuses_the_rest() {
        assert_eq!(
            encapsulation(&[0, 1, 0, 0, 9], "m").unwrap(),
            (ByteOrder::Little, &[9u8][..])
        );
        assert_eq!(encapsulation(&[0, 0, 0, 0], "m").unwrap().0, ByteOrder::Big);
        let e = encapsulation(&[0, 3, 0, 0], "/points message 2")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/points message 2") && e.contains("0003"), "{e}");
        assert!(
            encapsulation(&[0, 1], "m")
                .unwrap_err()
                .to_string()
                .contains("too short")
        );
    }

    #[test]
    fn headers_round_trip_in_both_byte_orders() {
        let h = Header {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 5,
            },
            frame_id: "velodyne".into(),
        };
        let le = to_cdr(&h).unwrap();
        assert_eq!(from_cdr::<Header>(&le, "m").unwrap(), h);
        let mut be = vec![0, 0, 0, 0];
        be.extend(cdr_encoding::to_vec::<Header, BigEndian>(&h).unwrap());
        assert_eq!(from_cdr::<Header>(&be, "m").unwrap(), h);
        assert_ne!(le, be);
        assert_eq!(h.stamp.nanos("m").unwrap(), 1_700_000_000_000_000_005);
        assert!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .nanos("m")
            .is_err()
        );
    }
}
