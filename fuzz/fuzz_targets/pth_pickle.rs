//! See `mcstereo_fuzz::readers::pth_pickle`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::pth_pickle(data));
