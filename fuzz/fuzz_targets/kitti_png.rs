//! A KITTI 16-bit disparity PNG read by `io::read_kitti_png`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::io::read_kitti_png;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("disparity.png", data);
    if let Err(e) = read_kitti_png(&path) {
        assert_names(&e, &path);
    }
});
