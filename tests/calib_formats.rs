//! Raw-rig calibration files as ROS `camera_calibration`, Kalibr and the
//! KITTI raw devkit write them, the refusals of bad calibrations, and the
//! round trips of `--write-calib`. (OpenCV's own files: tests/opencv_calib.rs.)

use std::path::{Path, PathBuf};

use mcstereo::geometry::{
    write_rectified_calib, Calibration, CalibrationFile, Distortion, Rectification, Rig,
};
use mcstereo::io::Size;
use mcstereo::testing::TempDir;
use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};

fn write(dir: &TempDir, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn list(values: &[f64]) -> String {
    let v: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    v.join(", ")
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<f64> {
    m.transpose().iter().copied().collect()
}

/// A rotation of a few degrees about each axis.
fn rotation(x: f64, y: f64, z: f64) -> Matrix3<f64> {
    Rotation3::from_euler_angles(x, y, z).into_inner()
}

const K1: [f64; 9] = [700.25, 0.0, 320.5, 0.0, 702.125, 240.75, 0.0, 0.0, 1.0];
const K2: [f64; 9] = [690.5, 0.0, 310.25, 0.0, 691.0, 245.5, 0.0, 0.0, 1.0];

// ---- ROS camera_info ----

/// One camera's file as `camera_calibration` writes it (`left.yaml`, `right.yaml`).
fn ros_yaml(
    name: &str,
    k: &[f64],
    model: &str,
    d: &[f64],
    r: &Matrix3<f64>,
    p: &Matrix3x4<f64>,
) -> String {
    format!(
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo/{name}\n\
         camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
         distortion_model: {model}\n\
         distortion_coefficients:\n  rows: 1\n  cols: {}\n  data: [{}]\n\
         rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
         projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}]\n",
        list(k),
        d.len(),
        list(d),
        list(&rows(r)),
        list(&rows(p)),
    )
}

struct RosPair {
    r1: Matrix3<f64>,
    r2: Matrix3<f64>,
    p1: Matrix3x4<f64>,
    p2: Matrix3x4<f64>,
}

