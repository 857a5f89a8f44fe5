//! The 1-D correlation volume, computed per pixel.
//!
//! As candle ops it is one product-and-sum over all channels per disparity, each
//! writing a full (C, H, W) temporary: 48 of them, in float64, is gigabytes of
//! memory traffic at 512 x 768. Here each pixel's 48 dot products read the
//! features once, channels-last, on all rayon threads.

use super::{route, with_cpu_slices, zeroed, Route, Takes};
use candle_core::{bail, Result, Tensor, WithDType};
use rayon::prelude::*;

/// `C[b, d, y, x] = mean_c left[b, c, y, x] * right[b, c, y, x - d]` for `x >= d`,
/// else 0; (B, depth, H, W) in the features' dtype.
pub fn correlation_volume(left: &Tensor, right: &Tensor, depth: usize) -> Result<Tensor> {
    if left.dims() != right.dims() {
        bail!(
            "correlation_volume: left {:?} and right {:?} differ",
            left.dims(),
            right.dims()
        );
    }
    match route(&[left, right], Takes::F32OrF64) {
        Route::F64 => volume_cpu::<f64>(left, right, depth),
        Route::F32 => volume_cpu::<f32>(left, right, depth),
        Route::Reference => correlation_volume_reference(left, right, depth),
    }
}

fn volume_cpu<T: WithDType>(left: &Tensor, right: &Tensor, depth: usize) -> Result<Tensor> {
    let (b, c, h, w) = left.dims4()?;
    let channels_last = |t: &Tensor| t.permute((0, 2, 3, 1))?.contiguous();
    let (l, r) = (channels_last(left)?, channels_last(right)?);
    // Output as (B, H, W, depth): one pixel's costs are written together.
    let mut out = zeroed::<T>(b * h * w * depth);
    with_cpu_slices([&l, &r], "correlation_volume", |[lf, rf]: [&[T]; 2]| {
        volume_rows(lf, rf, &mut out, c, w, depth)
    })?;
    Tensor::from_vec(out, (b, h, w, depth), left.device())?
        .permute((0, 3, 1, 2))?
        .contiguous()
}

/// Costs of every image row: `lf`, `rf` (B, H, W, C), `out` (B, H, W, depth).
fn volume_rows<T: WithDType>(lf: &[T], rf: &[T], out: &mut [T], c: usize, w: usize, depth: usize) {
    let scale = T::from_f64(1.0 / c as f64);
    out.par_chunks_mut(w * depth)
        .enumerate()
        .for_each(|(row, costs)| {
            let base = row * w * c;
            for x in 0..w {
                let fl = &lf[base + x * c..base + (x + 1) * c];
                for d in 0..depth.min(x + 1) {
                    let fr = &rf[base + (x - d) * c..base + (x - d + 1) * c];
                    let dot = fl
                        .iter()
                        .zip(fr)
                        .fold(T::zero(), |acc, (&a, &b)| acc + a * b);
                    costs[x * depth + d] = dot * scale;
                }
            }
        });
}

/// The same with candle ops: one shifted product and channel mean per disparity.
pub fn correlation_volume_reference(left: &Tensor, right: &Tensor, depth: usize) -> Result<Tensor> {
    let (b, c, h, w) = left.dims4()?;
    let scale = 1.0 / c as f64;
    let slices = (0..depth)
        .map(|d| {
            if d >= w {
                return Tensor::zeros((b, 1, h, w), left.dtype(), left.device());
            }
            let l = left.narrow(3, d, w - d)?;
            let r = right.narrow(3, 0, w - d)?;
            ((l * r)?.sum_keepdim(1)? * scale)?.pad_with_zeros(3, d, 0)
        })
        .collect::<Result<Vec<_>>>()?;
    Tensor::cat(&slices, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    #[test]
    fn matches_reference_in_both_precisions() -> Result<()> {
        for (dtype, tol) in [(DType::F32, 1e-5), (DType::F64, 1e-13)] {
            for (b, c, h, w, depth) in [
                (1, 1, 1, 1, 3),
                (1, 7, 3, 5, 8),
                (2, 16, 4, 9, 6),
                (1, 256, 4, 64, 48),
            ] {
                let l = Tensor::randn(0f32, 1., (b, c, h, w), &Device::Cpu)?.to_dtype(dtype)?;
                let r = Tensor::randn(0f32, 1., (b, c, h, w), &Device::Cpu)?.to_dtype(dtype)?;
                let ours = correlation_volume(&l, &r, depth)?;
                let theirs = correlation_volume_reference(&l, &r, depth)?;
                assert_eq!(ours.dims(), &[b, depth, h, w]);
                let err = max_abs_diff(&ours, &theirs)?;
                assert!(
                    err < tol,
                    "{dtype:?} {:?}: max diff {err}",
                    (b, c, h, w, depth)
                );
            }
        }
        Ok(())
    }

    #[test]
    fn costs_left_of_the_disparity_are_exactly_zero() -> Result<()> {
        let f = Tensor::ones((1, 4, 2, 3), DType::F32, &Device::Cpu)?;
        let v = correlation_volume(&f, &f, 5)?;
        // x = 1 sees d = 0, 1 only.
        let at_x1: Vec<f32> = v
            .narrow(3, 1, 1)?
            .narrow(2, 0, 1)?
            .flatten_all()?
            .to_vec1()?;
        assert_eq!(at_x1, vec![1.0, 1.0, 0.0, 0.0, 0.0]);
        Ok(())
    }
}
