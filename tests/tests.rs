//! Integration tests: each runs the real `lidar-mcap` binary on real files in a fresh temp folder.

mod util;

mod agreement;
mod complete;
mod eval;
mod fuzz_smoke;
mod hostile;
mod ingest;
mod map;
mod merge;
mod model;
mod occupancy;
mod pinned;
mod simulate;
mod surface;
