//! Calibration files as OpenCV's own cv2.FileStorage writes them (YAML of
//! OpenCV 5 and of 3/4, XML) read back by `Rig::read`, compared with the
//! values the writer was given; and `--write-calib`'s YAML read by cv2.
//!
//! Needs the venv of `.ci/opencv` (opencv-python-headless 5, numpy): its
//! python is `MCSTEREO_OPENCV_PYTHON`, or `.venv-opencv/bin/python` in the
//! repository. Without it the tests fail.

use std::path::{Path, PathBuf};
use std::process::Command;

use mcstereo::geometry::{write_rectified_calib, Distortion, Rectification, Rig};
use mcstereo::io::Size;
use mcstereo::testing::TempDir;
use nalgebra::{Matrix3, Matrix3x4, Matrix4};
use serde_json::Value;

fn python() -> PathBuf {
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

fn script(args: &[&Path]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/opencv/calib_files.py");
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The files and, per file, the values cv2.FileStorage was given.
fn opencv_files() -> (TempDir, Value) {
    let dir = TempDir::new("opencv-calib");
    script(&[Path::new("write"), dir.path()]);
    let values = std::fs::read_to_string(dir.join("values.json")).unwrap();
    (dir, serde_json::from_str(&values).unwrap())
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(items) => items.iter().flat_map(flat).collect(),
        v => vec![v.as_f64().unwrap()],
    }
}

fn matrix3(v: &Value) -> Matrix3<f64> {
    Matrix3::from_row_slice(&flat(v))
}

fn matrix3x4(v: &Value) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(&flat(v))
}

/// The rig's values are exactly those written: OpenCV writes 17 digits.
fn assert_rig(rig: &Rig, written: &Value, file: &str) {
    let key = |names: &[&str]| {
        names
            .iter()
            .find_map(|n| written.get(*n))
            .unwrap_or_else(|| panic!("{file}: none of {names:?}"))
    };
    assert_eq!(
        rig.left.matrix,
        matrix3(key(&["M1", "K1", "cameraMatrix1"])),
        "{file}"
    );
    assert_eq!(
        rig.right.matrix,
        matrix3(key(&["M2", "K2", "cameraMatrix2"])),
        "{file}"
    );
    let d1 = flat(key(&["D1", "distCoeffs1"]));
    let d2 = flat(key(&["D2", "distCoeffs2"]));
    let model = written.get("distortion_model").and_then(Value::as_str);
    for (camera, d) in [(&rig.left, d1), (&rig.right, d2)] {
        let expected = match model {
            Some(name) => Distortion::from_model(name, &d).unwrap(),
            None => expected_opencv_distortion(&d),
        };
        assert_eq!(camera.distortion, expected, "{file}");
    }
    let extrinsics = rig.extrinsics.as_ref().unwrap();
    assert_eq!(extrinsics.rotation, matrix3(&written["R"]), "{file}");
    assert_eq!(
        extrinsics.translation.as_slice(),
        flat(&written["T"]),
        "{file}"
    );
    assert_eq!(rig.image_size, Some(Size::new(480, 640)), "{file}");
    assert_eq!(
        rig.millimetres_per_unit, None,
        "{file}: OpenCV's unit is the target's"
    );
    match written.get("R1") {
        Some(r1) => {
            let r = rig.rectification.as_ref().unwrap();
            assert_eq!(r.r1, matrix3(r1), "{file}");
            assert_eq!(r.r2, matrix3(&written["R2"]), "{file}");
            assert_eq!(r.p1, matrix3x4(&written["P1"]), "{file}");
            assert_eq!(r.p2, matrix3x4(&written["P2"]), "{file}");
        }
        None => assert_eq!(rig.rectification, None, "{file}"),
    }
}

/// OpenCV's reading of a coefficient vector by its length, spelt out.
fn expected_opencv_distortion(d: &[f64]) -> Distortion {
    match *d {
        [k1, k2, p1, p2] => Distortion::RadialTangential([k1, k2, p1, p2, 0.0]),
        [k1, k2, p1, p2, k3] => Distortion::RadialTangential([k1, k2, p1, p2, k3]),
        [a, b, c, e, f, g, h, i] => Distortion::Rational([a, b, c, e, f, g, h, i]),
        _ => panic!("{d:?}"),
    }
}

