//! `mcstereo rectify` and `infer --rectify` through the binary: the network
//! sees exactly the PNGs `rectify` writes, so that `infer --rectify` gives
//! the disparity of `infer` on them bit for bit; refusals of a bad rig exit
//! 1 with one line, before the model loads, and write nothing.

mod common;

use std::path::{Path, PathBuf};

use common::bin::{assert_clean_failure, assert_ok, mcstereo, s, scratch};
use common::fixture_path;
use mcstereo::io::{load_image, read_npy_f32, Size};
use nalgebra::{Matrix3, Rotation3};

fn checkpoint() -> PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

/// case-b's pair (160x96), taken as the raw images of the rig below.
fn raw_pair(dir: &Path) -> (PathBuf, PathBuf) {
    let (left, right) = (dir.join("raw_left.png"), dir.join("raw_right.png"));
    std::fs::copy(fixture_path("case-b", "left.png"), &left).unwrap();
    std::fs::copy(fixture_path("case-b", "right.png"), &right).unwrap();
    (left, right)
}

fn matrix(key: &str, rows: usize, cols: usize, data: &[f64]) -> String {
    let values: Vec<String> = data.iter().map(|v| format!("{v:?}")).collect();
    format!(
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
        values.join(", ")
    )
}

/// An OpenCV stereo_calib file for 160x96 images: two slightly different
/// cameras with lens distortion, turned by a degree or two, right of each
/// other by `t` (mm).
fn opencv_rig(rotation: Matrix3<f64>, t: [f64; 3]) -> String {
    let r: Vec<f64> = rotation.transpose().iter().copied().collect();
    format!(
        "%YAML:1.0\n---\nimage_width: 160\nimage_height: 96\n{}{}{}{}{}{}",
        matrix(
            "M1",
            3,
            3,
            &[150.0, 0.0, 80.5, 0.0, 151.0, 47.5, 0.0, 0.0, 1.0]
        ),
        matrix("D1", 1, 5, &[-0.08, 0.01, 0.001, -0.0005, 0.0]),
        matrix(
            "M2",
            3,
            3,
            &[152.0, 0.0, 79.0, 0.0, 152.5, 48.5, 0.0, 0.0, 1.0]
        ),
        matrix("D2", 1, 5, &[-0.07, 0.008, -0.0008, 0.0004, 0.0]),
        matrix("R", 3, 3, &r),
        matrix("T", 3, 1, &t),
    )
}