fn ros_pair() -> RosPair {
    let p1 = Matrix3x4::new(
        650.5, 0.0, 315.25, 0.0, 0.0, 650.5, 242.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    let mut p2 = p1;
    p2[(0, 3)] = -650.5 * 0.12;
    RosPair {
        r1: rotation(0.01, -0.02, 0.005),
        r2: rotation(0.012, -0.015, 0.004),
        p1,
        p2,
    }
}

fn write_ros(
    dir: &TempDir,
    left_model: (&str, &[f64]),
    right_model: (&str, &[f64]),
) -> (PathBuf, PathBuf) {
    let s = ros_pair();
    let left = ros_yaml("left", &K1, left_model.0, left_model.1, &s.r1, &s.p1);
    let right = ros_yaml("right", &K2, right_model.0, right_model.1, &s.r2, &s.p2);
    (
        write(dir, "left.yaml", &left),
        write(dir, "right.yaml", &right),
    )
}

const PLUMB_BOB: [f64; 5] = [-0.28, 0.07, 0.0002, -0.0001, 0.01];
const RATIONAL: [f64; 8] = [-0.2, 0.05, 0.001, -0.002, 0.01, 0.1, -0.02, 0.003];

#[test]
fn a_ros_pair_is_read_with_its_rectification() {
    let dir = TempDir::new("ros");
    let (left, right) = write_ros(
        &dir,
        ("plumb_bob", &PLUMB_BOB),
        ("rational_polynomial", &RATIONAL),
    );
    let rig = Rig::read(&left, Some(&right)).unwrap();
    let s = ros_pair();
    assert_eq!(rig.left.matrix, Matrix3::from_row_slice(&K1));
    assert_eq!(rig.right.matrix, Matrix3::from_row_slice(&K2));
    assert_eq!(rig.left.distortion, Distortion::RadialTangential(PLUMB_BOB));
    assert_eq!(rig.right.distortion, Distortion::Rational(RATIONAL));
    assert_eq!(
        rig.rectification,
        Some(Rectification {
            r1: s.r1,
            r2: s.r2,
            p1: s.p1,
            p2: s.p2
        })
    );
    assert_eq!(rig.extrinsics, None, "camera_info gives no R T");
    assert_eq!(rig.image_size, Some(Size::new(480, 640)));
    assert_eq!(rig.millimetres_per_unit, Some(1000.0), "ROS is in metres");
    // The same from bytes.
    let bytes = |p: &Path| std::fs::read(p).unwrap();
    let decoded = Rig::decode(&bytes(&left), &left, Some((&bytes(&right), &right))).unwrap();
    assert_eq!(decoded, rig);
}

#[test]
fn a_ros_file_alone_or_a_right_file_beside_another_format_is_refused() {
    let dir = TempDir::new("ros-alone");
    let (left, right) = write_ros(&dir, ("plumb_bob", &PLUMB_BOB), ("plumb_bob", &PLUMB_BOB));
    let e = Rig::read(&left, None).unwrap_err().to_string();
    assert!(
        e.contains("left.yaml") && e.contains("holds one camera"),
        "{e}"
    );
    let kitti = write(&dir, "calib_cam_to_cam.txt", &kitti_raw());
    let e = Rig::read(&kitti, Some(&right)).unwrap_err().to_string();
    assert!(
        e.contains("right.yaml") && e.contains("KITTI") && e.contains("both cameras"),
        "{e}"
    );
}

#[test]
fn ros_refusals_name_the_file_and_the_key() {
    let dir = TempDir::new("ros-bad");
    let (left, right) = write_ros(
        &dir,
        ("plumb_bob", &PLUMB_BOB),
        ("rational_polynomial", &PLUMB_BOB),
    );
    let e = Rig::read(&left, Some(&right)).unwrap_err().to_string();
    assert!(
        e.contains("right.yaml")
            && e.contains("'distortion_coefficients'")
            && e.contains("rational_polynomial distortion model takes 8"),
        "{e}"
    );
    let (left, right) = write_ros(&dir, ("kannala", &PLUMB_BOB), ("plumb_bob", &PLUMB_BOB));
    let e = Rig::read(&left, Some(&right)).unwrap_err().to_string();
    assert!(
        e.contains("left.yaml") && e.contains("unknown distortion model 'kannala'"),
        "{e}"
    );
    let (left, right) = write_ros(&dir, ("plumb_bob", &PLUMB_BOB), ("plumb_bob", &PLUMB_BOB));
    let text = std::fs::read_to_string(&right)
        .unwrap()
        .replace("image_width: 640", "image_width: 320");
    std::fs::write(&right, text).unwrap();
    let e = Rig::read(&left, Some(&right)).unwrap_err().to_string();
    assert!(
        e.contains("right.yaml") && e.contains("'image_width'") && e.contains("320x480"),
        "{e}"
    );
    let text = std::fs::read_to_string(&left)
        .unwrap()
        .replace("projection_matrix:", "projection:");
    std::fs::write(&left, text).unwrap();
    let e = Rig::read(&left, Some(&right)).unwrap_err().to_string();
    assert!(
        e.contains("left.yaml") && e.contains("missing key 'projection_matrix'"),
        "{e}"
    );
}

// ---- Kalibr ----

fn kalibr_camchain(model: &str, coeffs: &[f64], pose: &Matrix3<f64>, t: &Vector3<f64>) -> String {
    let row = |i: usize| {
        format!(
            "  - [{}, {:?}]\n",
            list(&rows(pose)[3 * i..3 * i + 3]),
            t[i]
        )
    };
    let camera = |i: usize, k: &[f64; 9]| {
        format!(
            "  cam_overlaps: [{}]\n  camera_model: pinhole\n  distortion_coeffs: [{}]\n  \
             distortion_model: {model}\n  intrinsics: [{}]\n  resolution: [752, 480]\n  \
             rostopic: /cam{i}/image_raw\n",
            1 - i,
            list(coeffs),
            list(&[k[0], k[4], k[2], k[5]]),
        )
    };
    format!(
        "cam0:\n{}cam1:\n  T_cn_cnm1:\n{}{}{}  - [0.0, 0.0, 0.0, 1.0]\n{}",
        camera(0, &K1),
        row(0),
        row(1),
        row(2),
        camera(1, &K2)
    )
}

#[test]
fn a_kalibr_camchain_is_read() {
    let dir = TempDir::new("kalibr");
    let pose = rotation(0.002, 0.01, -0.003);
    let t = Vector3::new(-0.110074, 0.000399, -0.000853);
    let coeffs = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05];
    let path = write(
        &dir,
        "camchain.yaml",
        &kalibr_camchain("radtan", &coeffs, &pose, &t),
    );
    let rig = Rig::read(&path, None).unwrap();
    assert_eq!(rig.left.matrix, Matrix3::from_row_slice(&K1));
    assert_eq!(rig.right.matrix, Matrix3::from_row_slice(&K2));
    let [k1, k2, p1, p2] = coeffs;
    assert_eq!(
        rig.left.distortion,
        Distortion::RadialTangential([k1, k2, p1, p2, 0.0])
    );
    let e = rig.extrinsics.as_ref().unwrap();
    assert_eq!((e.rotation, e.translation), (pose, t));
    assert_eq!(rig.image_size, Some(Size::new(480, 752)));
    assert_eq!(rig.millimetres_per_unit, Some(1000.0));

    let fisheye = write(
        &dir,
        "fisheye.yaml",
        &kalibr_camchain("equidistant", &coeffs, &pose, &t),
    );
    let rig = Rig::read(&fisheye, None).unwrap();
    assert_eq!(rig.right.distortion, Distortion::Fisheye(coeffs));
}

