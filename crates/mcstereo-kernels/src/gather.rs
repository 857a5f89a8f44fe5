//! Multi-peak window lookup into a two-level 1-D cost pyramid.
//!
//! For every pixel and every disparity hypothesis the model samples a window of
//! `2r+1` positions from each pyramid level. The original does this with
//! `F.grid_sample(align_corners=True)` on a `1 x len` image; we reproduce its
//! float round trip (normalise to [-1, 1] and back) and its final fused
//! multiply-add, so results match torch (CPU with AVX2, and CUDA) bit for bit
//! up to rare double-rounding ties.

use super::{cpu_slice, route, rows_per_image_row, zeroed, Route, Takes};
use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor, D};
use rayon::prelude::*;

/// Checks the three shapes and returns `(b, k, h, w)`.
fn check_shapes(
    level0: &Tensor,
    level1: &Tensor,
    disp: &Tensor,
) -> Result<(usize, usize, usize, usize)> {
    let (b, k, h, w) = disp.dims4()?;
    let (b0, h0, w0, d0) = level0.dims4()?;
    let (b1, h1, w1, d1) = level1.dims4()?;
    if (b0, h0, w0) != (b, h, w) || (b1, h1, w1) != (b, h, w) {
        bail!(
            "window_gather: levels {:?} / {:?} do not match hypotheses {:?} (want (B,H,W,D) and (B,K,H,W))",
            level0.dims(),
            level1.dims(),
            disp.dims()
        );
    }
    // len - 1 is a divisor in the grid normalisation.
    if d0 < 2 || d1 < 2 {
        bail!("window_gather: cost length must be at least 2, got {d0} and {d1}");
    }
    if b * k * h * w == 0 {
        bail!("window_gather: empty input {:?}", disp.dims());
    }
    Ok((b, k, h, w))
}

/// Samples a window of both cost levels around each disparity hypothesis.
///
/// `level0`: (B,H,W,D0), `level1`: (B,H,W,D1), `disp_topk`: (B,K,H,W) in level-0
/// units. Returns (B, K*2*(2r+1), H, W), ordered per peak as
/// `[level-0 window, level-1 window]`, each window from offset `-r` to `+r`.
pub fn window_gather(
    level0: &Tensor,
    level1: &Tensor,
    disp_topk: &Tensor,
    radius: usize,
) -> Result<Tensor> {
    check_shapes(level0, level1, disp_topk)?;
    if route(&[level0, level1, disp_topk], Takes::F32) != Route::F32 {
        return window_gather_reference(level0, level1, disp_topk, radius);
    }
    let (l0, l1, d) = (
        level0.contiguous()?,
        level1.contiguous()?,
        disp_topk.contiguous()?,
    );
    l0.apply_op3_no_bwd(&l1, &d, &WindowGather { radius })
}

/// Linear interpolation of `v` at `x` with zero padding, following torch's
/// align_corners=True grid round trip: g = 2x/(len-1) - 1, ix = ((g+1)/2)(len-1).
#[inline]
fn sample_1d(v: &[f32], x: f32) -> f32 {
    let len_m1 = (v.len() - 1) as f32;
    let g = 2.0 * x / len_m1 - 1.0;
    let ix = ((g + 1.0) / 2.0) * len_m1;
    let x0 = ix.floor();
    let x1 = x0 + 1.0;
    // Out-of-range (and NaN) positions read 0.
    let tap = |xi: f32| {
        if xi >= 0.0 && xi <= len_m1 {
            v[xi as usize]
        } else {
            0.0
        }
    };
    // torch's vectorised CPU kernel and its CUDA kernel (nvcc contracts
    // `out += v * w`) both end with one fused multiply-add. We emulate it in f64
    // (exact product, rounded sum) rather than call `mul_add`, which is a slow
    // libm call without the fma target feature; the double rounding differs
    // from a true fma only in vanishingly rare ties.
    let near = tap(x0) * (x1 - ix);
    (tap(x1) as f64 * (ix - x0) as f64 + near as f64) as f32
}

struct WindowGather {
    radius: usize,
}

