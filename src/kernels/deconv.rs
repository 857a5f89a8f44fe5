//! The 4x4, stride-2, padding-1 transposed convolution of `fnet.deconv8_4`, as
//! one GEMM and a 2x2 phase interleave. candle's CPU conv_transpose2d loops
//! over pixels and taps directly, ~10x slower in float64 (which fnet runs in).

use candle_core::{Result, Tensor};

/// `F.conv_transpose2d(x, weight, stride=2, padding=1)` for weight (Cin, Cout, 4, 4).
/// Other kernel sizes go to candle's own implementation.
pub fn conv_transpose2d_s2(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let (b, c_in, h, w) = x.dims4()?;
    let (wc, c_out, kh, kw) = weight.dims4()?;
    if (kh, kw) != (4, 4) || wc != c_in {
        return conv_transpose2d_s2_reference(x, weight);
    }
    // cols[b, (co, ky, kx), iy * w + ix] = sum_ci W[ci, co, ky, kx] x[b, ci, iy, ix]
    let wt = weight.reshape((c_in, c_out * 16))?.t()?.contiguous()?;
    let cols = wt
        .broadcast_left(b)?
        .matmul(&x.reshape((b, c_in, h * w))?)?;
    let cols = cols.reshape((b, c_out, 4, 4, h, w))?;
    let tap = |ky: usize, kx: usize| {
        cols.narrow(2, ky, 1)?
            .narrow(3, kx, 1)?
            .reshape((b, c_out, h, w))
    };
    // Output row 2m + py collects taps ky with ky = 2 (m - iy) + py + 1: for
    // py = 0, ky 1 (iy = m) and 3 (iy = m - 1); for py = 1, ky 2 (iy = m) and 0 (iy = m + 1).
    let taps_for = |phase: usize| {
        [
            (phase + 1, 0i32),
            ((phase + 3) % 4, if phase == 0 { 1 } else { -1 }),
        ]
    };
    let mut phases = Vec::with_capacity(4);
    for py in 0..2 {
        for px in 0..2 {
            let mut sum: Option<Tensor> = None;
            for (ky, dy) in taps_for(py) {
                for (kx, dx) in taps_for(px) {
                    let t = shift(&shift(&tap(ky, kx)?, 2, dy)?, 3, dx)?;
                    sum = Some(match sum {
                        Some(s) => (s + t)?,
                        None => t,
                    });
                }
            }
            phases.push(sum.expect("four taps per phase"));
        }
    }
    // (b, c, h, w) x (py, px) -> (b, c, h, py, w, px) -> (b, c, 2h, 2w)
    let stacked = Tensor::stack(&phases, 4)?.reshape((b, c_out, h, w, 2, 2))?;
    stacked
        .permute((0, 1, 2, 4, 3, 5))?
        .reshape((b, c_out, 2 * h, 2 * w))
}

/// `y[i] = x[i - d]` along `dim`, zero where `i - d` falls outside.
fn shift(x: &Tensor, dim: usize, d: i32) -> Result<Tensor> {
    let n = x.dim(dim)?;
    match d {
        0 => Ok(x.clone()),
        1 => x.narrow(dim, 0, n - 1)?.pad_with_zeros(dim, 1, 0),
        _ => x.narrow(dim, 1, n - 1)?.pad_with_zeros(dim, 0, 1),
    }
}

pub fn conv_transpose2d_s2_reference(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    x.conv_transpose2d(weight, 1, 0, 2, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    #[test]
    fn matches_candle_conv_transpose() -> Result<()> {
        for (dtype, tol) in [(DType::F32, 1e-5), (DType::F64, 1e-12)] {
            for (b, ci, co, h, w) in [
                (1, 1, 1, 1, 1),
                (1, 3, 2, 4, 5),
                (2, 16, 8, 7, 3),
                (1, 64, 32, 8, 16),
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
