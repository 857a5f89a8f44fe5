//! The 4x4, stride-2, padding-1 transposed convolution of `fnet.deconv8_4`, as
//! GEMMs and a 2x2 phase interleave. candle's CPU conv_transpose2d loops
//! over pixels and taps directly, far slower in float64 (which fnet runs in).
//! The interleave is one parallel pass over the output planes: built from
//! candle's narrow, pad, add and stack it made about 40 fresh buffers of the
//! output's size per call, and the kernel's zeroing of their pages alone took
//! as long as the GEMM, mostly on one thread.

use candle_core::{Result, Tensor, WithDType};

use super::{fill_uninit, route, with_cpu_slices, Route, Takes};

/// `F.conv_transpose2d(x, weight, stride=2, padding=1)` for weight (Cin, Cout, 4, 4),
/// with the weight laid out for the GEMMs once, when the model loads: rearranged
/// at every call, it was a 4 MiB strided copy in f64 on one thread, per image.
#[derive(Debug, Clone)]
pub struct ConvTranspose4x4S2 {
    weight: Tensor,
    /// `rows[(co, ky, kx), ci] = weight[ci, co, ky, kx]`; `None` for other kernel
    /// sizes, which candle's own implementation runs.
    rows: Option<Tensor>,
}

impl ConvTranspose4x4S2 {
    pub fn new(weight: Tensor) -> Result<Self> {
        let (c_in, c_out, kh, kw) = weight.dims4()?;
        let rows = if (kh, kw) == (4, 4) {
            Some(weight.reshape((c_in, c_out * 16))?.t()?.contiguous()?)
        } else {
            None
        };
        Ok(Self { weight, rows })
    }

    /// The (Cin, Cout, 4, 4) weight.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Other devices and dtypes go to candle's own implementation.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, h, w) = x.dims4()?;
        let route = route(&[x, &self.weight], Takes::F32OrF64);
        let rows = match &self.rows {
            Some(rows) if rows.dim(1)? == c_in && route != Route::Reference && h * w > 0 => rows,
            _ => return conv_transpose2d_s2_reference(x, &self.weight),
        };
        // cols[(co, ky, kx), iy * w + ix] = sum_ci W[ci, co, ky, kx] x[b, ci, iy, ix]
        let x = x.reshape((b, c_in, h * w))?;
        match route {
            Route::F64 => interleave::<f64>(rows, &x, h, w),
            _ => interleave::<f32>(rows, &x, h, w),
        }
    }
}

/// [`ConvTranspose4x4S2`] for a weight used once.
pub fn conv_transpose2d_s2(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    ConvTranspose4x4S2::new(weight.clone())?.forward(x)
}

/// Output channels per GEMM. The tap matrix of all channels at once is four
/// times the output's size: at 384x1248 in f64 that was 61 MiB per image, at
/// the run's peak of memory.
const GROUP: usize = 8;

/// The (B, Cout, 2h, 2w) output, from the tap planes of `GROUP` channels at a
/// time: `wt` (Cout * 16, Cin) times each image of `x` (B, Cin, h * w).
fn interleave<T: WithDType>(wt: &Tensor, x: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let (b, c_out) = (x.dim(0)?, wt.dim(0)? / 16);
    let (plane, taps) = (4 * h * w, 16 * h * w);
    let mut out = Vec::with_capacity(b * c_out * plane);
    let images = out.spare_capacity_mut()[..b * c_out * plane].chunks_mut(c_out * plane);
    for (bi, image) in images.enumerate() {
        let xb = x.get(bi)?;
        for (g, dst) in image.chunks_mut(GROUP * plane).enumerate() {
            let rows = wt.narrow(0, g * GROUP * 16, dst.len() / plane * 16)?;
            let cols = super::matmul(&rows, &xb)?;
            with_cpu_slices([&cols], "conv_transpose2d_s2", |[cols]: [&[T]; 1]| {
                fill_uninit(dst, plane, |at, out| {
                    let first = at / plane * taps;
                    phase_plane(&cols[first..first + taps], h, w, out)
                })
            })?;
        }
    }
    // SAFETY: the capacity is B * Cout * plane, and the loops handed every
    // element of it to `fill_uninit`, which writes them all.
    unsafe { out.set_len(b * c_out * plane) };
    Tensor::from_vec(out, (b, c_out, 2 * h, 2 * w), x.device())
}

