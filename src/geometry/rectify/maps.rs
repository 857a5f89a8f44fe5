//! The undistort-rectify maps of `cv2.initUndistortRectifyMap` (and its
//! fisheye twin) as `CV_32FC1` pairs, and the bilinear remap of `cv2.remap`
//! with `INTER_LINEAR` and a black constant border.

use nalgebra::{Matrix3, Matrix3x4, Vector3};
use rayon::prelude::*;

use super::lens::Lens;
use super::turn::Turn;
use crate::error::{Error, Result};
use crate::io::{Size, StereoImage};

/// For each rectified pixel (rows top to bottom), the raw pixel it samples.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelMap {
    pub size: Size,
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    /// The raw image's size, and each pixel's bilinear taps in it (padded).
    source: Size,
    taps: Vec<Tap>,
}

impl PixelMap {
    /// The map of a rectified camera `p` (3x4; its left 3x3 is used)
    /// rotated by `rotation` from the raw camera `lens`, for `raw` images
    /// and a rectified image of `size` laid out by `turn`.
    pub(super) fn build(
        lens: &Lens,
        rotation: &Matrix3<f64>,
        p: &Matrix3x4<f64>,
        raw: Size,
        size: Size,
        turn: Turn,
    ) -> Result<PixelMap> {
        let to_ray = (p.fixed_view::<3, 3>(0, 0) * rotation)
            .try_inverse()
            .ok_or_else(|| Error::input("the rectified projection P R has no inverse"))?;
        let pixels = size
            .pixels()
            .ok_or_else(|| Error::input(format!("{size} is too large")))?;
        let padded = (raw.width + 2).checked_mul(raw.height + 2);
        if padded.is_none_or(|n| n > u32::MAX as usize) {
            return Err(Error::input(format!("{raw} is too large to rectify")));
        }
        let (mut x, mut y) = (vec![0f32; pixels], vec![0f32; pixels]);
        let mut taps = vec![Tap::OUTSIDE; pixels];
        x.par_chunks_mut(size.width)
            .zip(y.par_chunks_mut(size.width))
            .zip(taps.par_chunks_mut(size.width))
            .enumerate()
            .for_each(|(row, ((xs, ys), ts))| {
                let start = to_ray * Vector3::new(0.0, row as f64, 1.0);
                let step = to_ray.column(0);
                lens.project_row(start.into(), [step.x, step.y, step.z], xs, ys);
                for ((t, &x), &y) in ts.iter_mut().zip(&*xs).zip(&*ys) {
                    *t = Tap::at(x, y, raw);
                }
            });
        let (x, y, taps) = match turn {
            Turn::None => (x, y, taps),
            turn => (
                turn.apply(size, &x),
                turn.apply(size, &y),
                turn.apply(size, &taps),
            ),
        };
        Ok(PixelMap {
            size: turn.size(size),
            x,
            y,
            source: raw,
            taps,
        })
    }

    /// `image` (of the raw size) resampled through the map: bilinear,
    /// neighbours outside the image count as black, and the result is
    /// rounded to the nearest whole grey level (ties to even), as
    /// `cv2.remap` does on an 8-bit image. The interpolation is OpenCV 5's,
    /// `v0 + ay (v1 - v0)` in `f32` with `v0`, `v1` interpolated along the
    /// row, so that an 8-bit image comes out bit for bit as OpenCV's where
    /// the maps agree.
    pub fn remap(&self, image: &StereoImage) -> StereoImage {
        let width = self.size.width;
        let plane = width * self.size.height;
        let source_plane = self.source.width * self.source.height;
        let padded: Vec<Vec<f32>> = (0..3)
            .into_par_iter()
            .map(|c| {
                padded(
                    &image.data[c * source_plane..(c + 1) * source_plane],
                    self.source,
                )
            })
            .collect();
        let mut data = vec![0f32; 3 * plane];
        let (red, rest) = data.split_at_mut(plane);
        let (green, blue) = rest.split_at_mut(plane);
        let stride = self.source.width + 2;
        red.par_chunks_mut(width)
            .zip(green.par_chunks_mut(width))
            .zip(blue.par_chunks_mut(width))
            .zip(self.taps.par_chunks(width))
            .for_each(|(((r, g), b), taps)| {
                let rows = [r, g, b];
                remap_row(&padded, stride, taps, rows);
            });
        StereoImage {
            size: self.size,
            data,
        }
    }
}

/// A plane with a border of one black pixel around it: every sampling
/// point then has its four neighbours in it, black outside the image.
fn padded(plane: &[f32], size: Size) -> Vec<f32> {
    let w = size.width + 2;
    let mut out = vec![0f32; w * (size.height + 2)];
    for (row, src) in out.chunks_mut(w).skip(1).zip(plane.chunks(size.width)) {
        row[1..=size.width].copy_from_slice(src);
    }
    out
}

/// One row of the three channels from its taps into the `stride`-wide
/// padded planes: each tap read once for all three.
fn remap_row(planes: &[Vec<f32>], stride: usize, taps: &[Tap], rows: [&mut [f32]; 3]) {
    let [r, g, b] = rows;
    let [pr, pg, pb] = [&planes[0][..], &planes[1][..], &planes[2][..]];
    for (col, tap) in taps.iter().enumerate() {
        let top = tap.index as usize;
        let sample = |src: &[f32]| {
            let (t, u) = (&src[top..top + 2], &src[top + stride..top + stride + 2]);
            lerp(t[0], t[1], u[0], u[1], tap.ax, tap.ay)
        };
        r[col] = sample(pr);
        g[col] = sample(pg);
        b[col] = sample(pb);
    }
}

/// A sampling point's four neighbours in the padded raw plane (the
/// top-left one's index) and its fractional offsets from it; a point none
/// of whose neighbours is inside takes the black corner, unblended.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    index: u32,
    ax: f32,
    ay: f32,
}

impl Tap {
    /// The black corner, unblended.
    const OUTSIDE: Tap = Tap {
        index: 0,
        ax: 0.0,
        ay: 0.0,
    };

    fn at(x: f32, y: f32, size: Size) -> Tap {
        let (w, h) = (size.width as f32, size.height as f32);
        if !(x > -1.0 && y > -1.0 && x < w && y < h) {
            return Tap::OUTSIDE;
        }
        let (x0, y0) = (floor(x), floor(y));
        // In the padded plane, whose pixel (1, 1) is the image's (0, 0).
        let (col, row) = ((x0 + 1.0) as usize, (y0 + 1.0) as usize);
        Tap {
            index: (row * (size.width + 2) + col) as u32,
            ax: x - x0,
            ay: y - y0,
        }
    }
}

/// OpenCV 5's bilinear blend of `p00 p01` (top row) and `p10 p11`, rounded.
fn lerp(p00: f32, p01: f32, p10: f32, p11: f32, ax: f32, ay: f32) -> f32 {
    let v0 = p00 + ax * (p01 - p00);
    let v1 = p10 + ax * (p11 - p10);
    round_ties_even_u8((v0 + ay * (v1 - v0)).clamp(0.0, 255.0))
}

/// `v.round_ties_even()` for `v` in [0, 255]: adding 2^23 leaves no
/// fraction bits, so the addition rounds as the FPU does, to even. (The
/// library call it replaces is the remap's bottleneck without SSE4.1.)
fn round_ties_even_u8(v: f32) -> f32 {
    const SHIFT: f32 = 8_388_608.0;
    (v + SHIFT) - SHIFT
}

/// `x.floor()` for `x` > -2^31, without the library call.
fn floor(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}
