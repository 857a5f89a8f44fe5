//! A `.npy` array read as a disparity map and as float32 and int64 arrays.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::io::{read_npy_map, read_npy_f32, read_npy_i64};
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("array.npy", data);
    if let Err(e) = read_npy_map(&path) {
        assert_names(&e, &path);
    }
    if let Err(e) = read_npy_f32(&path) {
        assert_names(&e, &path);
    }
    if let Err(e) = read_npy_i64(&path) {
        assert_names(&e, &path);
    }
});
