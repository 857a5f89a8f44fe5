//! See `mcstereo_fuzz::cli_files::merge`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::cli_files::merge(data));
