//! See `mcstereo_fuzz::cli_files::pairs`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::cli_files::pairs(data));