#[test]
fn kalibr_refusals_name_the_key() {
    let dir = TempDir::new("kalibr-bad");
    let pose = rotation(0.002, 0.01, -0.003);
    let t = Vector3::new(-0.11, 0.0, 0.0);
    let five = [0.1, 0.01, 0.0, 0.0, 0.001];
    let path = write(
        &dir,
        "camchain.yaml",
        &kalibr_camchain("equidistant", &five, &pose, &t),
    );
    let e = Rig::read(&path, None).unwrap_err().to_string();
    assert!(
        e.contains("'cam0.distortion_coeffs'") && e.contains("takes 4"),
        "{e}"
    );
    let text = kalibr_camchain("radtan", &five, &pose, &t)
        .replace("camera_model: pinhole", "camera_model: omni");
    let e = Rig::read(write(&dir, "omni.yaml", &text), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'cam0.camera_model'") && e.contains("omni"),
        "{e}"
    );
    let scaled = pose * 1.01;
    let path = write(
        &dir,
        "scaled.yaml",
        &kalibr_camchain("radtan", &five, &scaled, &t),
    );
    let e = Rig::read(&path, None).unwrap_err().to_string();
    assert!(
        e.contains("'cam1.T_cn_cnm1'") && e.contains("not a rotation"),
        "{e}"
    );
}

// ---- KITTI raw ----

