//! Rectification against OpenCV 5 (opencv-python-headless): for synthetic
//! rigs of every lens model, tests/opencv/rectify_oracle.py writes what
//! `cv2.stereoRectify` / `cv2.fisheye.stereoRectify`,
//! `cv2.initUndistortRectifyMap` and `cv2.remap` make of them; mcstereo must
//! agree within issue 37's bounds. The Python is `MCSTEREO_OPENCV_PYTHON`
//! (.ci/opencv makes one); without it the tests fail.

use std::path::{Path, PathBuf};
use std::process::Command;

use mcstereo::geometry::{Camera, Distortion, Extrinsics, Rectification, Rectifier, Rig};
use mcstereo::io::{load_image, read_npy_f32, FloatMap, Size};
use mcstereo::testing::TempDir;
use nalgebra::{Matrix3, Matrix3x4, Vector3};
use serde_json::Value;

const RIGS: [&str; 9] = [
    "radtan_a0",
    "radtan_a1",
    "rational_a0",
    "rational_a1",
    "fisheye_a0",
    "fisheye_a1",
    "vertical_a0",
    "vertical_a1",
    "kitti_a0",
];

/// The oracle's outputs in a fresh folder.
fn oracle() -> TempDir {
    let python = std::env::var_os("MCSTEREO_OPENCV_PYTHON").unwrap_or_else(|| {
        panic!(
            "MCSTEREO_OPENCV_PYTHON is not set: it must name a Python with \
             opencv-python-headless 5 and numpy (.ci/opencv makes one)"
        )
    });
    let dir = TempDir::new("rectify-opencv");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/opencv/rectify_oracle.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", PathBuf::from(&python).display()));
    assert!(
        out.status.success(),
        "the OpenCV oracle failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(items) => items.iter().flat_map(numbers).collect(),
        n => vec![n.as_f64().unwrap()],
    }
}

fn matrix3(v: &Value) -> Matrix3<f64> {
    Matrix3::from_row_slice(&numbers(v))
}

fn matrix3x4(v: &Value) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(&numbers(v))
}

fn distortion(model: &str, coefficients: &[f64]) -> Distortion {
    match model {
        "radtan" => Distortion::RadialTangential(coefficients.try_into().unwrap()),
        "rational" => Distortion::Rational(coefficients.try_into().unwrap()),
        "fisheye" => Distortion::Fisheye(coefficients.try_into().unwrap()),
        "none" => Distortion::None,
        other => panic!("no model {other}"),
    }
}

fn size(rig: &Value) -> Size {
    Size::new(
        rig["height"].as_u64().unwrap() as usize,
        rig["width"].as_u64().unwrap() as usize,
    )
}

fn rig(rig: &Value) -> Rig {
    let model = rig["model"].as_str().unwrap_or("none");
    let camera = |k: &str, d: &str| Camera {
        matrix: matrix3(&rig[k]),
        distortion: if rig[d].is_null() {
            Distortion::None
        } else {
            distortion(model, &numbers(&rig[d]))
        },
    };
    Rig {
        left: camera("K1", "D1"),
        right: camera("K2", "D2"),
        extrinsics: Some(Extrinsics {
            rotation: matrix3(&rig["R"]),
            translation: Vector3::from_row_slice(&numbers(&rig["T"])),
        }),
        rectification: None,
        image_size: Some(size(rig)),
        millimetres_per_unit: None,
    }
}

fn opencv_rectification(rig: &Value) -> Rectification {
    Rectification {
        r1: matrix3(&rig["R1"]),
        r2: matrix3(&rig["R2"]),
        p1: matrix3x4(&rig["P1"]),
        p2: matrix3x4(&rig["P2"]),
    }
}

