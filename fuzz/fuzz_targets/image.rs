//! An input image (PNG, JPEG, BMP, TIFF, PNM, told apart by content): its
//! header alone (`io::read_image_header`, what a run checks before any
//! decoding), then the whole image (`io::load_image`), both with their limits.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::io::{load_image, read_image_header};
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("image", data);
    if let Err(e) = read_image_header(&path) {
        assert_names(&e, &path);
    }
    if let Err(e) = load_image(&path) {
        assert_names(&e, &path);
    }
});