/// The 2011_09_26 calib_cam_to_cam.txt of KITTI raw, cameras 00, 02 and 03
/// as the devkit writes them (01 is alike).
fn kitti_raw() -> String {
    "calib_time: 09-Jan-2012 13:57:47\n\
     corner_dist: 9.950000e-02\n\
     S_00: 1.392000e+03 5.120000e+02\n\
     K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00\n\
     D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02\n\
     R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00\n\
     T_00: 2.573699e-16 -1.059758e-16 1.614870e-16\n\
     S_rect_00: 1.242000e+03 3.750000e+02\n\
     R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n\
     P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
     S_02: 1.392000e+03 5.120000e+02\n\
     K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 0.000000e+00 0.000000e+00 1.000000e+00\n\
     D_02: -3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02\n\
     R_02: 9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 4.570332e-03 3.389843e-03 9.999838e-01\n\
     T_02: 5.956621e-02 2.900141e-04 2.577209e-03\n\
     S_rect_02: 1.242000e+03 3.750000e+02\n\
     R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01\n\
     P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n\
     S_03: 1.392000e+03 5.120000e+02\n\
     K_03: 9.037596e+02 0.000000e+00 6.957519e+02 0.000000e+00 9.019653e+02 2.242509e+02 0.000000e+00 0.000000e+00 1.000000e+00\n\
     D_03: -3.639558e-01 1.788651e-01 6.029694e-04 -3.922424e-04 -5.382460e-02\n\
     R_03: 9.995599e-01 1.699522e-02 -2.431313e-02 -1.704422e-02 9.998531e-01 -1.809756e-03 2.427880e-02 2.223358e-03 9.997028e-01\n\
     T_03: -4.731050e-01 5.551470e-03 -5.250882e-03\n\
     S_rect_03: 1.242000e+03 3.750000e+02\n\
     R_rect_03: 9.998321e-01 -7.193136e-03 1.685599e-02 7.232804e-03 9.999712e-01 -2.293585e-03 -1.683901e-02 2.415116e-03 9.998553e-01\n\
     P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n"
        .to_owned()
}

#[test]
fn kitti_raw_is_read_as_a_raw_rig_of_cameras_02_and_03() {
    let dir = TempDir::new("kitti-raw");
    let path = write(&dir, "calib_cam_to_cam.txt", &kitti_raw());
    let rig = Rig::read(&path, None).unwrap();
    assert_eq!(rig.left.matrix[(0, 0)], 959.791);
    assert_eq!(rig.right.matrix[(1, 2)], 224.2509);
    assert_eq!(
        rig.left.distortion,
        Distortion::RadialTangential([
            -0.3691481,
            0.1968681,
            0.001353473,
            0.0005677587,
            -0.06770705
        ])
    );
    assert_eq!(
        rig.image_size,
        Some(Size::new(512, 1392)),
        "S_02, the raw size"
    );
    assert_eq!(rig.millimetres_per_unit, Some(1000.0));
    // The two colour cameras of KITTI's rig are 0.54 m apart (the devkit's
    // figure), as far as the rectified projections say (0.5327 m).
    let t = rig.extrinsics.as_ref().unwrap().translation;
    let rectified_baseline = (44.85728 + 339.5242) / 721.5377;
    assert!((t.norm() - rectified_baseline).abs() < 1e-3, "{t}");
    assert!(t.x < 0.0, "the right camera (03) is on the right: {t}");
    let r = rig.rectification.as_ref().unwrap();
    assert_eq!(r.r1[(0, 1)], 1.511453e-02);
    assert_eq!(r.r2[(2, 0)], -1.683901e-02);
    assert_eq!(
        r.p1.column(3).iter().copied().collect::<Vec<_>>(),
        [0.0; 3],
        "OpenCV's P1 = [K | 0]"
    );
    assert!((r.p2[(0, 3)] - (-339.5242 - 44.85728)).abs() < 1e-9);
    assert_eq!(r.p1.fixed_view::<3, 3>(0, 0), r.p2.fixed_view::<3, 3>(0, 0));
}

/// `infer --calib calib_cam_to_cam.txt` reads the same file as before: the
/// rectified cameras' P_rect_02 and P_rect_03.
#[test]
fn kitti_raw_is_still_a_rectified_calibration_too() {
    let dir = TempDir::new("kitti-both");
    let path = write(&dir, "calib_cam_to_cam.txt", &kitti_raw());
    let file = CalibrationFile::read(&path).unwrap();
    assert_eq!(file.image_size, Some(Size::new(375, 1242)), "S_rect_02");
    let c = file.calibration;
    assert_eq!(
        (c.focal, c.cx, c.cy, c.doffs),
        (721.5377, 609.5593, 172.854, 0.0)
    );
    // The raw rig's given rectification says the same.
    let rig = Rig::read(&path, None).unwrap();
    let from_rig = rig.rectification.unwrap().calibration(1000.0).unwrap();
    // The rectified reader leaves out the depth offset of P_rect (2.7 mm).
    assert!(
        (from_rig.baseline - c.baseline).abs() < 1e-4,
        "{} {}",
        from_rig.baseline,
        c.baseline
    );
    assert_eq!(
        (from_rig.focal, from_rig.cx, from_rig.cy),
        (c.focal, c.cx, c.cy)
    );
}

