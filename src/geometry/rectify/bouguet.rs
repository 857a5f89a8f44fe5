//! `cv2.stereoRectify` with `CALIB_ZERO_DISPARITY` for pinhole lenses
//! (Bouguet's method): each camera turns by half the rotation between them,
//! then both turn together to put the baseline on the x (or y) axis; the
//! common focal length is then scaled, by `alpha`, between keeping only
//! valid pixels (0) and keeping every source pixel (1). The corner points
//! go through `f32` where OpenCV stores them as `f32`, so that the result
//! agrees with OpenCV 5's to about 1e-9.

use nalgebra::{Matrix3, Matrix3x4, Vector3};

use super::lens::Lens;
use super::rodrigues;
use crate::error::{Error, Result};
use crate::geometry::rig::{Extrinsics, Rectification};
use crate::io::Size;

/// The two rectifying rotations and the translation in the rectified
/// frame, which lies along `axis` (0 = x, 1 = y).
pub struct Halves {
    pub r1: Matrix3<f64>,
    pub r2: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

/// Each camera rotated by half of `R` towards the other, then both by the
/// rotation that takes the baseline onto `axis`.
pub fn halves(extrinsics: &Extrinsics, axis: usize) -> Result<Halves> {
    let rotation_vector = rodrigues::vector(&extrinsics.rotation)
        .ok_or_else(|| Error::input("R has no nearest rotation (its SVD does not converge)"))?;
    let half = rodrigues::matrix(&(rotation_vector * -0.5));
    let t = half * extrinsics.translation;
    let length = t.norm();
    if !(length > 0.0 && length.is_finite()) {
        return Err(Error::input(format!(
            "the baseline |T| is {length}, not positive and finite"
        )));
    }
    let mut target = Vector3::zeros();
    target[axis] = if t[axis] > 0.0 { 1.0 } else { -1.0 };
    let mut turn = t.cross(&target);
    let turn_norm = turn.norm();
    if turn_norm > 0.0 {
        turn *= (t[axis].abs() / length).acos() / turn_norm;
    }
    let turn = rodrigues::matrix(&turn);
    let r2 = turn * half;
    Ok(Halves {
        r1: turn * half.transpose(),
        r2,
        translation: r2 * extrinsics.translation,
    })
}

/// R1 R2 P1 P2 of `cv2.stereoRectify(..., flags=CALIB_ZERO_DISPARITY,
/// alpha=alpha)` with the new size equal to `size`, and for each camera
/// whether its valid region at alpha 0 (OpenCV's `validPixROI`) holds a pixel.
pub fn stereo_rectify(
    left: &Lens,
    right: &Lens,
    size: Size,
    extrinsics: &Extrinsics,
    alpha: f64,
) -> Result<(Rectification, [bool; 2])> {
    let t = extrinsics.translation;
    let axis = if t.x.abs() > t.y.abs() { 0 } else { 1 };
    let h = halves(extrinsics, axis)?;
    // The focal length across the baseline, averaged: it keeps the epipolar
    // lines of both images on the same rows (or columns).
    let across = 1 - axis;
    let focal = (left.focal(across) + right.focal(across)) * 0.5;
    let c1 = centre(left, &h.r1, focal, size);
    let c2 = centre(right, &h.r2, focal, size);
    let fit = Fit {
        centre: ((c1.0 + c2.0) * 0.5, (c1.1 + c2.1) * 0.5),
        size,
    };
    let mut p1 = projection(focal, fit.centre);
    let mut p2 = p1;
    p2[(axis, 3)] = h.translation[axis] * focal;
    let (inner1, outer1) = rectangles(left, &h.r1, &p1, size);
    let (inner2, outer2) = rectangles(right, &h.r2, &p2, size);
    let s0 = fit
        .ratios(inner1)
        .into_iter()
        .chain(fit.ratios(inner2))
        .fold(f64::MIN, f64::max);
    let s1 = fit
        .ratios(outer1)
        .into_iter()
        .chain(fit.ratios(outer2))
        .fold(f64::MAX, f64::min);
    let alpha = alpha.min(1.0);
    let scale = s0 * (1.0 - alpha) + s1 * alpha;
    let (cx, cy) = fit.resized();
    for p in [&mut p1, &mut p2] {
        p[(0, 0)] = focal * scale;
        p[(1, 1)] = focal * scale;
        p[(0, 2)] = cx;
        p[(1, 2)] = cy;
    }
    p2[(axis, 3)] *= scale;
    let valid = [
        fit.has_valid_pixel(inner1, s0),
        fit.has_valid_pixel(inner2, s0),
    ];
    Ok((
        Rectification {
            r1: h.r1,
            r2: h.r2,
            p1,
            p2,
        },
        valid,
    ))
}

/// `[f 0 cx 0; 0 f cy 0; 0 0 1 0]`.
pub fn projection(focal: f64, (cx, cy): (f64, f64)) -> Matrix3x4<f64> {
    Matrix3x4::new(
        focal, 0.0, cx, 0.0, //
        0.0, focal, cy, 0.0, //
        0.0, 0.0, 1.0, 0.0,
    )
}

impl Lens {
    fn focal(&self, axis: usize) -> f64 {
        if axis == 0 {
            self.fx
        } else {
            self.fy
        }
    }
}

/// The principal point that centres the four undistorted, rotated image
/// corners (seen by a camera of focal length `focal`) in the image.
fn centre(lens: &Lens, rotation: &Matrix3<f64>, focal: f64, size: Size) -> (f64, f64) {
    let (w, h) = ((size.width - 1) as f32, (size.height - 1) as f32);
    let (mut sum_x, mut sum_y) = (0.0, 0.0);
    for (u, v) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
        let (x, y) = lens
            .unproject_as_opencv(f64::from(u), f64::from(v))
            .unwrap_or((f64::NAN, f64::NAN));
        let ray = rotation * Vector3::new(f64::from(x as f32), f64::from(y as f32), 1.0);
        sum_x += f64::from((focal * (ray.x / ray.z)) as f32);
        sum_y += f64::from((focal * (ray.y / ray.z)) as f32);
    }
    (
        f64::from(w) / 2.0 - sum_x / 4.0,
        f64::from(h) / 2.0 - sum_y / 4.0,
    )
}

