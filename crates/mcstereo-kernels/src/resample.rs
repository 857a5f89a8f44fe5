//! The resampling between GRU levels: `pool2x` (3x3 average pool, stride 2,
//! zero padding 1 counted in the average) and `interp` (bilinear,
//! align_corners = True).
//!
//! candle runs both on one thread, and both sit on every iteration's
//! critical path, with the other cores idle. These versions split the
//! channel planes over rayon and repeat candle's arithmetic term for term, so
//! they give its bits.

use super::{filled, route, with_cpu_slices, written, Route, Takes};
use std::mem::MaybeUninit;

use candle_core::{Result, Tensor};

/// `avg_pool2d(x, 3, stride 2, padding 1)` with the padding counted, (B, C,
/// (H + 1) / 2, (W + 1) / 2).
pub fn avg_pool3x3_s2(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    if route(&[x], Takes::F32) != Route::F32 || h * w == 0 {
        return avg_pool3x3_s2_reference(x);
    }
    let (ho, wo) = (h.div_ceil(2), w.div_ceil(2));
    let x = x.contiguous()?;
    let out = with_cpu_slices([&x], "avg_pool3x3_s2", |[src]: [&[f32]; 1]| {
        // SAFETY: each chunk is one output plane, which `pool_plane` writes whole.
        unsafe {
            written(b * c * ho * wo, ho * wo, |at, dst| {
                pool_plane(input_plane(src, at, ho * wo, h * w), h, w, dst, wo)
            })
        }
    })?;
    Tensor::from_vec(out, (b, c, ho, wo), x.device())
}

/// The input plane of the output plane that starts at element `at`.
fn input_plane(src: &[f32], at: usize, out_plane: usize, in_plane: usize) -> &[f32] {
    &src[at / out_plane * in_plane..][..in_plane]
}

/// One plane of the pool, every pixel of `dst`. The window runs over padded rows and columns
/// `2y-1..2y+2` and `2x-1..2x+2` in candle's order; the padding's terms are
/// skipped, which leaves the sum's bits alone (the sum starts at +0 and adding
/// +0 to anything but -0 is exact, and a sum started at +0 is never -0).
fn pool_plane(plane: &[f32], h: usize, w: usize, dst: &mut [MaybeUninit<f32>], wo: usize) {
    let scale = (1f64 / 9.0) as f32; // candle's T::from_f64(1 / 9)
    for (y, row) in dst.chunks_exact_mut(wo).enumerate() {
        for (x, o) in row.iter_mut().enumerate() {
            let mut sum = 0f32;
            for yy in (2 * y).saturating_sub(1)..(2 * y + 2).min(h) {
                for xx in (2 * x).saturating_sub(1)..(2 * x + 2).min(w) {
                    sum += plane[yy * w + xx];
                }
            }
            o.write(sum * scale);
        }
    }
}

/// Candle-ops version of [`avg_pool3x3_s2`].
pub fn avg_pool3x3_s2_reference(x: &Tensor) -> Result<Tensor> {
    x.pad_with_zeros(2, 1, 1)?
        .pad_with_zeros(3, 1, 1)?
        .avg_pool2d_with_stride(3, 2)
}

/// Bilinear resize of (B, C, H, W) to (B, C, `ho`, `wo`) with align_corners = True.
pub fn bilinear_align_corners(x: &Tensor, ho: usize, wo: usize) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let same_size = (h, w) == (ho, wo);
    if route(&[x], Takes::F32) != Route::F32 || same_size || h * w * ho * wo == 0 {
        return bilinear_align_corners_reference(x, ho, wo);
    }
    let (rows, cols) = (taps(h, ho), taps(w, wo));
    let x = x.contiguous()?;
    let out = with_cpu_slices([&x], "bilinear_align_corners", |[src]: [&[f32]; 1]| {
        filled(b * c * ho * wo, ho * wo, |at, dst| {
            resize_plane(input_plane(src, at, ho * wo, h * w), w, &rows, &cols, dst)
        })
    })?;
    Tensor::from_vec(out, (b, c, ho, wo), x.device())
}