#[test]
fn kitti_raw_refusals_name_the_key() {
    let dir = TempDir::new("kitti-bad");
    let without = kitti_raw().replace("K_02:", "K_2:");
    let e = Rig::read(write(&dir, "a.txt", &without), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("a.txt") && e.contains("missing key 'K_02'"),
        "{e}"
    );
    let short = kitti_raw().replace("D_03: -3.639558e-01 ", "D_03: ");
    let e = Rig::read(write(&dir, "b.txt", &short), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'D_03'") && e.contains("expected 5 numbers"),
        "{e}"
    );
    let fx = kitti_raw().replace("K_03: 9.037596e+02", "K_03: -9.037596e+02");
    let e = Rig::read(write(&dir, "c.txt", &fx), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'K_03'") && e.contains("fx = -903.7596 is not positive"),
        "{e}"
    );
}

// ---- OpenCV files crafted (the refusals; OpenCV's own files: opencv_calib.rs) ----

fn opencv_matrix(key: &str, rows: usize, cols: usize, data: &[f64]) -> String {
    format!(
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
        list(data)
    )
}

/// A stereo_calib file, `%YAML:1.0` as OpenCV 4 writes it, with the values in `edit`.
fn opencv_file(edit: impl FnOnce(&mut OpenCvRig)) -> String {
    let mut rig = OpenCvRig {
        m1: K1.to_vec(),
        d1: PLUMB_BOB.to_vec(),
        r: rows(&rotation(0.01, -0.03, 0.02)),
        t: vec![-0.12, 0.004, 0.003],
        size: "image_width: 640\nimage_height: 480\n".into(),
    };
    edit(&mut rig);
    format!(
        "%YAML:1.0\n---\n{}{}{}{}{}{}{}",
        rig.size,
        opencv_matrix("M1", 3, 3, &rig.m1),
        opencv_matrix("D1", 1, rig.d1.len(), &rig.d1),
        opencv_matrix("M2", 3, 3, &K2),
        opencv_matrix("D2", 1, 5, &PLUMB_BOB),
        opencv_matrix("R", 3, 3, &rig.r),
        opencv_matrix("T", 3, 1, &rig.t),
    )
}

/// A change to the rig of [`opencv_file`].
type Edit = dyn FnOnce(&mut OpenCvRig);

struct OpenCvRig {
    m1: Vec<f64>,
    d1: Vec<f64>,
    r: Vec<f64>,
    t: Vec<f64>,
    size: String,
}

fn refusal(edit: impl FnOnce(&mut OpenCvRig)) -> String {
    let dir = TempDir::new("opencv-bad");
    let path = write(&dir, "stereo.yml", &opencv_file(edit));
    let e = Rig::read(&path, None).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("stereo.yml") && !text.contains('\n'),
        "{text}"
    );
    text
}