fn small_turn() -> Matrix3<f64> {
    Rotation3::from_euler_angles(0.01, -0.02, 0.015).into_inner()
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// `mcstereo rectify` of one pair into `left`, `right`, with `extra` flags.
fn rectify_pair(
    calib: &Path,
    raw: &(PathBuf, PathBuf),
    out: [&Path; 2],
    extra: &[&str],
) -> std::process::Output {
    let mut args = vec![
        "rectify",
        "--calib",
        s(calib),
        "--left",
        s(&raw.0),
        "--right",
        s(&raw.1),
    ];
    args.extend(["--output-left", s(out[0]), "--output-right", s(out[1])]);
    args.extend(extra);
    mcstereo(&args)
}

fn npy(path: &Path) -> Vec<f32> {
    read_npy_f32(path).unwrap_or_else(|e| panic!("{e}")).1
}

#[test]
fn infer_rectify_sees_what_rectify_writes() {
    let dir = scratch("rectify-same");
    let (raw_left, raw_right) = raw_pair(&dir);
    let calib = write(
        &dir,
        "stereo.yml",
        &opencv_rig(small_turn(), [-60.0, 1.5, 0.8]),
    );
    let (left, right, rectified_calib) =
        (dir.join("l.png"), dir.join("r.png"), dir.join("calib.txt"));
    let raw = (raw_left.clone(), raw_right.clone());
    let extra = ["--write-calib", s(&rectified_calib)];
    assert_ok(&rectify_pair(&calib, &raw, [&left, &right], &extra));
    assert_eq!(load_image(&left).unwrap().size, Size::new(96, 160));

    let weights = checkpoint();
    let infer = |left: &Path, right: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec![
            "infer",
            "--weights",
            s(&weights),
            "--iters",
            "2",
            "--threads",
            "2",
        ];
        args.extend(["--left", s(left), "--right", s(right), "--output", s(out)]);
        args.extend(extra);
        assert_ok(&mcstereo(&args));
    };
    let (plain, plain_depth) = (dir.join("plain.npy"), dir.join("plain_depth.npy"));
    infer(
        &left,
        &right,
        &plain,
        &["--calib", s(&rectified_calib), "--depth", s(&plain_depth)],
    );
    let (rectified, depth) = (dir.join("rect.npy"), dir.join("depth.npy"));
    infer(
        &raw_left,
        &raw_right,
        &rectified,
        &["--calib", s(&calib), "--rectify", "--depth", s(&depth)],
    );
    let bits = |p: &Path| npy(p).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&plain),
        bits(&rectified),
        "the disparity of infer --rectify is not that of infer on rectify's output"
    );
    // The written calib.txt holds the baseline in millimetres: here T's unit.
    for (a, b) in npy(&plain_depth).iter().zip(npy(&depth)) {
        assert!(
            a == &b || (a - b).abs() <= 1e-4 * a.abs(),
            "depth {a} against {b}"
        );
    }
    let raw_depth = dir.join("raw_depth.npy");
    let unrectify = [
        "--calib",
        s(&calib),
        "--rectify",
        "--unrectify",
        "--depth",
        s(&raw_depth),
    ];
    infer(&raw_left, &raw_right, &rectified, &unrectify);
    let raw = npy(&raw_depth);
    let valid = raw.iter().filter(|v| v.is_finite()).count();
    assert!(
        valid > raw.len() / 2,
        "only {valid} of {} raw pixels have a depth",
        raw.len()
    );
}

#[test]
fn a_vertical_rig_is_turned_for_the_network_and_back() {
    let dir = scratch("rectify-vertical");
    let (raw_left, raw_right) = raw_pair(&dir);
    let calib = write(
        &dir,
        "stereo.yml",
        &opencv_rig(small_turn(), [1.0, -60.0, 0.5]),
    );
    let (left, right) = (dir.join("l.png"), dir.join("r.png"));
    let raw = (raw_left.clone(), raw_right.clone());
    assert_ok(&rectify_pair(&calib, &raw, [&left, &right], &[]));
    // The pair the network sees: turned by 90 degrees.
    assert_eq!(load_image(&left).unwrap().size, Size::new(160, 96));
    let weights = checkpoint();
    let out = dir.join("d.npy");
    assert_ok(&mcstereo(&[
        "infer",
        "--weights",
        s(&weights),
        "--iters",
        "1",
        "--left",
        s(&raw_left),
        "--right",
        s(&raw_right),
        "--output",
        s(&out),
        "--calib",
        s(&calib),
        "--rectify",
    ]));
    let (shape, _) = read_npy_f32(&out).unwrap();
    assert_eq!(
        shape,
        [96, 160],
        "the disparity is in the (unturned) rectified left frame"
    );
}

