//! The undistort-rectify maps of `cv2.initUndistortRectifyMap` (and its
//! fisheye twin) as `CV_32FC1` pairs, and the bilinear remap of `cv2.remap`
//! with `INTER_LINEAR` and a black constant border.

use nalgebra::{Matrix3, Matrix3x4};
use rayon::prelude::*;

use super::lens::Lens;
use crate::error::{Error, Result};
use crate::io::{Size, StereoImage};

/// For each rectified pixel (rows top to bottom), the raw pixel it samples.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelMap {
    pub size: Size,
    pub x: Vec<f32>,
    pub y: Vec<f32>,
}

impl PixelMap {
    /// The map of a rectified camera `p` (3x4; its left 3x3 is used)
    /// rotated by `rotation` from the raw camera `lens`.
    pub(super) fn build(
        lens: &Lens,
        rotation: &Matrix3<f64>,
        p: &Matrix3x4<f64>,
        size: Size,
    ) -> Result<PixelMap> {
        let to_ray = (p.fixed_view::<3, 3>(0, 0) * rotation)
            .try_inverse()
            .ok_or_else(|| Error::input("the rectified projection P R has no inverse"))?;
        let pixels = size
            .pixels()
            .ok_or_else(|| Error::input(format!("{size} is too large")))?;
        let (mut x, mut y) = (vec![0f32; pixels], vec![0f32; pixels]);
        x.par_chunks_mut(size.width)
            .zip(y.par_chunks_mut(size.width))
            .enumerate()
            .for_each(|(row, (xs, ys))| {
                let row = row as f64;
                for (col, (mx, my)) in xs.iter_mut().zip(ys.iter_mut()).enumerate() {
                    let ray = to_ray * nalgebra::Vector3::new(col as f64, row, 1.0);
                    let (u, v) = lens.project(ray.x, ray.y, ray.z);
                    (*mx, *my) = (u as f32, v as f32);
                }
            });
        Ok(PixelMap { size, x, y })
    }

    /// The map of the same rectified image laid out by `layout`, which
    /// gives, for each pixel of the new layout, the index of its pixel here.
    pub(super) fn relaid(&self, size: Size, layout: &[usize]) -> PixelMap {
        PixelMap {
            size,
            x: layout.iter().map(|&i| self.x[i]).collect(),
            y: layout.iter().map(|&i| self.y[i]).collect(),
        }
    }

    /// Whether rectified pixel `i` samples inside a `size` raw image.
    pub fn is_inside(&self, i: usize, size: Size) -> bool {
        let (x, y) = (self.x[i], self.y[i]);
        x >= 0.0 && y >= 0.0 && x <= (size.width - 1) as f32 && y <= (size.height - 1) as f32
    }

    /// `image` resampled through the map: bilinear, neighbours outside the
    /// image count as black, and the result is rounded to the nearest whole
    /// grey level (ties to even), as `cv2.remap` does on an 8-bit image. The
    /// interpolation is OpenCV 5's, `v0 + ay (v1 - v0)` in `f32` with
    /// `v0`, `v1` interpolated along the row, so that an 8-bit image comes
    /// out bit for bit as OpenCV's where the maps agree.
    pub fn remap(&self, image: &StereoImage) -> StereoImage {
        let plane = self.x.len();
        let mut data = vec![0f32; 3 * plane];
        let (red, rest) = data.split_at_mut(plane);
        let (green, blue) = rest.split_at_mut(plane);
        let width = self.size.width;
        let source = image.size;
        let source_plane = source.height * source.width;
        red.par_chunks_mut(width)
            .zip(green.par_chunks_mut(width))
            .zip(blue.par_chunks_mut(width))
            .enumerate()
            .for_each(|(row, ((r, g), b))| {
                for col in 0..width {
                    let i = row * width + col;
                    let Some(taps) = Taps::at(self.x[i], self.y[i], source) else {
                        continue;
                    };
                    for (c, out) in [&mut r[col], &mut g[col], &mut b[col]]
                        .into_iter()
                        .enumerate()
                    {
                        *out = taps.sample(&image.data[c * source_plane..(c + 1) * source_plane]);
                    }
                }
            });
        StereoImage {
            size: self.size,
            data,
        }
    }
}

/// The four neighbours of a sampling point (`None` outside the image) and
/// the point's fractional offsets from the top-left one.
struct Taps {
    index: [Option<usize>; 4],
    ax: f32,
    ay: f32,
}

impl Taps {
    /// `None` where no neighbour lies inside (and for non-finite points).
    fn at(x: f32, y: f32, size: Size) -> Option<Taps> {
        let (w, h) = (size.width as f32, size.height as f32);
        if !(x > -1.0 && y > -1.0 && x < w && y < h) {
            return None;
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (ix, iy) = (x0 as isize, y0 as isize);
        let inside = |dx: isize, dy: isize| {
            let (px, py) = (ix + dx, iy + dy);
            let fits =
                px >= 0 && py >= 0 && (px as usize) < size.width && (py as usize) < size.height;
            fits.then(|| py as usize * size.width + px as usize)
        };
        Some(Taps {
            index: [inside(0, 0), inside(1, 0), inside(0, 1), inside(1, 1)],
            ax: x - x0,
            ay: y - y0,
        })
    }

    fn sample(&self, plane: &[f32]) -> f32 {
        let [p00, p01, p10, p11] = self.index.map(|i| i.map_or(0.0, |i| plane[i]));
        let v0 = p00 + self.ax * (p01 - p00);
        let v1 = p10 + self.ax * (p11 - p10);
        (v0 + self.ay * (v1 - v0))
            .round_ties_even()
            .clamp(0.0, 255.0)
    }
}
