//! An input image (PNG, JPEG, BMP, TIFF, PNM, told apart by content) read by
//! `io::load_image` with its limits.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::io::load_image;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("image", data);
    if let Err(e) = load_image(&path) {
        assert_names(&e, &path);
    }
});
