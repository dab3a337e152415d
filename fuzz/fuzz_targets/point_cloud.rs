//! The foxglove.PointCloud decoder.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::point_cloud(data));