/// Output row 2m + py collects taps ky with ky = 2 (m - iy) + py + 1: for
/// py = 0, ky 1 (iy = m) and 3 (iy = m - 1); for py = 1, ky 2 (iy = m) and 0
/// (iy = m + 1). The same holds along x. Each pair is (tap, input offset).
const TAPS: [[(usize, isize); 2]; 2] = [[(1, 0), (3, -1)], [(2, 0), (0, 1)]];

/// One (2h, 2w) output plane. The four taps of a pixel are added in the order
/// (ky0, kx0), (ky0, kx1), (ky1, kx0), (ky1, kx1), a tap outside the input
/// counting as +0, as the candle-ops version that this replaced added them
/// (so the bits are unchanged).
fn phase_plane<T: WithDType>(taps: &[T], h: usize, w: usize, out: &mut [T]) {
    // Row `i + d` of tap (ky, kx), or `None` outside the input.
    let row = |ky: usize, kx: usize, i: usize, d: isize| {
        let i = i.checked_add_signed(d).filter(|&i| i < h)?;
        Some(&taps[((ky * 4 + kx) * h + i) * w..][..w])
    };
    let at = |r: Option<&[T]>, n: usize, d: isize| {
        r.and_then(|r| r.get(n.checked_add_signed(d)?))
            .copied()
            .unwrap_or_else(T::zero)
    };
    for (oy, out_row) in out.chunks_exact_mut(2 * w).enumerate() {
        let (m, [(ky0, dy0), (ky1, dy1)]) = (oy / 2, TAPS[oy % 2]);
        for (px, &[(kx0, dx0), (kx1, dx1)]) in TAPS.iter().enumerate() {
            let (a, b) = (row(ky0, kx0, m, dy0), row(ky0, kx1, m, dy0));
            let (c, d) = (row(ky1, kx0, m, dy1), row(ky1, kx1, m, dy1));
            for n in 0..w {
                let sum = at(a, n, dx0) + at(b, n, dx1) + at(c, n, dx0) + at(d, n, dx1);
                out_row[2 * n + px] = sum;
            }
        }
    }
}

pub fn conv_transpose2d_s2_reference(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    x.conv_transpose2d(weight, 1, 0, 2, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    #[test]
    fn matches_candle_conv_transpose() -> Result<()> {
        for (dtype, tol) in [(DType::F32, 1e-5), (DType::F64, 1e-12)] {
            for (b, ci, co, h, w) in [
                (1, 1, 1, 1, 1),
                (1, 3, 2, 4, 5),
                (2, 16, 8, 7, 3),
                (1, 64, 32, 8, 16),
                (2, 8, 12, 5, 6),
            ] {
                let x = Tensor::randn(0f32, 1., (b, ci, h, w), &Device::Cpu)?.to_dtype(dtype)?;
                let k = Tensor::randn(0f32, 0.3, (ci, co, 4, 4), &Device::Cpu)?.to_dtype(dtype)?;
                let ours = conv_transpose2d_s2(&x, &k)?;
                let theirs = conv_transpose2d_s2_reference(&x, &k)?;
                assert_eq!(ours.dims(), &[b, co, 2 * h, 2 * w]);
                let err = max_abs_diff(&ours, &theirs)?;
                assert!(
                    err < tol,
                    "{dtype:?} {b}x{ci}->{co} {h}x{w}: max diff {err}"
                );
            }
        }
        Ok(())
    }
}
