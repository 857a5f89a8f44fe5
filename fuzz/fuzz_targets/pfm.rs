//! A PFM disparity file (Middlebury, Scene Flow ground truth) read by `io::read_pfm`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::io::read_pfm;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("disparity.pfm", data);
    if let Err(e) = read_pfm(&path) {
        assert_names(&e, &path);
    }
});