/// Each refusal class of the item 5, one line naming the file and the field.
#[test]
fn bad_calibrations_are_refused_naming_the_field() {
    let cases: Vec<(Box<Edit>, &str)> = vec![
        (Box::new(|r| r.r[0] *= 1.001), "key 'R': not a rotation"),
        (
            Box::new(|r| r.r = rows(&Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)))),
            "key 'R': not a rotation (|R^T R - I| = 0.000e0, det R = -1)",
        ),
        (
            Box::new(|r| r.m1[0] = -700.0),
            "key 'M1': the focal length fx = -700 is not positive",
        ),
        (
            Box::new(|r| r.m1[4] = 0.0),
            "key 'M1': the focal length fy = 0 is not positive",
        ),
        (
            Box::new(|r| r.m1[2] = 700.0),
            "key 'M1': the principal point (700, 240.75) is outside the 640x480 image",
        ),
        (
            Box::new(|r| r.t = vec![0.0; 3]),
            "key 'T': the baseline is zero",
        ),
        (
            Box::new(|r| r.t[0] = f64::NAN),
            "key 'T': NaN is not a finite number",
        ),
        (
            Box::new(|r| r.t[2] = f64::INFINITY),
            "key 'T': inf is not a finite number",
        ),
        (
            Box::new(|r| r.d1[1] = f64::NEG_INFINITY),
            "key 'D1': -inf is not a finite number",
        ),
        (
            Box::new(|r| r.d1 = vec![0.1; 6]),
            "key 'D1': 6 distortion coefficients",
        ),
        (
            Box::new(|r| r.d1 = vec![0.1; 12]),
            "key 'D1': 12 distortion coefficients",
        ),
        (
            Box::new(|r| {
                r.m1.pop();
            }),
            "key 'M1': a 3x3 matrix with 8 numbers",
        ),
        (
            Box::new(|r| r.size = "image_width: 640\n".into()),
            "key 'image_width': given without 'image_height'",
        ),
        (
            Box::new(|r| r.size = "imageSize: [ 640, 0 ]\n".into()),
            "key 'imageSize': the image height 0 is not a whole number",
        ),
    ];
    for (edit, message) in cases {
        let e = refusal(edit);
        assert!(e.contains(message), "expected «{message}» in: {e}");
    }
}

#[test]
fn opencv_missing_keys_are_named_with_their_variants() {
    let text = opencv_file(|_| {}).replace("M1:", "X1:");
    let dir = TempDir::new("opencv-missing");
    let e = Rig::read(write(&dir, "s.yml", &text), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("missing key 'M1' or 'K1' or 'cameraMatrix1'"),
        "{e}"
    );
    let text = format!(
        "{}{}",
        opencv_file(|_| {}),
        opencv_matrix("R1", 3, 3, &rows(&Matrix3::identity()))
    );
    let e = Rig::read(write(&dir, "s.yml", &text), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("missing key 'R2'") && e.contains("R1 R2 P1 P2 are read together"),
        "{e}"
    );
    let e = Rig::read(
        write(
            &dir,
            "s.xml",
            "<?xml version=\"1.0\"?>\n<calib><M1>1</M1></calib>\n",
        ),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("s.xml") && e.contains("<calib>"), "{e}");
    let e = Rig::read(write(&dir, "s.yml", "%YAML:1.0\n---\nM1: [ 1, 2\n"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("s.yml") && e.contains("not YAML"), "{e}");
    let nested = |depth: usize| {
        format!(
            "%YAML:1.0\n---\nM1: {}{}\n",
            "[".repeat(depth),
            "]".repeat(depth)
        )
    };
    let e = Rig::read(write(&dir, "s.yml", &nested(40)), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("s.yml: YAML nested deeper than any calibration"),
        "{e}"
    );
    // The parser's own limit comes first here.
    let e = Rig::read(write(&dir, "s.yml", &nested(100_000)), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("s.yml: not YAML: recursion limit exceeded"),
        "{e}"
    );
}

/// Shapes past `usize` and files of more values than a calibration holds
/// are refused, not multiplied out or held.
#[test]
fn absurd_shapes_and_counts_are_refused() {
    let dir = TempDir::new("opencv-absurd");
    let side = 1_000_000_000u64;
    let huge = opencv_file(|_| {}).replace(
        "M1: !!opencv-matrix\n   rows: 3\n   cols: 3\n",
        &format!("M1: !!opencv-nd-matrix\n   sizes: [ {side}, {side}, {side} ]\n"),
    );
    let e = Rig::read(write(&dir, "s.yml", &huge), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!(
            "key 'M1': a {side}x{side}x{side} matrix with 9 numbers"
        )),
        "{e}"
    );
    let many = format!("%YAML:1.0\n---\nM1: [ {}0 ]\n", "0, ".repeat(1 << 20));
    let e = Rig::read(write(&dir, "s.yml", &many), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("s.yml: more values than any calibration holds"),
        "{e}"
    );
    let many = format!(
        "<opencv_storage>{}</opencv_storage>",
        "<a/>".repeat(1 << 20)
    );
    let e = Rig::read(write(&dir, "s.xml", &many), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("s.xml: not XML") && e.contains("nodes limit"),
        "{e}"
    );
}

