//! Back from the rectified left image to the raw one: for each raw pixel,
//! the rectified pixel that sees the same ray. Depth is carried over from
//! the nearest rectified pixel, not interpolated, so that no value is made
//! up between a near and a far surface.

use nalgebra::{Matrix3, Matrix3x4, Vector3};
use rayon::prelude::*;

use super::lens::Lens;
use crate::io::Size;

/// For each raw pixel (rows top to bottom), the index of its nearest
/// rectified pixel in a `rectified` image, or `None` where the ray falls
/// outside it or the lens model does not invert.
pub fn nearest_rectified(
    lens: &Lens,
    rotation: &Matrix3<f64>,
    p: &Matrix3x4<f64>,
    raw: Size,
    rectified: Size,
) -> Vec<Option<usize>> {
    let to_pixel = p.fixed_view::<3, 3>(0, 0) * rotation;
    (0..raw.height * raw.width)
        .into_par_iter()
        .map(|i| {
            let (u, v) = ((i % raw.width) as f64, (i / raw.width) as f64);
            let (x, y) = lens.unproject(u, v)?;
            let q = to_pixel * Vector3::new(x, y, 1.0);
            if q.z <= 0.0 {
                return None;
            }
            let (col, row) = ((q.x / q.z).round(), (q.y / q.z).round());
            let fits = col >= 0.0
                && row >= 0.0
                && col < rectified.width as f64
                && row < rectified.height as f64;
            fits.then(|| row as usize * rectified.width + col as usize)
        })
        .collect()
}