/// Each refusal: exit 1, one line naming the file and what is wrong, with
/// weights that cannot load (so it came first), and nothing written.
#[test]
fn bad_rigs_are_refused_before_the_model_loads() {
    let dir = scratch("rectify-refusals");
    let (raw_left, raw_right) = raw_pair(&dir);
    let not_a_rotation = small_turn() * 1.01;
    let apart = Rotation3::from_euler_angles(0.0, 80f64.to_radians(), 0.0).into_inner();
    let cases = [
        (
            "rotation.yml",
            opencv_rig(not_a_rotation, [-60.0, 0.0, 0.0]),
            "'R'",
        ),
        ("zero.yml", opencv_rig(small_turn(), [0.0, 0.0, 0.0]), "'T'"),
        (
            "apart.yml",
            opencv_rig(apart, [-60.0, 0.0, 0.0]),
            "no valid pixel",
        ),
        (
            "size.yml",
            opencv_rig(small_turn(), [-60.0, 0.0, 0.0])
                .replace("image_width: 160", "image_width: 320"),
            "320x96",
        ),
    ];
    let missing = dir.join("no-such-weights.pth");
    let out = dir.join("out");
    let (disparity, weights) = (out.join("d.npy"), s(&missing).to_owned());
    let infer = |calib: &Path, extra: &[&str]| {
        let mut args = vec!["infer", "--weights", &weights, "--left", s(&raw_left)];
        args.extend(["--right", s(&raw_right), "--output", s(&disparity)]);
        args.extend(["--calib", s(calib), "--rectify"]);
        args.extend(extra);
        mcstereo(&args)
    };
    for (name, text, needle) in cases {
        let calib = write(&dir, name, &text);
        let refused = infer(&calib, &[]);
        assert_clean_failure(&refused, needle);
        assert_clean_failure(&refused, name);
        let rectify = mcstereo(&[
            "rectify",
            "--calib",
            s(&calib),
            "--left",
            s(&raw_left),
            "--right",
            s(&raw_right),
            "--output-dir",
            s(&out),
        ]);
        assert_clean_failure(&rectify, needle);
        assert!(!out.exists(), "{name}: a refusal wrote {}", out.display());
    }
    let good = write(
        &dir,
        "good.yml",
        &opencv_rig(small_turn(), [-60.0, 0.0, 0.0]),
    );
    let unused = infer(&good, &["--unrectify"]);
    assert_clean_failure(&unused, "add --depth");
    // Without --rectify, a raw rig is no rectified calibration: the line
    // says which flag rectifies with it.
    let unrectified = mcstereo(&[
        "infer",
        "--weights",
        &weights,
        "--left",
        s(&raw_left),
        "--right",
        s(&raw_right),
        "--output",
        s(&disparity),
        "--calib",
        s(&good),
    ]);
    assert_clean_failure(&unrectified, "raw (not rectified) rig");
    assert_clean_failure(&unrectified, "add --rectify");
    assert!(!out.exists(), "a refusal wrote {}", out.display());
}

#[test]
fn rectify_takes_folders_and_infer_pairs_its_outputs_again() {
    let dir = scratch("rectify-folders");
    for scene in ["a", "b"] {
        let folder = dir.join("raw").join(scene);
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::copy(fixture_path("case-b", "left.png"), folder.join("im0.png")).unwrap();
        std::fs::copy(fixture_path("case-b", "right.png"), folder.join("im1.png")).unwrap();
    }
    let calib = write(
        &dir,
        "stereo.yml",
        &opencv_rig(small_turn(), [-60.0, 1.5, 0.8]),
    );
    let out = dir.join("rectified");
    let glob = |name: &str| format!("{}/*/{name}", dir.join("raw").display());
    assert_ok(&mcstereo(&[
        "rectify",
        "--calib",
        s(&calib),
        "--left",
        &glob("im0.png"),
        "--right",
        &glob("im1.png"),
        "--output-dir",
        s(&out),
    ]));
    for (side, name) in [
        ("left", "a_im0.png"),
        ("right", "a_im1.png"),
        ("left", "b_im0.png"),
    ] {
        assert!(
            out.join(side).join(name).is_file(),
            "{side}/{name} is missing"
        );
    }
    let written = mcstereo(&[
        "infer",
        "--weights",
        s(&checkpoint()),
        "--iters",
        "1",
        "--left",
        s(&out.join("left")),
        "--right",
        s(&out.join("right")),
        "--output-dir",
        s(&dir.join("disparity")),
    ]);
    assert_ok(&written);
    assert!(dir.join("disparity/a_im0.npy").is_file() && dir.join("disparity/b_im0.npy").is_file());
}
