//! The 1-D correlation volume, computed per image row.
//!
//! As candle ops it is one product-and-sum over all channels per disparity, each
//! writing a full (C, H, W) temporary: 48 of them, in float64, is gigabytes of
//! memory traffic at 512 x 768. Here each image row is one rayon task that reads
//! the features in place (NCHW) and accumulates all disparities of a pixel at
//! once, channel by channel: the disparities are the vector lanes, and each
//! cost is still summed over the channels in order, so every tier gives the
//! same bits.

use super::isa::{self, Tier};
use super::{rows_per_image_row, with_cpu_slices, zeroed};
use candle_core::{bail, Result, Tensor, WithDType};
use rayon::prelude::*;

/// `C[b, d, y, x] = mean_c left[b, c, y, x] * right[b, c, y, x - d]` for `x >= d`,
/// else 0; (B, depth, H, W) in the features' dtype. f32 and f64 CPU tensors
/// run on `tier`, others through
/// [`correlation_volume_reference`].
pub fn correlation_volume(
    left: &Tensor,
    right: &Tensor,
    depth: usize,
    tier: Tier,
) -> Result<Tensor> {
    if left.dims() != right.dims() {
        bail!(
            "correlation_volume: left {:?} and right {:?} differ",
            left.dims(),
            right.dims()
        );
    }
    by_float!(
        &[left, right],
        |T| volume_cpu::<T>(left, right, depth, tier),
        correlation_volume_reference(left, right, depth)
    )
}

fn volume_cpu<T: WithDType>(
    left: &Tensor,
    right: &Tensor,
    depth: usize,
    tier: Tier,
) -> Result<Tensor> {
    let (b, c, h, w) = left.dims4()?;
    let (l, r) = (left.contiguous()?, right.contiguous()?);
    let mut out = zeroed::<T>(b * depth * h * w);
    if w > 0 && depth > 0 {
        let costs_of_row = row_fn::<T>(tier);
        let tasks = rows_per_image_row(&mut out, b, depth, h, w);
        with_cpu_slices([&l, &r], "correlation_volume", |[lf, rf]: [&[T]; 2]| {
            tasks.into_par_iter().enumerate().for_each(|(t, mut rows)| {
                let (bi, y) = (t / h, t % h);
                let (l, r) = (row_of(lf, bi, y, c, h, w), row_of(rf, bi, y, c, h, w));
                // SAFETY: picked for `tier`, which this CPU runs.
                unsafe { costs_of_row(&l, &r, &mut rows) };
            });
        })?;
    }
    Tensor::from_vec(out, (b, depth, h, w), left.device())
}

/// Row `y` of image `b` in each of the `c` channels of an NCHW buffer.
fn row_of<T>(f: &[T], b: usize, y: usize, c: usize, h: usize, w: usize) -> Vec<&[T]> {
    (0..c)
        .map(|ch| &f[((b * c + ch) * h + y) * w..][..w])
        .collect()
}

isa::tiered! {
    /// [`row_costs`] for `tier`: `costs(left, right, out)` for one image row,
    /// `left` and `right` its row in each channel, `out` its row in each disparity.
    fn row_fn<T: WithDType>(l: &[&[T]], r: &[&[T]], out: &mut [&mut [T]]) => row_costs, Correlation
}

/// Pixels of a row whose costs are accumulated together: their right-image
/// windows overlap, so each channel's few cache lines serve all of them.
const PIXELS_PER_BLOCK: usize = 8;

/// The costs of one image row for every disparity below `out.len()`; those
/// with `d > x` are left as they are (zero).
#[inline(always)]
fn row_costs<T: WithDType>(l: &[&[T]], r: &[&[T]], out: &mut [&mut [T]]) {
    let scale = T::from_f64(1.0 / l.len() as f64);
    let (w, depth) = (out.first().map_or(0, |row| row.len()), out.len());
    let mut acc = vec![T::zero(); PIXELS_PER_BLOCK * depth];
    for x0 in (0..w).step_by(PIXELS_PER_BLOCK) {
        let xs = x0..(x0 + PIXELS_PER_BLOCK).min(w);
        acc.fill(T::zero());
        for (lc, rc) in l.iter().zip(r) {
            for (x, acc) in xs.clone().zip(acc.chunks_exact_mut(depth)) {
                // Disparities 0..n, stored from the largest: lane k holds
                // d = n - 1 - k and reads the right image at x - d, so both
                // run forward (a plain axpy, which vectorises).
                let n = depth.min(x + 1);
                let f = lc[x];
                for (a, &v) in acc[..n].iter_mut().zip(&rc[x + 1 - n..=x]) {
                    *a += f * v;
                }
            }
        }
        for (x, acc) in xs.zip(acc.chunks_exact(depth)) {
            let n = depth.min(x + 1);
            for (row, &a) in out.iter_mut().zip(acc[..n].iter().rev()) {
                row[x] = a * scale;
            }
        }
    }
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
    use crate::test_util::max_abs_diff;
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
                let ours = correlation_volume(&l, &r, depth, Tier::available()[0])?;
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

    /// The tiers differ only in vector width: each cost is still summed over
    /// the channels in order, so all give the portable tier's bits.
    #[test]
    fn every_tier_gives_the_same_bits() -> Result<()> {
        for (b, c, h, w, depth) in [(1, 5, 3, 37, 48), (2, 256, 2, 70, 48), (1, 3, 1, 4, 9)] {
            let l = Tensor::randn(0f32, 1., (b, c, h, w), &Device::Cpu)?;
            let r = Tensor::randn(0f32, 1., (b, c, h, w), &Device::Cpu)?;
            let (l64, r64) = (l.to_dtype(DType::F64)?, r.to_dtype(DType::F64)?);
            let run = |tier| -> Result<(Vec<f32>, Vec<f64>)> {
                Ok((
                    correlation_volume(&l, &r, depth, tier)?
                        .flatten_all()?
                        .to_vec1()?,
                    correlation_volume(&l64, &r64, depth, tier)?
                        .flatten_all()?
                        .to_vec1()?,
                ))
            };
            let want = run(Tier::PORTABLE)?;
            for tier in Tier::available() {
                println!("correlation every_tier_gives_the_same_bits: tier {tier}");
                assert!(
                    run(tier)? == want,
                    "{tier}: shape {:?}",
                    (b, c, h, w, depth)
                );
            }
        }
        Ok(())
    }

    #[test]
    fn costs_left_of_the_disparity_are_exactly_zero() -> Result<()> {
        let f = Tensor::ones((1, 4, 2, 3), DType::F32, &Device::Cpu)?;
        let v = correlation_volume(&f, &f, 5, Tier::available()[0])?;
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
