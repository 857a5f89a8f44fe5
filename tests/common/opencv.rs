//! The Python with OpenCV of the comparisons against OpenCV (feature
//! `opencv-tests`): `MCSTEREO_OPENCV_PYTHON`, or the `.venv-opencv` that
//! .ci/opencv makes in the repository. Without it the tests fail.

use std::path::{Path, PathBuf};

pub fn python() -> PathBuf {
    let path = std::env::var_os("MCSTEREO_OPENCV_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-opencv/bin/python"));
    assert!(
        path.exists(),
        "{} is missing: run .ci/opencv, or set MCSTEREO_OPENCV_PYTHON to a python with cv2",
        path.display()
    );
    path
}
