//! MCAP I/O: topic and metadata names (only in `topics`), Foxglove message encoding, a streaming
//! reader with CRC checks, summary reads, the one timestamp join, typed metadata records, and
//! an atomic writer.

pub mod check;
pub mod guard;
pub mod pairing;
pub mod pointcloud;
pub mod read;
pub mod records;
pub mod ros2;
pub mod summary;
pub mod topics;
pub mod transform;
pub mod write;

pub use pointcloud::{
    CloudEncoding, Coloring, DecodedCloud, check_point_cloud_channel, decode_cloud, decode_message,
    encode_cloud,
};
pub use read::{ChannelInfo, InputEvent, McapInput, copy_record, for_each_event};
pub use write::{McapOptions, McapOutput};
