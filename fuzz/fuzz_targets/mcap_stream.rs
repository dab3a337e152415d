//! The streaming MCAP reader as the stages use it: every event, offered to the scan / pose
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::mcap_stream(data));