/// `--calib-scale auto`: K scales with the image; otherwise another size is refused.
#[test]
fn another_image_size_is_refused_unless_rescaled() {
    let dir = TempDir::new("opencv-size");
    let rig = Rig::read(write(&dir, "s.yml", &opencv_file(|_| {})), None).unwrap();
    let e = rig
        .for_image(Size::new(240, 320), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("640x480") && e.contains("320x240"), "{e}");
    let half = rig.for_image(Size::new(240, 320), true).unwrap();
    assert_eq!(half.left.matrix[(0, 0)], K1[0] / 2.0);
    assert_eq!(
        (half.left.matrix[(0, 2)], half.left.matrix[(1, 2)]),
        (K1[2] / 2.0, K1[5] / 2.0)
    );
    assert_eq!(half.right.matrix[(1, 1)], K2[4] / 2.0);
    assert_eq!(
        half.extrinsics, rig.extrinsics,
        "the baseline keeps its length"
    );
    assert_eq!(half.image_size, Some(Size::new(240, 320)));
    assert!(
        rig.for_image(Size::new(300, 320), true).is_err(),
        "another aspect ratio"
    );
    assert_eq!(rig.for_image(Size::new(480, 640), false).unwrap(), rig);
}

// ---- distortion models ----

#[test]
fn distortion_models_by_name_and_length() {
    let rt = |c: [f64; 5]| Ok(Distortion::RadialTangential(c));
    assert_eq!(
        Distortion::from_model("plumb_bob", &PLUMB_BOB),
        rt(PLUMB_BOB)
    );
    assert_eq!(
        Distortion::from_model("radtan", &[1.0, 2.0, 3.0, 4.0]),
        rt([1.0, 2.0, 3.0, 4.0, 0.0])
    );
    assert_eq!(
        Distortion::from_model("rational_polynomial", &RATIONAL),
        Ok(Distortion::Rational(RATIONAL))
    );
    for name in ["equidistant", "fisheye"] {
        assert_eq!(
            Distortion::from_model(name, &[0.1, 0.2, 0.3, 0.4]),
            Ok(Distortion::Fisheye([0.1, 0.2, 0.3, 0.4]))
        );
        assert_eq!(
            Distortion::from_model(name, &[0.0; 4]),
            Ok(Distortion::Fisheye([0.0; 4])),
            "still a fisheye lens"
        );
    }
    assert_eq!(
        Distortion::from_model("plumb_bob", &[0.0; 5]),
        Ok(Distortion::None)
    );
    assert_eq!(Distortion::from_model("none", &[]), Ok(Distortion::None));
    assert_eq!(Distortion::from_model("", &[0.0; 5]), Ok(Distortion::None));
    let refused = [
        ("plumb_bob", 3, "takes 4 or 5"),
        ("radtan", 8, "takes 4 or 5"),
        ("rational_polynomial", 5, "takes 8"),
        ("equidistant", 5, "takes 4"),
        ("fisheye", 8, "takes 4"),
        ("none", 1, "not zero"),
        ("kb4", 4, "unknown distortion model 'kb4'"),
    ];
    for (name, n, message) in refused {
        let e = Distortion::from_model(name, &vec![0.5; n]).unwrap_err();
        assert!(e.contains(message), "{name} {n}: {e}");
    }
}

// ---- --write-calib round trips ----