impl CustomOp3 for WindowGather {
    fn name(&self) -> &'static str {
        "window_gather"
    }

    fn cpu_fwd(
        &self,
        s0: &CpuStorage,
        l0: &Layout,
        s1: &CpuStorage,
        l1: &Layout,
        sd: &CpuStorage,
        ld: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (lv0, lv1, disp) = (
            cpu_slice::<f32>(s0, l0, name)?,
            cpu_slice::<f32>(s1, l1, name)?,
            cpu_slice::<f32>(sd, ld, name)?,
        );
        let (b, k, h, w) = ld.shape().dims4()?;
        let (d0, d1) = (l0.dims()[3], l1.dims()[3]);
        let r = self.radius;
        let win = 2 * r + 1;
        let c_out = k * 2 * win;
        let mut out = zeroed::<f32>(b * c_out * h * w);
        // Each task owns one image row (b, y) across all output channels, so every
        // pixel is visited once and samples both levels for all K peaks in one go.
        let tasks = rows_per_image_row(&mut out, b, c_out, h, w);
        tasks.into_par_iter().enumerate().for_each(|(t, mut rows)| {
            let (bi, y) = (t / h, t % h);
            for x in 0..w {
                let pix = (bi * h + y) * w + x;
                let v0 = &lv0[pix * d0..(pix + 1) * d0];
                let v1 = &lv1[pix * d1..(pix + 1) * d1];
                for kk in 0..k {
                    let d = disp[((bi * k + kk) * h + y) * w + x];
                    let peak_rows = &mut rows[kk * 2 * win..(kk + 1) * 2 * win];
                    for j in 0..win {
                        let off = j as f32 - r as f32;
                        // d / 2 is exact, matching disp / 2**i in the original.
                        peak_rows[j][x] = sample_1d(v0, d + off);
                        peak_rows[win + j][x] = sample_1d(v1, d * 0.5 + off);
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c_out, h, w))))
    }
}

/// Candle-ops version of [`window_gather`], used off the CPU and as the test oracle.
pub fn window_gather_reference(
    level0: &Tensor,
    level1: &Tensor,
    disp_topk: &Tensor,
    radius: usize,
) -> Result<Tensor> {
    let (b, k, h, w) = check_shapes(level0, level1, disp_topk)?;
    let win = 2 * radius + 1;
    let offsets: Vec<f32> = (0..win).map(|j| j as f32 - radius as f32).collect();
    let offsets = Tensor::from_vec(offsets, (1, 1, 1, 1, win), disp_topk.device())?
        .to_dtype(disp_topk.dtype())?;
    // (B,H,W,K) so the window positions line up with the cost's last dim.
    let disp = disp_topk.permute((0, 2, 3, 1))?;
    let mut per_level = Vec::with_capacity(2);
    for (l, level) in [level0, level1].into_iter().enumerate() {
        let centre = (&disp * 0.5f64.powi(l as i32))?.unsqueeze(4)?;
        let x = centre
            .broadcast_add(&offsets)?
            .reshape((b, h, w, k * win))?;
        per_level.push(sample_1d_reference(level, &x)?.reshape((b, h, w, k, 1, win))?);
    }
    Tensor::cat(&per_level, 4)?
        .reshape((b, h, w, k * 2 * win))?
        .permute((0, 3, 1, 2))?
        .contiguous()
}

