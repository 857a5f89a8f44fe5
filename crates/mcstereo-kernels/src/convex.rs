//! RAFT-style convex upsampling of a disparity map.
//!
//! Each fine pixel is a softmax-weighted mix of the 3x3 coarse neighbourhood
//! (zero padded) of `factor * disp`, with 9 logits per fine pixel in `mask`.

use super::{cpu_slice, route, zeroed, Route, Takes};
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

fn check_shapes(disp: &Tensor, mask: &Tensor, factor: usize) -> Result<(usize, usize, usize)> {
    let (b, c, h, w) = disp.dims4()?;
    let (mb, mc, mh, mw) = mask.dims4()?;
    if c != 1 || factor == 0 || (mb, mc, mh, mw) != (b, 9 * factor * factor, h, w) {
        bail!(
            "convex_upsample: want disp (B,1,h,w) and mask (B,9*f*f,h,w) with f = {factor}, got {:?} and {:?}",
            disp.dims(),
            mask.dims()
        );
    }
    if b * h * w == 0 {
        bail!("convex_upsample: empty input {:?}", disp.dims());
    }
    Ok((b, h, w))
}

/// Upsamples `disp` (B,1,h,w) to (B,1,f*h,f*w) with the convex mask (B,9*f*f,h,w),
/// channel `n*f*f + a*f + b` weighting neighbour `n = (dy+1)*3 + (dx+1)` for the
/// fine pixel `(f*y + a, f*x + b)`.
pub fn convex_upsample(disp: &Tensor, mask: &Tensor, factor: usize) -> Result<Tensor> {
    check_shapes(disp, mask, factor)?;
    if route(&[disp, mask], Takes::F32) != Route::F32 {
        return convex_upsample_reference(disp, mask, factor);
    }
    disp.contiguous()?
        .apply_op2_no_bwd(&mask.contiguous()?, &ConvexUpsample { factor })
}

struct ConvexUpsample {
    factor: usize,
}

/// The 3x3 neighbourhood of `scale * disp` around (y, x), zero outside the image.
fn neighbourhood(disp: &[f32], h: usize, w: usize, y: usize, x: usize, scale: f32) -> [f32; 9] {
    let mut out = [0f32; 9];
    for (n, o) in out.iter_mut().enumerate() {
        let (yy, xx) = ((y + n / 3).checked_sub(1), (x + n % 3).checked_sub(1));
        if let (Some(yy), Some(xx)) = (yy, xx) {
            if yy < h && xx < w {
                *o = scale * disp[yy * w + xx];
            }
        }
    }
    out
}

/// Softmax of `logits` (max subtracted first) dotted with `vals`.
#[inline]
fn convex_combine(logits: &[f32; 9], vals: &[f32; 9]) -> f32 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let (mut sum, mut acc) = (0f32, 0f32);
    for (&l, &v) in logits.iter().zip(vals) {
        let e = (l - max).exp();
        sum += e;
        acc += e * v;
    }
    acc / sum
}

