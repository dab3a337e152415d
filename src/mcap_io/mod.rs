//! MCAP I/O: topics and names, Foxglove message encoding, a streaming reader and an atomic writer.

pub mod pointcloud;
pub mod read;
pub mod topics;
pub mod transform;
pub mod write;

pub use pointcloud::{Coloring, DecodedCloud, decode_cloud, encode_cloud};
pub use read::{ChannelInfo, InputEvent, McapInput, copy_record};
pub use write::{McapOptions, McapOutput};
