//! `cv2.fisheye.stereoRectify` with `CALIB_ZERO_DISPARITY`: the rotations
//! as for pinhole lenses (always onto the x axis), and the new camera of
//! each side from `cv2.fisheye.estimateNewCameraMatrixForUndistortRectify`,
//! whose `balance` is our `alpha`; the smaller focal length of the two wins.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::bouguet::{halves, projection};
use super::lens::Lens;
use crate::error::{Error, Result};
use crate::geometry::rig::{Extrinsics, Rectification};
use crate::io::Size;

pub fn stereo_rectify(
    left: &Lens,
    right: &Lens,
    size: Size,
    extrinsics: &Extrinsics,
    balance: f64,
) -> Result<Rectification> {
    let h = halves(extrinsics, 0)?;
    let (f1, c1) = new_camera(left, &h.r1, size, balance)?;
    let (f2, c2) = new_camera(right, &h.r2, size, balance)?;
    let centre = (c1 + c2) * 0.5;
    let focal = f1.min(f2);
    let p1 = projection(focal, (centre.x, centre.y));
    let mut p2 = p1;
    p2[(0, 3)] = h.translation.x * focal;
    Ok(Rectification {
        r1: h.r1,
        r2: h.r2,
        p1,
        p2,
    })
}

/// The vertical focal length and the principal point of the rectified
/// camera that fits the rotated outline's edge midpoints: inside the image
/// at balance 1, the image inside them at balance 0.
fn new_camera(
    lens: &Lens,
    rotation: &Matrix3<f64>,
    size: Size,
    balance: f64,
) -> Result<(f64, Vector2<f64>)> {
    let balance = balance.clamp(0.0, 1.0);
    let (w, h) = (size.width, size.height);
    let midpoints = [(w / 2, 0), (w, h / 2), (w / 2, h), (0, h / 2)];
    let mut points = [Vector2::zeros(); 4];
    for (point, (u, v)) in points.iter_mut().zip(midpoints) {
        let (x, y) = lens
            .unproject_as_opencv(u as f64, v as f64)
            .ok_or_else(|| {
                Error::input(format!(
                    "the fisheye model does not invert at the image's edge pixel ({u}, {v})"
                ))
            })?;
        let ray = rotation * Vector3::new(x, y, 1.0);
        *point = Vector2::new(ray.x / ray.z, ray.y / ray.z);
    }
    let mut centre = points.iter().sum::<Vector2<f64>>() / 4.0;
    // In units of the horizontal focal length, where pixels are square.
    let aspect = lens.fx / lens.fy;
    centre.y *= aspect;
    for p in &mut points {
        p.y *= aspect;
    }
    let fold = |f: fn(f64, f64) -> f64, start: f64, pick: fn(&Vector2<f64>) -> f64| {
        points.iter().map(pick).fold(start, f)
    };
    let (min_x, max_x) = (
        fold(f64::min, f64::MAX, |p| p.x),
        fold(f64::max, f64::MIN, |p| p.x),
    );
    let (min_y, max_y) = (
        fold(f64::min, f64::MAX, |p| p.y),
        fold(f64::max, f64::MIN, |p| p.y),
    );
    let (w, h) = (w as f64, h as f64);
    let fits = [
        w * 0.5 / (centre.x - min_x),
        w * 0.5 / (max_x - centre.x),
        h * 0.5 * aspect / (centre.y - min_y),
        h * 0.5 * aspect / (max_y - centre.y),
    ];
    let f_min = fits.iter().copied().fold(f64::MAX, f64::min);
    let f_max = fits.iter().copied().fold(f64::MIN, f64::max);
    let f = balance * f_min + (1.0 - balance) * f_max;
    let c = -centre * f + Vector2::new(w, h * aspect) * 0.5;
    Ok((f / aspect, Vector2::new(c.x, c.y / aspect)))
}
