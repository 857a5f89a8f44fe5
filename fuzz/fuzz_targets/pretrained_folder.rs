//! See `mcstereo_fuzz::readers::pretrained_folder`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::pretrained_folder(data));
