//! The text parsers of both layouts: SemanticKITTI `calib.txt`, `poses.txt`, `times.txt`;
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::kitti_text(data));