/// A rectangle of the rectified image.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x: f64,
    y: f64,
    width: f64,
    height: f64,
}

/// The rectangle inside which every rectified pixel has a source pixel
/// (inner) and the one that holds every source pixel (outer), from the
/// source pixels on the border of a 9x9 grid over the pixel centres (as
/// OpenCV 5 samples them), undistorted and projected.
fn rectangles(
    lens: &Lens,
    rotation: &Matrix3<f64>,
    p: &Matrix3x4<f64>,
    size: Size,
) -> (Rect, Rect) {
    const N: usize = 9;
    let to_pixel = p.fixed_view::<3, 3>(0, 0) * rotation;
    let step_x = (size.width - 1) as f64 / (N - 1) as f64;
    let step_y = (size.height - 1) as f64 / (N - 1) as f64;
    let (mut i_x0, mut i_x1, mut i_y0, mut i_y1) = (f64::MIN, f64::MAX, f64::MIN, f64::MAX);
    let (mut o_x0, mut o_x1, mut o_y0, mut o_y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let edge = |i: usize| i == 0 || i == N - 1;
    for y in 0..N {
        for x in (0..N).filter(|&x| edge(x) || edge(y)) {
            let (nx, ny) = lens
                .unproject_as_opencv(x as f64 * step_x, y as f64 * step_y)
                .unwrap_or((f64::NAN, f64::NAN));
            let q = to_pixel * Vector3::new(nx, ny, 1.0);
            let (px, py) = (q.x / q.z, q.y / q.z);
            (o_x0, o_x1, o_y0, o_y1) = (o_x0.min(px), o_x1.max(px), o_y0.min(py), o_y1.max(py));
            if x == 0 {
                i_x0 = i_x0.max(px);
            }
            if x == N - 1 {
                i_x1 = i_x1.min(px);
            }
            if y == 0 {
                i_y0 = i_y0.max(py);
            }
            if y == N - 1 {
                i_y1 = i_y1.min(py);
            }
        }
    }
    let rect = |x0: f64, x1: f64, y0: f64, y1: f64| Rect {
        x: x0,
        y: y0,
        width: x1 - x0,
        height: y1 - y0,
    };
    (rect(i_x0, i_x1, i_y0, i_y1), rect(o_x0, o_x1, o_y0, o_y1))
}

/// The common principal point of the rectified cameras before the zoom,
/// and the image size, against which the zoom is fitted.
struct Fit {
    centre: (f64, f64),
    size: Size,
}

impl Fit {
    /// The principal point scaled to the new size, which is the input's:
    /// the same point, in OpenCV's order of operations (which may move its
    /// last bit).
    fn resized(&self) -> (f64, f64) {
        let (w, h) = (self.size.width as f64, self.size.height as f64);
        (w * self.centre.0 / w, h * self.centre.1 / h)
    }

    /// The zooms that put each side of `r` on the image's border: the
    /// largest fits the inner rectangles into the image (alpha 0), the
    /// smallest the image into the outer ones (alpha 1).
    fn ratios(&self, r: Rect) -> [f64; 4] {
        let (cx, cy) = self.centre;
        let (ncx, ncy) = self.resized();
        let (w, h) = (self.size.width as f64, self.size.height as f64);
        [
            ncx / (cx - r.x),
            ncy / (cy - r.y),
            (w - 1.0 - ncx) / (r.x + r.width - cx),
            (h - 1.0 - ncy) / (r.y + r.height - cy),
        ]
    }

    /// Whether the inner rectangle `r`, zoomed by `scale`, keeps a pixel
    /// inside the image: OpenCV's `validPixROI` is not empty.
    fn has_valid_pixel(&self, r: Rect, scale: f64) -> bool {
        let (cx, cy) = self.centre;
        let (ncx, ncy) = self.resized();
        let x = ((r.x - cx) * scale + ncx).ceil();
        let y = ((r.y - cy) * scale + ncy).ceil();
        let width = (r.width * scale).floor();
        let height = (r.height * scale).floor();
        let (x0, x1) = (x.max(0.0), (x + width).min(self.size.width as f64));
        let (y0, y1) = (y.max(0.0), (y + height).min(self.size.height as f64));
        x1 > x0 && y1 > y0
    }
}