impl CustomOp2 for ConvexUpsample {
    fn name(&self) -> &'static str {
        "convex_upsample"
    }

    fn cpu_fwd(
        &self,
        sd: &CpuStorage,
        ld: &Layout,
        sm: &CpuStorage,
        lm: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (disp, mask) = (
            cpu_slice::<f32>(sd, ld, self.name())?,
            cpu_slice::<f32>(sm, lm, self.name())?,
        );
        let (b, _, h, w) = ld.shape().dims4()?;
        let f = self.factor;
        let plane = h * w;
        let mut out = zeroed::<f32>(b * f * h * f * w);
        // The f fine rows of one coarse row (b, y) are contiguous in the output.
        out.par_chunks_mut(f * f * w)
            .enumerate()
            .for_each(|(t, fine_rows)| {
                let (bi, y) = (t / h, t % h);
                let disp_b = &disp[bi * plane..(bi + 1) * plane];
                let mask_b = &mask[bi * 9 * f * f * plane..(bi + 1) * 9 * f * f * plane];
                let nbs: Vec<[f32; 9]> = (0..w)
                    .map(|x| neighbourhood(disp_b, h, w, y, x, f as f32))
                    .collect();
                for (a, fine_row) in fine_rows.chunks_exact_mut(f * w).enumerate() {
                    for sub in 0..f {
                        // Row y of the 9 logit planes for sub-pixel (a, sub), read along x.
                        let planes: [&[f32]; 9] = std::array::from_fn(|n| {
                            let ch = n * f * f + a * f + sub;
                            &mask_b[ch * plane + y * w..][..w]
                        });
                        for (x, nb) in nbs.iter().enumerate() {
                            let logits = std::array::from_fn(|n| planes[n][x]);
                            fine_row[x * f + sub] = convex_combine(&logits, nb);
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((b, 1, f * h, f * w))))
    }
}

/// Candle-ops version of [`convex_upsample`] (the RAFT unfold formula).
pub fn convex_upsample_reference(disp: &Tensor, mask: &Tensor, factor: usize) -> Result<Tensor> {
    let (b, h, w) = check_shapes(disp, mask, factor)?;
    let f = factor;
    let padded = (disp * f as f64)?
        .pad_with_zeros(2, 1, 1)?
        .pad_with_zeros(3, 1, 1)?;
    // The 9 shifted copies in unfold order n = (dy+1)*3 + (dx+1).
    let mut shifts = Vec::with_capacity(9);
    for n in 0..9 {
        shifts.push(padded.narrow(2, n / 3, h)?.narrow(3, n % 3, w)?);
    }
    // The single disp channel is dropped to stay within candle's 6-d shape tuples.
    let nbs = Tensor::stack(&shifts, 1)?.reshape((b, 9, 1, 1, h, w))?;
    let weights = candle_nn::ops::softmax(&mask.reshape((b, 9, f, f, h, w))?, 1)?;
    weights
        .broadcast_mul(&nbs)?
        .sum(1)? // (B,f,f,h,w)
        .permute((0, 3, 1, 4, 2))? // (B,h,f,w,f)
        .reshape((b, 1, f * h, f * w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    #[test]
    fn matches_reference_on_random_inputs() -> Result<()> {
        let dev = Device::Cpu;
        for &(b, h, w, f) in &[(1, 1, 1, 1), (2, 5, 7, 4), (2, 3, 9, 2), (1, 4, 3, 3)] {
            let disp = Tensor::randn(0f32, 1., (b, 1, h, w), &dev)?;
            let mask = Tensor::randn(0f32, 2., (b, 9 * f * f, h, w), &dev)?;
            let got = convex_upsample(&disp, &mask, f)?;
            let want = convex_upsample_reference(&disp, &mask, f)?;
            assert_eq!(got.dims(), &[b, 1, f * h, f * w]);
            let diff = max_abs_diff(&got, &want)?;
            assert!(diff < 1e-5, "shape {:?}: diff {diff}", (b, h, w, f));
        }
        Ok(())
    }

    #[test]
    fn handles_non_contiguous_mask() -> Result<()> {
        let dev = Device::Cpu;
        let disp = Tensor::randn(0f32, 1., (2, 1, 4, 6), &dev)?;
        let mask = Tensor::randn(0f32, 2., (2, 36, 4, 6), &dev)?;
        let mask_t = mask.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
        let got = convex_upsample(&disp, &mask_t, 2)?;
        let want = convex_upsample_reference(&disp, &mask, 2)?;
        assert!(max_abs_diff(&got, &want)? < 1e-5);
        Ok(())
    }

    #[test]
    fn uniform_mask_averages_the_padded_neighbourhood() -> Result<()> {
        let dev = Device::Cpu;
        // disp = 1 everywhere on 2x2, f = 2: each coarse pixel sees 4 of 9
        // in-image neighbours, so every fine pixel is 2 * 4 / 9.
        let disp = Tensor::ones((1, 1, 2, 2), DType::F32, &dev)?;
        let mask = Tensor::zeros((1, 36, 2, 2), DType::F32, &dev)?;
        for out in [
            convex_upsample(&disp, &mask, 2)?,
            convex_upsample_reference(&disp, &mask, 2)?,
        ] {
            for v in out.flatten_all()?.to_vec1::<f32>()? {
                assert!((v - 8.0 / 9.0).abs() < 1e-6);
            }
        }
        Ok(())
    }

    #[test]
    fn peaked_mask_picks_one_neighbour() -> Result<()> {
        let dev = Device::Cpu;
        // Coarse 1x2 disp [1, 2], f = 1. Logits favour n = 5 (dx = +1) heavily, so
        // pixel 0 copies its right neighbour (2) and pixel 1 the zero padding.
        let disp = Tensor::new(&[1f32, 2.], &dev)?.reshape((1, 1, 1, 2))?;
        let mut m = vec![0f32; 18];
        m[5 * 2] = 100.;
        m[5 * 2 + 1] = 100.;
        let mask = Tensor::from_vec(m, (1, 9, 1, 2), &dev)?;
        for out in [
            convex_upsample(&disp, &mask, 1)?,
            convex_upsample_reference(&disp, &mask, 1)?,
        ] {
            let v = out.flatten_all()?.to_vec1::<f32>()?;
            assert!((v[0] - 2.0).abs() < 1e-6 && v[1].abs() < 1e-6, "{v:?}");
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_shapes() -> Result<()> {
        let dev = Device::Cpu;
        let disp = Tensor::zeros((1, 1, 2, 2), DType::F32, &dev)?;
        let mask = Tensor::zeros((1, 36, 2, 2), DType::F32, &dev)?;
        assert!(convex_upsample(&disp, &mask, 4).is_err());
        assert!(convex_upsample(&disp, &mask, 0).is_err());
        assert!(convex_upsample(&mask, &mask, 2).is_err());
        assert!(convex_upsample(&disp, &mask, 2).is_ok());
        Ok(())
    }
}