#[test]
fn every_file_opencv_writes_is_read_with_the_values_it_was_given() {
    let (dir, values) = opencv_files();
    let files = values.as_object().unwrap();
    assert_eq!(files.len(), 8, "{:?}", files.keys());
    for (file, written) in files {
        let path = dir.join(file);
        if file != "fisheye.yml" && file != "plumb4.xml" {
            let rig = Rig::read(&path, None).unwrap_or_else(|e| panic!("{e}"));
            assert_rig(&rig, written, file);
        }
    }
}

/// The files without a size are checked for it apart: the images' own size
/// is the rig's then.
#[test]
fn files_without_a_size_take_the_images() {
    let (dir, values) = opencv_files();
    for file in ["fisheye.yml", "plumb4.xml"] {
        let rig = Rig::read(dir.join(file), None).unwrap();
        assert_eq!(rig.image_size, None, "{file}");
        let sized = rig.for_image(Size::new(480, 640), false).unwrap();
        assert_rig(&sized, &values[file], file);
    }
    let fisheye = Rig::read(dir.join("fisheye.yml"), None).unwrap();
    assert!(matches!(fisheye.left.distortion, Distortion::Fisheye(_)));
    let plumb4 = Rig::read(dir.join("plumb4.xml"), None).unwrap();
    let Distortion::RadialTangential(d) = plumb4.left.distortion else {
        panic!("{:?}", plumb4.left.distortion)
    };
    assert_eq!(d[4], 0.0, "k3 is 0 where four are given");
}

/// The header of OpenCV 3 and 4 is the one YAML parsers refuse.
#[test]
fn the_opencv_4_header_is_read() {
    let (dir, _) = opencv_files();
    let text = std::fs::read_to_string(dir.join("opencv4.yml")).unwrap();
    assert!(text.starts_with("%YAML:1.0\n---\n"), "{}", &text[..20]);
    assert!(!text.contains("opencv-nd-matrix"));
    let v5 = std::fs::read_to_string(dir.join("opencv5.yml")).unwrap();
    assert!(v5.starts_with("%YAML 1.2\n") && v5.contains("!!opencv-nd-matrix"));
}

fn rectification(written: &Value) -> Rectification {
    Rectification {
        r1: matrix3(&written["R1"]),
        r2: matrix3(&written["R2"]),
        p1: matrix3x4(&written["P1"]),
        p2: matrix3x4(&written["P2"]),
    }
}

/// What `--write-calib` writes, read by cv2.FileStorage: `P1 P2` as given,
/// `Q` as `cv2.stereoRectify` made it (horizontal and vertical rigs), and
/// read back by `Rig::read` as a rectified rig.
#[test]
fn the_written_yaml_is_read_by_opencv() {
    let (dir, values) = opencv_files();
    for file in ["opencv5.yml", "vertical.yml"] {
        let written = &values[file];
        let out = dir.join(format!("rectified-{file}"));
        let r = rectification(written);
        write_rectified_calib(&out, &r, Size::new(480, 640), 1000.0).unwrap();
        let read: Value = serde_json::from_str(&script(&[Path::new("read"), &out])).unwrap();
        assert_eq!(matrix3x4(&read["P1"]), r.p1, "{file}");
        assert_eq!(matrix3x4(&read["P2"]), r.p2, "{file}");
        assert_eq!(
            (read["image_width"].as_f64(), read["image_height"].as_f64()),
            (Some(640.0), Some(480.0))
        );
        let q = Matrix4::from_row_slice(&flat(&read["Q"]));
        let expected = Matrix4::from_row_slice(&flat(&written["Q"]));
        assert!(
            (q - expected).abs().max() <= 1e-9 * expected.abs().max(),
            "{file}: {q} vs {expected}"
        );
        let rig = Rig::read(&out, None).unwrap();
        assert_eq!(rig.rectification.as_ref().unwrap().p2, r.p2, "{file}");
        assert_eq!(rig.left.distortion, Distortion::None);
    }
}
