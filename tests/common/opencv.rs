//! What the comparisons against OpenCV share (feature `opencv-tests`): the
//! Python with OpenCV, `MCSTEREO_OPENCV_PYTHON` or the `.venv-opencv` that
//! .ci/opencv makes in the repository (without it the tests fail), the
//! scripts of tests/opencv/ run by it, and the matrices of their JSON.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Matrix3x4};
use serde_json::Value;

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

/// Runs tests/opencv/`name` with `args`; its stdout, or the test fails
/// with its stderr.
pub fn script(name: &str, args: &[&Path]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/opencv")
        .join(name);
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The numbers of a JSON number or (nested) array, row by row.
pub fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(items) => items.iter().flat_map(flat).collect(),
        v => vec![v.as_f64().unwrap()],
    }
}

pub fn matrix3(v: &Value) -> Matrix3<f64> {
    Matrix3::from_row_slice(&flat(v))
}

pub fn matrix3x4(v: &Value) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(&flat(v))
}