/// The two source indices and the weight of the second, for each output
/// index, computed in f64 as candle computes them.
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f64)> {
    let scale = match n_out {
        0 | 1 => 0.0,
        _ => (n_in - 1) as f64 / (n_out - 1) as f64,
    };
    (0..n_out)
        .map(|i| {
            let at = (scale * i as f64).max(0.0);
            let lo = at.floor() as usize;
            let hi = (lo + 1).min(n_in - 1);
            (lo, hi, (at - lo as f64).clamp(0.0, 1.0))
        })
        .collect()
}

/// One plane of the resize, mixing in f64 in candle's order.
fn resize_plane(
    plane: &[f32],
    w: usize,
    rows: &[(usize, usize, f64)],
    cols: &[(usize, usize, f64)],
    dst: &mut [f32],
) {
    for (row, &(y0, y1, wy)) in dst.chunks_exact_mut(cols.len()).zip(rows) {
        let (top, bottom) = (&plane[y0 * w..][..w], &plane[y1 * w..][..w]);
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(cols) {
            let v_top = top[x0] as f64 * (1.0 - wx) + top[x1] as f64 * wx;
            let v_bottom = bottom[x0] as f64 * (1.0 - wx) + bottom[x1] as f64 * wx;
            *o = (v_top * (1.0 - wy) + v_bottom * wy) as f32;
        }
    }
}

/// Candle-ops version of [`bilinear_align_corners`].
pub fn bilinear_align_corners_reference(x: &Tensor, ho: usize, wo: usize) -> Result<Tensor> {
    x.upsample_bilinear2d(ho, wo, true)
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor};

    use super::*;

    fn bits(t: &Tensor) -> Vec<u32> {
        let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn input(dims: (usize, usize, usize, usize)) -> Tensor {
        Tensor::randn(0f32, 1.0, dims, &Device::Cpu).unwrap()
    }

    #[test]
    fn pool_gives_candles_bits() {
        // Even and odd sizes, one plane and several, a strided input.
        for dims in [(1, 3, 8, 16), (2, 5, 7, 9), (1, 1, 1, 1), (1, 4, 2, 3)] {
            let x = input(dims);
            let got = avg_pool3x3_s2(&x).unwrap();
            let want = avg_pool3x3_s2_reference(&x).unwrap();
            assert_eq!(got.dims(), want.dims(), "{dims:?}");
            assert_eq!(bits(&got), bits(&want), "{dims:?}");
        }
        let strided = input((1, 6, 9, 4)).transpose(2, 3).unwrap();
        let got = avg_pool3x3_s2(&strided).unwrap();
        assert_eq!(
            bits(&got),
            bits(&avg_pool3x3_s2_reference(&strided).unwrap())
        );
    }

    #[test]
    fn bilinear_gives_candles_bits() {
        // Up by two as between the GRU levels, an odd ratio, down, one row.
        let cases = [
            ((1, 3, 4, 8), (8, 16)),
            ((2, 2, 5, 7), (9, 13)),
            ((1, 4, 9, 6), (4, 5)),
            ((1, 2, 1, 5), (3, 10)),
        ];
        for (dims, (ho, wo)) in cases {
            let x = input(dims);
            let got = bilinear_align_corners(&x, ho, wo).unwrap();
            let want = bilinear_align_corners_reference(&x, ho, wo).unwrap();
            assert_eq!(got.dims(), want.dims(), "{dims:?} -> {ho}x{wo}");
            assert_eq!(bits(&got), bits(&want), "{dims:?} -> {ho}x{wo}");
        }
    }

    #[test]
    fn other_dtypes_take_the_reference() {
        let x = input((1, 2, 4, 6)).to_dtype(DType::F64).unwrap();
        let pooled = avg_pool3x3_s2(&x).unwrap();
        assert_eq!(
            (pooled.dtype(), pooled.dims()),
            (DType::F64, &[1, 2, 2, 3][..])
        );
        let resized = bilinear_align_corners(&x, 8, 12).unwrap();
        assert_eq!(resized.dims(), &[1, 2, 8, 12]);
    }
}
