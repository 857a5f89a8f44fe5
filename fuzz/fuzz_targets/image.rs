//! See `mcstereo_fuzz::readers::image`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::image(data));
