//! See `mcstereo_fuzz::readers::npy`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::npy(data));
