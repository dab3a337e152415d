//! The foxglove.FrameTransform decoder.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::frame_transform(data));
