//! A calibration file (Middlebury `calib.txt` or KITTI `calib_cam_to_cam.txt`)
//! read by `geometry::Calibration::read`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mcstereo::geometry::Calibration;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("calib.txt", data);
    if let Err(e) = Calibration::read(&path) {
        assert_names(&e, &path);
    }
});
