//! See `mcstereo_fuzz::readers::kitti_png`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mcstereo_fuzz::readers::kitti_png(data));
