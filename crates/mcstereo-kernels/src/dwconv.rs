//! Depthwise 2-D convolution (groups = C, stride 1, "same" zero padding).
//!
//! candle's grouped conv2d splits into C tiny convolutions and is slow; this
//! kernel works one (b, c) plane per task and keeps a block of output pixels in
//! registers while it runs through all k*k taps. It takes f32 and f64 tensors
//! (all three inputs of one dtype); both run the same generic code, compiled
//! once per SIMD tier (`plane_fn`) and run on the tier the caller passes:
//! only the vector width changes, not the operations, so every tier gives the
//! same bits.

use super::isa::{self, Tier};
use super::{cpu_slice, route, zeroed, Route, Takes};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Output pixels per register block in the interior fast path.
const LANES: usize = 16;

/// Checks shapes and returns `(c, k)`.
fn check_shapes(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<(usize, usize)> {
    let (b, c, h, w) = x.dims4()?;
    let (wc, one, kh, kw) = weight.dims4()?;
    if wc != c || one != 1 || kh != kw || kh % 2 == 0 || bias.dims() != [c] {
        bail!(
            "depthwise_conv2d: want x (B,C,H,W), weight (C,1,k,k) with k odd, bias (C); got {:?}, {:?}, {:?}",
            x.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    if b * c * h * w == 0 {
        bail!("depthwise_conv2d: empty input {:?}", x.dims());
    }
    Ok((c, kh))
}

/// Depthwise convolution of `x` (B,C,H,W) with `weight` (C,1,k,k), k odd, plus
/// `bias` (C); stride 1, padding k/2, output (B,C,H,W). f32 or f64 CPU tensors
/// take the custom kernel on `tier`, anything
/// else the candle-ops reference.
pub fn depthwise_conv2d(x: &Tensor, weight: &Tensor, bias: &Tensor, tier: Tier) -> Result<Tensor> {
    check_shapes(x, weight, bias)?;
    if route(&[x, weight, bias], Takes::F32OrF64) == Route::Reference {
        return depthwise_conv2d_reference(x, weight, bias);
    }
    let op = DepthwiseConv { tier };
    x.contiguous()?
        .apply_op3_no_bwd(&weight.contiguous()?, &bias.contiguous()?, &op)
}

/// The custom op; `tier` is a tier the CPU runs.
struct DepthwiseConv {
    tier: Tier,
}

/// One input row that a given output row touches, with its k taps.
type TapRow<'a, T> = (&'a [T], &'a [T]);

/// Output pixel `x` with bounds checks, for the borders (zero padding) and the
/// interior tail. Same summation order as [`conv_block`].
#[inline(always)]
fn conv_pixel<T: WithDType>(rows: &[TapRow<T>], x: usize, pad: usize, bias: T) -> T {
    let mut acc = bias;
    for &(row, taps) in rows {
        for (kx, &wt) in taps.iter().enumerate() {
            if let Some(ix) = (x + kx).checked_sub(pad) {
                if ix < row.len() {
                    acc += wt * row[ix];
                }
            }
        }
    }
    acc
}

/// `LANES` interior output pixels starting at `x0` (needs `pad <= x0` and
/// `x0 + LANES + pad <= width`): no bounds checks in the inner loop.
/// Plain element-wise multiply-adds on a fixed-size array, so it vectorises for
/// f32 and f64 alike once monomorphised.
#[inline(always)]
fn conv_block<T: WithDType>(
    rows: &[TapRow<T>],
    x0: usize,
    pad: usize,
    bias: T,
    out: &mut [T; LANES],
) {
    let mut acc = [bias; LANES];
    for &(row, taps) in rows {
        for (kx, &wt) in taps.iter().enumerate() {
            let start = x0 + kx - pad;
            let src: &[T; LANES] = row[start..start + LANES]
                .try_into()
                .expect("LANES-long slice");
            for (a, &s) in acc.iter_mut().zip(src) {
                *a += wt * s;
            }
        }
    }
    *out = acc;
}

isa::tiered! {
    /// [`conv_plane`] for `tier`: `conv(src, dst, w, taps, k, bias)`.
    fn plane_fn<T: WithDType>(src: &[T], dst: &mut [T], w: usize, taps: &[T], k: usize, bias: T) => conv_plane, DepthwiseConv
}

/// Convolves one (H, W) plane with a k x k kernel.
#[inline(always)]
fn conv_plane<T: WithDType>(src: &[T], dst: &mut [T], w: usize, taps: &[T], k: usize, bias: T) {
    let h = src.len() / w;
    let pad = k / 2;
    // Interior columns, whose whole k-wide window lies inside the row.
    let left = pad.min(w);
    let right = w.saturating_sub(pad).max(left);
    let mut rows: Vec<TapRow<T>> = Vec::with_capacity(k);
    for (y, out_row) in dst.chunks_exact_mut(w).enumerate() {
        // Kernel rows that fall on image rows; the others only see zero padding.
        rows.clear();
        for ky in pad.saturating_sub(y)..k.min(h + pad - y) {
            let iy = y + ky - pad;
            rows.push((&src[iy * w..(iy + 1) * w], &taps[ky * k..(ky + 1) * k]));
        }
        let mut x = left;
        while x + LANES <= right {
            let block: &mut [T; LANES] = (&mut out_row[x..x + LANES])
                .try_into()
                .expect("LANES-long slice");
            conv_block(&rows, x, pad, bias, block);
            x += LANES;
        }
        for xi in (0..left).chain(x..w) {
            out_row[xi] = conv_pixel(&rows, xi, pad, bias);
        }
    }
}

/// The whole convolution for element type `T`; all three storages must hold `T`.
fn conv_storage<T: WithDType>(
    (sx, lx): (&CpuStorage, &Layout),
    (sw, lw): (&CpuStorage, &Layout),
    (sb, lb): (&CpuStorage, &Layout),
    tier: Tier,
    name: &str,
) -> Result<CpuStorage> {
    let plane = plane_fn::<T>(tier);
    let (x, weight, bias) = (
        cpu_slice::<T>(sx, lx, name)?,
        cpu_slice::<T>(sw, lw, name)?,
        cpu_slice::<T>(sb, lb, name)?,
    );
    let (_, c, h, w) = lx.shape().dims4()?;
    let k = lw.dims()[2];
    let mut out = zeroed::<T>(x.len());
    out.par_chunks_mut(h * w)
        .zip(x.par_chunks(h * w))
        .enumerate()
        .for_each(|(t, (dst, src))| {
            let ch = t % c;
            let taps = &weight[ch * k * k..(ch + 1) * k * k];
            // SAFETY: picked for `tier`, which this CPU runs.
            unsafe { plane(src, dst, w, taps, k, bias[ch]) };
        });
    Ok(T::to_cpu_storage_owned(out))
}

impl CustomOp3 for DepthwiseConv {
    fn name(&self) -> &'static str {
        "depthwise_conv2d"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (x, w, b) = ((sx, lx), (sw, lw), (sb, lb));
        let out = match sx {
            CpuStorage::F32(_) => conv_storage::<f32>(x, w, b, self.tier, name)?,
            CpuStorage::F64(_) => conv_storage::<f64>(x, w, b, self.tier, name)?,
            _ => bail!("{name}: expected f32 or f64 storage, got {:?}", sx.dtype()),
        };
        Ok((out, lx.shape().clone()))
    }
}

/// Candle-ops version of [`depthwise_conv2d`]: grouped conv2d plus bias.
pub fn depthwise_conv2d_reference(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (c, k) = check_shapes(x, weight, bias)?;
    x.conv2d(weight, k / 2, 1, 1, c)?
        .broadcast_add(&bias.reshape((1, c, 1, 1))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    fn random(
        b: usize,
        c: usize,
        h: usize,
        w: usize,
        k: usize,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let dev = Device::Cpu;
        Ok((
            Tensor::randn(0f32, 1., (b, c, h, w), &dev)?,
            Tensor::randn(0f32, 0.3, (c, 1, k, k), &dev)?,
            Tensor::randn(0f32, 1., c, &dev)?,
        ))
    }

    fn random_f64(
        b: usize,
        c: usize,
        h: usize,
        w: usize,
        k: usize,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let (x, wt, bias) = random(b, c, h, w, k)?;
        let up = |t: Tensor| t.to_dtype(DType::F64);
        Ok((up(x)?, up(wt)?, up(bias)?))
    }

    /// Widths below, at and well above the block size, and planes smaller than the kernel.
    const SHAPES: [(usize, usize, usize, usize, usize); 7] = [
        (1, 1, 1, 1, 7),
        (2, 3, 5, 7, 7),
        (2, 4, 9, 22, 7),
        (1, 5, 13, 53, 7),
        (2, 2, 6, 40, 3),
        (1, 3, 4, 17, 1),
        (1, 2, 3, 30, 5),
    ];

    /// Every tier computes the same operations, so all must give the reference
    /// kernel's (portable) bits, in both precisions.
    #[test]
    fn every_tier_gives_the_same_bits() -> Result<()> {
        for &(b, c, h, w, k) in &SHAPES {
            let (x, wt, bias) = random(b, c, h, w, k)?;
            let (x64, wt64, bias64) = random_f64(b, c, h, w, k)?;
            let run = |tier| -> Result<(Vec<f32>, Vec<f64>)> {
                Ok((
                    depthwise_conv2d(&x, &wt, &bias, tier)?
                        .flatten_all()?
                        .to_vec1()?,
                    depthwise_conv2d(&x64, &wt64, &bias64, tier)?
                        .flatten_all()?
                        .to_vec1()?,
                ))
            };
            let want = run(Tier::PORTABLE)?;
            for tier in Tier::available() {
                println!("dwconv every_tier_gives_the_same_bits: tier {tier}");
                assert!(run(tier)? == want, "{tier}: shape {:?}", (b, c, h, w, k));
            }
        }
        Ok(())
    }

    #[test]
    fn matches_reference_on_random_inputs() -> Result<()> {
        for &(b, c, h, w, k) in &SHAPES {
            let (x, wt, bias) = random(b, c, h, w, k)?;
            let got = depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?;
            let want = depthwise_conv2d_reference(&x, &wt, &bias)?;
            assert_eq!(got.dims(), x.dims());
            let diff = max_abs_diff(&got, &want)?;
            assert!(diff < 1e-5, "shape {:?}: diff {diff}", (b, c, h, w, k));
        }
        Ok(())
    }

    #[test]
    fn matches_reference_on_random_inputs_f64() -> Result<()> {
        for &(b, c, h, w, k) in &SHAPES {
            let (x, wt, bias) = random_f64(b, c, h, w, k)?;
            assert_ne!(route(&[&x, &wt, &bias], Takes::F32OrF64), Route::Reference);
            let got = depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?;
            let want = depthwise_conv2d_reference(&x, &wt, &bias)?;
            assert_eq!(got.dims(), x.dims());
            assert_eq!(got.dtype(), DType::F64);
            let diff = max_abs_diff(&got, &want)?;
            assert!(diff < 1e-12, "shape {:?}: diff {diff}", (b, c, h, w, k));
        }
        Ok(())
    }

    #[test]
    fn f64_kernel_is_more_accurate_than_f32() -> Result<()> {
        // The same f32-representable inputs through both kernels: the f64 one must
        // agree with the f64 reference far more tightly, so it really runs in f64.
        let (x, wt, bias) = random(2, 4, 9, 40, 7)?;
        let up = |t: &Tensor| t.to_dtype(DType::F64);
        let want = depthwise_conv2d_reference(&up(&x)?, &up(&wt)?, &up(&bias)?)?;
        let got64 = depthwise_conv2d(&up(&x)?, &up(&wt)?, &up(&bias)?, Tier::available()[0])?;
        let got32 = up(&depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?)?;
        assert!(max_abs_diff(&got64, &want)? < 1e-12);
        assert!(max_abs_diff(&got32, &want)? > 1e-9);
        Ok(())
    }

    #[test]
    fn handles_non_contiguous_input() -> Result<()> {
        let (x, wt, bias) = random(2, 3, 20, 11, 7)?;
        let (x64, wt64, bias64) = random_f64(2, 3, 20, 11, 7)?;
        for ((x, wt, bias), tol) in [((x, wt, bias), 1e-5), ((x64, wt64, bias64), 1e-12)] {
            let t = x.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
            let diff = max_abs_diff(
                &depthwise_conv2d(&t, &wt, &bias, Tier::available()[0])?,
                &depthwise_conv2d_reference(&x, &wt, &bias)?,
            )?;
            assert!(diff < tol, "{:?}: {diff}", x.dtype());
        }
        Ok(())
    }

    #[test]
    fn box_filter_counts_in_image_neighbours() -> Result<()> {
        let dev = Device::Cpu;
        // Ones image, 3x3 ones kernel, bias 0.5: each pixel counts its in-image
        // 3x3 neighbours (4 at corners, 6 on edges, 9 inside).
        for dtype in [DType::F32, DType::F64] {
            let x = Tensor::ones((1, 1, 3, 20), dtype, &dev)?;
            let wt = Tensor::ones((1, 1, 3, 3), dtype, &dev)?;
            let bias = Tensor::new(&[0.5f64], &dev)?.to_dtype(dtype)?;
            let out = depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?;
            assert_eq!(out.dtype(), dtype);
            let out = out
                .to_dtype(DType::F64)?
                .reshape((3, 20))?
                .to_vec2::<f64>()?;
            for (y, row) in out.iter().enumerate() {
                for (x, &v) in row.iter().enumerate() {
                    let ny = if y == 1 { 3.0 } else { 2.0 };
                    let nx = if x == 0 || x == 19 { 2.0 } else { 3.0 };
                    assert_eq!(v, ny * nx + 0.5, "{dtype:?} at ({y}, {x})");
                }
            }
        }
        Ok(())
    }

    #[test]
    fn single_tap_shifts_the_image() -> Result<()> {
        let dev = Device::Cpu;
        // Only the tap at (ky, kx) = (1, 2) is set: out[y][x] = in[y][x + 1].
        let x = Tensor::arange(0f32, 40., &dev)?.reshape((1, 1, 2, 20))?;
        let mut taps = vec![0f32; 9];
        taps[5] = 1.0;
        let wt = Tensor::from_vec(taps, (1, 1, 3, 3), &dev)?;
        let bias = Tensor::zeros(1, DType::F32, &dev)?;
        let out = depthwise_conv2d(&x, &wt, &bias, Tier::available()[0])?
            .flatten_all()?
            .to_vec1::<f32>()?;
        for (i, &v) in out.iter().enumerate() {
            let want = if i % 20 == 19 { 0.0 } else { (i + 1) as f32 };
            assert_eq!(v, want, "at {i}");
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_shapes() -> Result<()> {
        let (x, wt, bias) = random(1, 3, 4, 4, 3)?;
        let even = Tensor::zeros((3, 1, 4, 4), DType::F32, &Device::Cpu)?;
        assert!(depthwise_conv2d(&x, &even, &bias, Tier::available()[0]).is_err());
        assert!(depthwise_conv2d(&x, &wt, &bias.narrow(0, 0, 2)?, Tier::available()[0]).is_err());
        assert!(depthwise_conv2d(&x.narrow(1, 0, 2)?, &wt, &bias, Tier::available()[0]).is_err());
        assert!(depthwise_conv2d(&x, &wt, &bias, Tier::available()[0]).is_ok());
        Ok(())
    }

    #[test]
    fn mixed_dtypes_skip_the_kernel() -> Result<()> {
        // f64 input with f32 weights is not the kernel's to take; candle's conv
        // then reports the mismatch.
        let (x, wt, bias) = random(1, 3, 4, 20, 3)?;
        let x64 = x.to_dtype(DType::F64)?;
        assert_eq!(
            route(&[&x64, &wt, &bias], Takes::F32OrF64),
            Route::Reference
        );
        assert!(depthwise_conv2d(&x64, &wt, &bias, Tier::available()[0]).is_err());
        // Handed to the op directly, the kernel refuses them too.
        assert!(x64
            .apply_op3_no_bwd(
                &wt,
                &bias,
                &DepthwiseConv {
                    tier: Tier::PORTABLE
                }
            )
            .is_err());
        Ok(())
    }
}