/// `max |a - b| / max |b|` over the entries.
fn relative<'a>(a: impl IntoIterator<Item = &'a f64>, b: impl IntoIterator<Item = &'a f64>) -> f64 {
    let (a, b): (Vec<f64>, Vec<f64>) = (
        a.into_iter().copied().collect(),
        b.into_iter().copied().collect(),
    );
    let scale = b.iter().fold(0f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(&b)
        .fold(0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

fn assert_rectification_close(name: &str, ours: &Rectification, theirs: &Rectification) -> f64 {
    let mut worst = 0f64;
    for (what, a, b) in [
        ("R1", ours.r1.as_slice(), theirs.r1.as_slice()),
        ("R2", ours.r2.as_slice(), theirs.r2.as_slice()),
        ("P1", ours.p1.as_slice(), theirs.p1.as_slice()),
        ("P2", ours.p2.as_slice(), theirs.p2.as_slice()),
    ] {
        let error = relative(a, b);
        assert!(
            error <= 1e-6,
            "{name}: {what} is {error:.2e} (relative) from OpenCV's"
        );
        worst = worst.max(error);
    }
    worst
}

/// The largest distance between our map and OpenCV's over the pixels that
/// sample within one image size of the raw image (further out, both are
/// black and f32 spacing alone passes 1e-3); both must be non-finite alike.
fn map_error(name: &str, ours: &[f32], theirs: &[f32], extent: f32) -> f64 {
    let mut worst = 0f64;
    for (i, (&a, &b)) in ours.iter().zip(theirs).enumerate() {
        assert_eq!(
            a.is_finite(),
            b.is_finite(),
            "{name}: pixel {i}: {a} against OpenCV's {b}"
        );
        if b.is_finite() && b.abs() < 2.0 * extent {
            worst = worst.max(f64::from((a - b).abs()));
        }
    }
    worst
}

fn npy(dir: &Path, name: &str) -> Vec<f32> {
    read_npy_f32(dir.join(name)).unwrap().1
}

#[test]
fn rectification_maps_and_images_match_opencv() {
    let out = oracle();
    for name in RIGS {
        let dir = out.path().join(name);
        let spec = json(&dir.join("rig.json"));
        assert!(spec["opencv"].as_str().unwrap().starts_with('5'), "{spec}");
        let size = size(&spec);
        let alpha = spec["alpha"].as_f64().unwrap();
        let rectifier = Rectifier::new(&rig(&spec), size, alpha).unwrap();
        let theirs = opencv_rectification(&spec);
        let projection_error = assert_rectification_close(name, rectifier.rectification(), &theirs);
        let turned = spec["rot90"].as_i64().unwrap() % 2 != 0;
        let expected_size = if turned {
            Size::new(size.width, size.height)
        } else {
            size
        };
        assert_eq!(rectifier.output_size(), expected_size, "{name}");

        let raw = [
            load_image(dir.join("left.png")).unwrap(),
            load_image(dir.join("right.png")).unwrap(),
        ];
        let (left, right) = rectifier.rectify(&raw[0], &raw[1]).unwrap();
        for ((side, map), ours) in ["left", "right"]
            .into_iter()
            .zip(rectifier.maps())
            .zip([left, right])
        {
            let (mx, my) = (
                npy(&dir, &format!("{side}_x.npy")),
                npy(&dir, &format!("{side}_y.npy")),
            );
            let extent = size.width.max(size.height) as f32;
            let error =
                map_error(name, &map.x, &mx, extent).max(map_error(name, &map.y, &my, extent));
            assert!(
                error <= 1e-3,
                "{name} {side}: the map is {error:.2e} px from OpenCV's"
            );

            let expected = load_image(dir.join(format!("{side}_rect.png"))).unwrap();
            assert_eq!(expected.size, ours.size, "{name} {side}");
            let inside = |x: f32, y: f32| {
                x >= 0.0
                    && y >= 0.0
                    && x <= (size.width - 1) as f32
                    && y <= (size.height - 1) as f32
            };
            let plane = ours.size.pixels().unwrap();
            let (mut compared, mut close) = (0usize, 0usize);
            for i in 0..plane {
                if !(inside(map.x[i], map.y[i]) && inside(mx[i], my[i])) {
                    continue;
                }
                for c in 0..3 {
                    compared += 1;
                    close += usize::from(
                        (ours.data[c * plane + i] - expected.data[c * plane + i]).abs() <= 1.0,
                    );
                }
            }
            let share = close as f64 / compared as f64;
            assert!(
                compared > plane,
                "{name} {side}: only {compared} values map inside"
            );
            assert!(
                share >= 0.999,
                "{name} {side}: {share:.5} of the values within 1 grey level"
            );
            println!(
                "{name} {side}: R/P {projection_error:.1e} relative, map {error:.1e} px, \
                 {share:.5} of {compared} values within 1 grey level"
            );
        }
    }
}

#[test]
fn the_files_rectification_is_used_as_given() {
    let out = oracle();
    let dir = out.path().join("rational_a1");
    let spec = json(&dir.join("rig.json"));
    let mut given = rig(&spec);
    given.extrinsics = None;
    given.rectification = Some(opencv_rectification(&spec));
    // An alpha that would change a computed rectification changes nothing here.
    let rectifier = Rectifier::new(&given, size(&spec), 0.0).unwrap();
    assert_eq!(
        rectifier.rectification(),
        given.rectification.as_ref().unwrap()
    );
    let [left, _] = rectifier.maps();
    let extent = 320.0;
    let error = map_error("given", &left.x, &npy(&dir, "left_x.npy"), extent).max(map_error(
        "given",
        &left.y,
        &npy(&dir, "left_y.npy"),
        extent,
    ));
    assert!(
        error <= 1e-3,
        "the map of the given rectification is {error:.2e} px from OpenCV's"
    );
}

/// Each raw left pixel takes the value of the rectified pixel nearest to
/// where `cv2.undistortPoints` (iterated to convergence) sends it, and NaN
/// where that falls outside the rectified image.
#[test]
fn unrectify_follows_opencvs_rays_and_a_rig_without_valid_pixels_is_refused() {
    let out = oracle();
    for name in ["radtan_a1", "fisheye_a0", "vertical_a0"] {
        let dir = out.path().join(name);
        let spec = json(&dir.join("rig.json"));
        let size = size(&spec);
        let rectifier = Rectifier::new(&rig(&spec), size, spec["alpha"].as_f64().unwrap()).unwrap();
        let label = |x: usize, y: usize| (x + 4096 * y) as f32;
        let labels = (0..size.height)
            .flat_map(|y| (0..size.width).map(move |x| label(x, y)))
            .collect();
        let map = FloatMap::disparity(size, labels).unwrap();
        let back = rectifier.unrectify(&map).unwrap();
        let rays = npy(&dir, "left_rays.npy");
        let agree = (0..size.pixels().unwrap())
            .filter(|&i| {
                let (x, y) = (rays[2 * i].round(), rays[2 * i + 1].round());
                let fits = x >= 0.0 && y >= 0.0 && x < size.width as f32 && y < size.height as f32;
                let expected = fits.then(|| label(x as usize, y as usize));
                expected.map_or(back.data[i].is_nan(), |e| back.data[i] == e)
            })
            .count();
        let share = agree as f64 / size.pixels().unwrap() as f64;
        assert!(
            share >= 0.999,
            "{name}: {share:.5} of the raw pixels agree with OpenCV's rays"
        );
    }

    let spec = json(&out.path().join("refused.json"));
    let error = Rectifier::new(&rig(&spec), size(&spec), 0.0)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("no valid pixel in the left image"),
        "{error}"
    );
}
