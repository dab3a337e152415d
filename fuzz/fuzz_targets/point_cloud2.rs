//! The ROS 2 PointCloud2 (CDR) decoder.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::point_cloud2(data));
