//! The safetensors + sidecar loaders of the diffusion model and the refiner. The input is a
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lidar_mcap::fuzzing::model_loader(data));
