//! The ROS 2 TFMessage (CDR) decoder and the tf2 tree.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::tf_message(data));