/// Samples `v` (.., len) at positions `x` (.., n) along the last dim, as [`sample_1d`].
fn sample_1d_reference(v: &Tensor, x: &Tensor) -> Result<Tensor> {
    let len_m1 = (v.dim(D::Minus1)? - 1) as f64;
    // True division / multiplication by len-1: `t / f64` would multiply by the
    // rounded reciprocal and break the bit-exact round trip.
    let len_m1_t = Tensor::new(len_m1 as f32, x.device())?.to_dtype(x.dtype())?;
    let g = ((x * 2.0)?.broadcast_div(&len_m1_t)? - 1.0)?;
    let ix = ((g + 1.0)? * 0.5)?.broadcast_mul(&len_m1_t)?;
    let x0 = ix.floor()?;
    let x1 = (&x0 + 1.0)?;
    let w0 = (&x1 - &ix)?;
    let w1 = (&ix - &x0)?;
    let v = v.contiguous()?;
    // v[xi] where xi is inside the row, else 0.
    let tap = |xi: &Tensor| -> Result<Tensor> {
        let valid = xi.ge(0.0)?.mul(&xi.le(len_m1)?)?;
        let idx = xi.clamp(0.0, len_m1)?.to_dtype(DType::U32)?;
        let vals = v.gather(&idx, D::Minus1)?;
        valid.where_cond(&vals, &vals.zeros_like()?)
    };
    // fma(v1, w1, v0 * w0) emulated in f64 exactly as in `sample_1d`.
    let near = (tap(&x0)? * w0)?.to_dtype(DType::F64)?;
    let far = (tap(&x1)?.to_dtype(DType::F64)? * w1.to_dtype(DType::F64)?)?;
    (far + near)?.to_dtype(x.dtype())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::Device;

    fn random_case(
        b: usize,
        k: usize,
        h: usize,
        w: usize,
        d0: usize,
        d1: usize,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let dev = Device::Cpu;
        let l0 = Tensor::randn(0f32, 1., (b, h, w, d0), &dev)?;
        let l1 = Tensor::randn(0f32, 1., (b, h, w, d1), &dev)?;
        // Hypotheses reach past both ends so the zero padding is exercised.
        let disp = Tensor::rand(-6f32, d0 as f32 + 6., (b, k, h, w), &dev)?;
        Ok((l0, l1, disp))
    }

    #[test]
    fn matches_reference_on_random_inputs() -> Result<()> {
        for &(b, k, h, w, d0, d1, r) in &[
            (1, 1, 1, 1, 48, 24, 4),
            (2, 4, 5, 7, 48, 24, 4),
            (2, 3, 3, 9, 13, 7, 2),
            (1, 2, 4, 3, 2, 2, 0),
        ] {
            let (l0, l1, disp) = random_case(b, k, h, w, d0, d1)?;
            let got = window_gather(&l0, &l1, &disp, r)?;
            let want = window_gather_reference(&l0, &l1, &disp, r)?;
            assert_eq!(got.dims(), &[b, k * 2 * (2 * r + 1), h, w]);
            // Both follow the same op sequence, so they agree exactly.
            let diff = max_abs_diff(&got, &want)?;
            assert!(
                diff == 0.0,
                "shape {:?} r {r}: diff {diff}",
                (b, k, h, w, d0, d1)
            );
        }
        Ok(())
    }

    #[test]
    fn handles_non_contiguous_inputs() -> Result<()> {
        let (l0, l1, disp) = random_case(2, 2, 4, 6, 10, 5)?;
        // Same values, transposed storage.
        let l0_t = l0.transpose(1, 2)?.contiguous()?.transpose(1, 2)?;
        let disp_t = disp.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
        assert!(!l0_t.is_contiguous() && !disp_t.is_contiguous());
        let got = window_gather(&l0_t, &l1, &disp_t, 1)?;
        let want = window_gather_reference(&l0, &l1, &disp, 1)?;
        assert!(max_abs_diff(&got, &want)? < 1e-6);
        Ok(())
    }

    #[test]
    fn hand_checked_values() -> Result<()> {
        let dev = Device::Cpu;
        // Cost = index, so interior samples return the position itself.
        let l0 = Tensor::arange(0f32, 6., &dev)?.reshape((1, 1, 1, 6))?;
        let l1 = Tensor::arange(0f32, 3., &dev)?.reshape((1, 1, 1, 3))?;
        let disp = Tensor::new(&[2.5f32, 0.0], &dev)?.reshape((1, 2, 1, 1))?;
        for out in [
            window_gather(&l0, &l1, &disp, 1)?,
            window_gather_reference(&l0, &l1, &disp, 1)?,
        ] {
            let v: Vec<f32> = out.flatten_all()?.to_vec1()?;
            // Peak 2.5: level 0 at 1.5, 2.5, 3.5; level 1 at 0.25, 1.25, 2.25 where
            // 2.25 only keeps the in-range tap 2 * 0.75.
            // Peak 0: level 0 at -1 (zero), 0, 1; level 1 at -1, 0, 1.
            let want = [1.5, 2.5, 3.5, 0.25, 1.25, 1.5, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
            for (a, b) in v.iter().zip(want) {
                assert!((a - b).abs() < 1e-6, "{v:?}");
            }
        }
        Ok(())
    }

    #[test]
    fn partial_windows_at_both_edges() -> Result<()> {
        let dev = Device::Cpu;
        let l0 = Tensor::new(&[10f32, 20., 30.], &dev)?.reshape((1, 1, 1, 3))?;
        let l1 = Tensor::new(&[1f32, 2.], &dev)?.reshape((1, 1, 1, 2))?;
        let disp = Tensor::new(&[-0.25f32, 2.5], &dev)?.reshape((1, 2, 1, 1))?;
        let v: Vec<f32> = window_gather(&l0, &l1, &disp, 0)?
            .flatten_all()?
            .to_vec1()?;
        // Level 0 at -0.25 keeps 0.75 of v[0]; level 1 at -0.125 keeps 0.875 of v[0].
        // Level 0 at 2.5 keeps 0.5 of v[2]; level 1 at 1.25 keeps 0.75 of v[1].
        let want = [7.5, 0.875, 15.0, 1.5];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_shapes() -> Result<()> {
        let dev = Device::Cpu;
        let l0 = Tensor::zeros((1, 2, 3, 8), DType::F32, &dev)?;
        let l1 = Tensor::zeros((1, 2, 3, 4), DType::F32, &dev)?;
        let bad = Tensor::zeros((1, 2, 3, 3), DType::F32, &dev)?;
        assert!(window_gather(&l0, &l1, &bad, 1).is_err());
        let short = Tensor::zeros((1, 2, 3, 1), DType::F32, &dev)?;
        let disp = Tensor::zeros((1, 2, 2, 3), DType::F32, &dev)?;
        assert!(window_gather(&l0, &short, &disp, 1).is_err());
        assert!(window_gather(&l0, &l1, &disp, 1).is_ok());
        Ok(())
    }
}
