//! `--write-calib`: a rectified rig as OpenCV FileStorage YAML, which
//! `cv2.FileStorage` and [`Rig::read`](crate::geometry::Rig::read) read, or
//! as a Middlebury `calib.txt`, which `infer --calib` reads.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{DMatrix, Matrix3x4, Matrix4};

use crate::error::{Error, Result};
use crate::geometry::rig::Rectification;
use crate::io::{write_all, write_atomic, Size};

/// Writes the rectified cameras `P1`, `P2` of `rectification` for images of
/// `size`: as OpenCV YAML for `.yml`/`.yaml` (a rig of its own: `M1 D1 M2
/// D2 R T` of the rectified cameras, with `R1 = R2 = I`, `P1 P2 Q` and the
/// size, T in the calibration's unit), or as a Middlebury `calib.txt` for
/// `.txt` (the baseline in millimetres, by `millimetres_per_unit`; a
/// horizontal rig with the right camera on the right only).
pub fn write_rectified_calib(
    path: impl AsRef<Path>,
    rectification: &Rectification,
    size: Size,
    millimetres_per_unit: f64,
) -> Result<()> {
    let path = path.as_ref();
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let text = match extension.as_deref() {
        Some("yml" | "yaml") => opencv_yaml(rectification, size),
        Some("txt") => middlebury(rectification, size, millimetres_per_unit)
            .map_err(|m| Error::format(path, m))?,
        _ => {
            return Err(Error::format(
                path,
                "a calibration is written as OpenCV YAML (.yml, .yaml) or as a Middlebury calib.txt (.txt)",
            ))
        }
    };
    write_atomic(path, |w| write_all(w, text.as_bytes(), path))
}

/// OpenCV's `Q` of `stereoRectify`: `[x y d 1] -> [X Y Z W]`, with the
/// disparity along the rig's axis.
fn reprojection(r: &Rectification) -> Matrix4<f64> {
    let t = r.translation();
    let (axis, shift) = match r.is_vertical() {
        false => (t.x, r.p1[(0, 2)] - r.p2[(0, 2)]),
        true => (t.y, r.p1[(1, 2)] - r.p2[(1, 2)]),
    };
    let (f, cx, cy) = (r.p1[(0, 0)], r.p1[(0, 2)], r.p1[(1, 2)]);
    Matrix4::new(
        1.0,
        0.0,
        0.0,
        -cx, //
        0.0,
        1.0,
        0.0,
        -cy, //
        0.0,
        0.0,
        0.0,
        f, //
        0.0,
        0.0,
        -1.0 / axis,
        shift / axis,
    )
}

fn opencv_yaml(r: &Rectification, size: Size) -> String {
    let k = |p: &Matrix3x4<f64>| {
        DMatrix::from_iterator(3, 3, p.fixed_view::<3, 3>(0, 0).iter().copied())
    };
    let matrices: [(&str, DMatrix<f64>); 10] = [
        ("M1", k(&r.p1)),
        ("D1", DMatrix::zeros(1, 5)),
        ("M2", k(&r.p2)),
        ("D2", DMatrix::zeros(1, 5)),
        ("R", DMatrix::identity(3, 3)),
        (
            "T",
            DMatrix::from_column_slice(3, 1, r.translation().as_slice()),
        ),
        ("R1", DMatrix::identity(3, 3)),
        ("R2", DMatrix::identity(3, 3)),
        ("P1", DMatrix::from_column_slice(3, 4, r.p1.as_slice())),
        ("P2", DMatrix::from_column_slice(3, 4, r.p2.as_slice())),
    ];
    let mut out = format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\n",
        size.width, size.height
    );
    let q = reprojection(r);
    let q = ("Q", DMatrix::from_column_slice(4, 4, q.as_slice()));
    for (key, m) in matrices.iter().chain([&q]) {
        let data: Vec<String> = m.transpose().iter().map(|v| format!("{v:?}")).collect();
        let _ = write!(
            out,
            "{key}: !!opencv-matrix\n   rows: {}\n   cols: {}\n   dt: d\n   data: [ {} ]\n",
            m.nrows(),
            m.ncols(),
            data.join(", ")
        );
    }
    out
}

fn middlebury(
    r: &Rectification,
    size: Size,
    millimetres_per_unit: f64,
) -> std::result::Result<String, String> {
    let t = r.translation();
    if r.is_vertical() || t.x >= 0.0 {
        return Err(format!(
            "a Middlebury calib.txt holds a horizontal rig with the right camera on the \
             right, but the right camera's centre is at {:?} in the left's frame",
            -t
        ));
    }
    let camera = |p: &Matrix3x4<f64>| {
        format!(
            "[{:?} 0 {:?}; 0 {:?} {:?}; 0 0 1]",
            p[(0, 0)],
            p[(0, 2)],
            p[(1, 1)],
            p[(1, 2)]
        )
    };
    Ok(format!(
        "cam0={}\ncam1={}\ndoffs={:?}\nbaseline={:?}\nwidth={}\nheight={}\n",
        camera(&r.p1),
        camera(&r.p2),
        r.p2[(0, 2)] - r.p1[(0, 2)],
        -t.x * millimetres_per_unit,
        size.width,
        size.height
    ))
}
