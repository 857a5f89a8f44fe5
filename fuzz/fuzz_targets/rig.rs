//! See `mcstereo_fuzz::readers::rig`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::rig(data));