fn rectification() -> Rectification {
    let p1 = Matrix3x4::new(
        650.5, 0.0, 315.25, 0.0, 0.0, 650.5, 242.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    let mut p2 = p1;
    p2[(0, 2)] = 330.75;
    p2[(0, 3)] = -650.5 * 0.12;
    Rectification {
        r1: rotation(0.01, 0.0, 0.0),
        r2: rotation(0.0, 0.01, 0.0),
        p1,
        p2,
    }
}

/// The YAML is read back as a rectified rig, and by `infer --calib`'s reader
/// as the calibration the rectification gives; the Middlebury file likewise,
/// with the baseline in millimetres.
#[test]
fn written_calibrations_are_read_back() {
    let dir = TempDir::new("write-calib");
    let r = rectification();
    let size = Size::new(480, 640);
    let expected = Calibration {
        focal: 650.5,
        cx: 315.25,
        cy: 242.0,
        baseline: 0.12,
        millimetres_per_unit: 1.0,
        doffs: 15.5,
    };
    let yaml = dir.join("rectified.yml");
    write_rectified_calib(&yaml, &r, size, 1000.0).unwrap();
    let rig = Rig::read(&yaml, None).unwrap();
    let given = rig.rectification.as_ref().unwrap();
    assert_eq!((given.p1, given.p2), (r.p1, r.p2));
    assert_eq!(
        (given.r1, given.r2),
        (Matrix3::identity(), Matrix3::identity()),
        "the images are rectified"
    );
    assert_eq!(rig.image_size, Some(size));
    let file = CalibrationFile::read(&yaml).unwrap();
    assert_eq!(file.image_size, Some(size));
    let c = file.calibration;
    assert_eq!(
        (c.focal, c.cx, c.cy, c.doffs),
        (expected.focal, expected.cx, expected.cy, expected.doffs)
    );
    assert!(
        (c.baseline - 0.12).abs() < 1e-15,
        "in T's unit: {}",
        c.baseline
    );

    let txt = dir.join("calib.txt");
    write_rectified_calib(&txt, &r, size, 1000.0).unwrap();
    let file = CalibrationFile::read(&txt).unwrap();
    assert_eq!(file.image_size, Some(size));
    let c = file.calibration;
    assert_eq!(
        (c.focal, c.cx, c.cy, c.doffs, c.millimetres_per_unit),
        (650.5, 315.25, 242.0, 15.5, 1.0)
    );
    assert!(
        (c.baseline - 120.0).abs() < 1e-9,
        "millimetres: {}",
        c.baseline
    );
}

#[test]
fn what_a_format_cannot_hold_is_refused() {
    let dir = TempDir::new("write-calib-bad");
    let mut vertical = rectification();
    vertical.p2[(0, 3)] = 0.0;
    vertical.p2[(1, 3)] = -650.5 * 0.1;
    let e = write_rectified_calib(dir.join("calib.txt"), &vertical, Size::new(480, 640), 1.0)
        .unwrap_err();
    assert!(e.to_string().contains("horizontal rig"), "{e}");
    let e = write_rectified_calib(
        dir.join("calib.json"),
        &rectification(),
        Size::new(480, 640),
        1.0,
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("calib.json") && e.to_string().contains(".yml"),
        "{e}"
    );
    assert!(dir.entries().is_empty(), "{:?}", dir.entries());
    // A vertical rig's YAML is written (with its Q), but `infer --calib` is
    // told to rectify: its disparities run along y.
    let yaml = dir.join("vertical.yml");
    write_rectified_calib(&yaml, &vertical, Size::new(480, 640), 1.0).unwrap();
    let e = CalibrationFile::read(&yaml).unwrap_err().to_string();
    assert!(e.contains("vertical"), "{e}");
}

/// An OpenCV file of a raw rig is not a rectified calibration: `infer
/// --calib` says so instead of misreading it (the first finding).
#[test]
fn a_raw_rig_given_as_a_rectified_calibration_is_refused_clearly() {
    let dir = TempDir::new("raw-as-rectified");
    let e = CalibrationFile::read(write(&dir, "stereo.yml", &opencv_file(|_| {})))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stereo.yml") && e.contains("raw (not rectified) rig") && e.contains("rectify"),
        "{e}"
    );
    let pose = rotation(0.0, 0.0, 0.0);
    let kalibr = kalibr_camchain("radtan", &[0.0; 4], &pose, &Vector3::new(-0.1, 0.0, 0.0));
    let e = CalibrationFile::read(write(&dir, "camchain.yaml", &kalibr))
        .unwrap_err()
        .to_string();
    assert!(e.contains("raw (not rectified) rig"), "{e}");
}
