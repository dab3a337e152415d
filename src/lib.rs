//! lidar-mcap: LiDAR driving datasets → MCAP, ground-truth maps, and diffusion scene completion.
//!
//! Data flows: [`dataset`] readers → [`cloud::Scan`]s → [`mcap_io`] → [`stages`] (ingest, map,
//! complete, eval) → the `lidar-mcap` CLI. The learned model lives in [`model`].
//!
//! ```no_run
//! use lidar_mcap::dataset::{ReadOptions, SemanticKittiSequence};
//! use lidar_mcap::mcap_io::McapOptions;
//! use lidar_mcap::stages::ingest::ingest;
//!
//! let seq = SemanticKittiSequence::open("kitti".as_ref(), "00", &ReadOptions::default())?;
//! let summary = ingest(&seq, "00.mcap".as_ref(), &McapOptions::default(), &mut |_, _| {})?;
//! println!("{} scans at {:.0} MB/s", summary.scans, summary.megabytes_per_second());
//! # Ok::<(), lidar_mcap::Error>(())
//! ```
pub mod atomic;
pub mod bench;
pub mod cloud;
pub mod dataset;
pub mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod geometry;
pub mod input;
pub mod labels;
pub mod map;
pub mod mcap_io;
pub mod metrics;
pub mod model;
pub mod runs;
pub mod sim;
pub mod spatial;
pub mod stages;

pub use error::{Error, Result};

#[cfg(feature = "python")]
pub mod python;
