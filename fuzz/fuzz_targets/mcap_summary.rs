//! The summary-section reader (`info`, and every stage before its streaming pass).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::mcap_summary(data));
