//! The KITTI `.bin` scan and `.label` decoders.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::kitti_binary(data));
