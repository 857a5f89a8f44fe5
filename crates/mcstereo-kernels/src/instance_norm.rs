//! Instance normalisation without affine parameters (torch InstanceNorm2d default).
//! The CPU kernel takes f32 and f64 tensors through the same generic code.

use super::{cpu_slice, route, zeroed, Route, Takes};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp1, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

fn check_shapes(x: &Tensor, eps: f64) -> Result<(usize, usize, usize, usize)> {
    let (b, c, h, w) = x.dims4()?;
    if b * c * h * w == 0 {
        bail!("instance_norm: empty input {:?}", x.dims());
    }
    if eps.is_nan() || eps < 0.0 {
        bail!("instance_norm: eps must be non-negative, got {eps}");
    }
    Ok((b, c, h, w))
}

/// Normalises each (b, c) plane of `x` (B,C,H,W) to zero mean and unit biased
/// variance: `(x - mean) / sqrt(var + eps)`. f32 or f64 CPU tensors take the
/// custom kernel, anything else the candle-ops reference.
pub fn instance_norm(x: &Tensor, eps: f64) -> Result<Tensor> {
    check_shapes(x, eps)?;
    if route(&[x], Takes::F32OrF64) == Route::Reference {
        return instance_norm_reference(x, eps);
    }
    x.contiguous()?.apply_op1_no_bwd(&InstanceNorm { eps })
}

struct InstanceNorm {
    eps: f64,
}

/// Normalises one plane; two passes in f64 (whatever `T` is) so large offsets
/// do not cost accuracy.
fn normalise_plane<T: WithDType>(src: &[T], dst: &mut [T], eps: f64) {
    let n = src.len() as f64;
    let mean = src.iter().map(|&v| v.to_f64()).sum::<f64>() / n;
    let var = src
        .iter()
        .map(|&v| (v.to_f64() - mean).powi(2))
        .sum::<f64>()
        / n;
    let inv_std = 1.0 / (var + eps).sqrt();
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = T::from_f64((s.to_f64() - mean) * inv_std);
    }
}

/// The whole normalisation for element type `T`; the storage must hold `T`.
fn normalise_storage<T: WithDType>(
    s: &CpuStorage,
    l: &Layout,
    eps: f64,
    name: &str,
) -> Result<CpuStorage> {
    let src = cpu_slice::<T>(s, l, name)?;
    let (_, _, h, w) = l.shape().dims4()?;
    let mut out = zeroed::<T>(src.len());
    out.par_chunks_mut(h * w)
        .zip(src.par_chunks(h * w))
        .for_each(|(dst, src)| normalise_plane(src, dst, eps));
    Ok(T::to_cpu_storage_owned(out))
}

impl CustomOp1 for InstanceNorm {
    fn name(&self) -> &'static str {
        "instance_norm"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let out = match s {
            CpuStorage::F32(_) => normalise_storage::<f32>(s, l, self.eps, name)?,
            CpuStorage::F64(_) => normalise_storage::<f64>(s, l, self.eps, name)?,
            _ => bail!("{name}: expected f32 or f64 storage, got {:?}", s.dtype()),
        };
        Ok((out, l.shape().clone()))
    }
}

/// Candle-ops version of [`instance_norm`] (two-pass, in the input dtype).
pub fn instance_norm_reference(x: &Tensor, eps: f64) -> Result<Tensor> {
    let (b, c, h, w) = check_shapes(x, eps)?;
    let flat = x.reshape((b, c, h * w))?;
    let centred = flat.broadcast_sub(&flat.mean_keepdim(2)?)?;
    let var = centred.sqr()?.mean_keepdim(2)?;
    centred
        .broadcast_div(&(var + eps)?.sqrt()?)?
        .reshape((b, c, h, w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::{DType, Device};

    #[test]
    fn matches_reference_on_random_inputs() -> Result<()> {
        for &(b, c, h, w) in &[(1, 1, 1, 2), (2, 3, 5, 7), (2, 16, 9, 11), (1, 5, 1, 13)] {
            let x = (Tensor::randn(0f32, 2., (b, c, h, w), &Device::Cpu)? + 0.5)?;
            let got = instance_norm(&x, 1e-5)?;
            let want = instance_norm_reference(&x, 1e-5)?;
            let diff = max_abs_diff(&got, &want)?;
            assert!(diff < 1e-5, "shape {:?}: diff {diff}", (b, c, h, w));
        }
        Ok(())
    }

    #[test]
    fn matches_reference_on_random_inputs_f64() -> Result<()> {
        for &(b, c, h, w) in &[(1, 1, 1, 2), (2, 3, 5, 7), (2, 16, 9, 11), (1, 5, 1, 13)] {
            let x = (Tensor::randn(0f64, 2., (b, c, h, w), &Device::Cpu)? + 0.5)?;
            assert_ne!(route(&[&x], Takes::F32OrF64), Route::Reference);
            let got = instance_norm(&x, 1e-5)?;
            assert_eq!(got.dtype(), DType::F64);
            let want = instance_norm_reference(&x, 1e-5)?;
            let diff = max_abs_diff(&got, &want)?;
            assert!(diff < 1e-12, "shape {:?}: diff {diff}", (b, c, h, w));
        }
        Ok(())
    }

    #[test]
    fn f64_output_is_not_rounded_to_f32() -> Result<()> {
        // The f64 kernel must keep f64 precision, not go through f32 on the way.
        let x = (Tensor::randn(0f64, 1., (1, 3, 7, 9), &Device::Cpu)? + 3.0)?;
        let got = instance_norm(&x, 1e-5)?;
        let want = instance_norm_reference(&x, 1e-5)?;
        let via_f32 = got.to_dtype(DType::F32)?.to_dtype(DType::F64)?;
        assert!(max_abs_diff(&got, &want)? < 1e-12);
        assert!(max_abs_diff(&via_f32, &want)? > 1e-9);
        Ok(())
    }

    #[test]
    fn handles_non_contiguous_input() -> Result<()> {
        let x = Tensor::randn(0f32, 1., (2, 3, 6, 4), &Device::Cpu)?;
        let t = x.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
        assert!(
            max_abs_diff(
                &instance_norm(&t, 1e-5)?,
                &instance_norm_reference(&x, 1e-5)?
            )? < 1e-5
        );
        Ok(())
    }

    #[test]
    fn handles_non_contiguous_input_f64() -> Result<()> {
        let x = Tensor::randn(0f64, 1., (2, 3, 6, 4), &Device::Cpu)?;
        let t = x.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
        assert!(
            max_abs_diff(
                &instance_norm(&t, 1e-5)?,
                &instance_norm_reference(&x, 1e-5)?
            )? < 1e-12
        );
        Ok(())
    }

    #[test]
    fn hand_checked_plane() -> Result<()> {
        // [1, 3]: mean 2, var 1 -> [-1, 1]; a constant plane maps to 0.
        let x = Tensor::new(&[1f32, 3., 5., 5.], &Device::Cpu)?.reshape((1, 2, 1, 2))?;
        let scale = 1.0 / (1.0f32 + 1e-5).sqrt();
        for out in [instance_norm(&x, 1e-5)?, instance_norm_reference(&x, 1e-5)?] {
            let v = out.flatten_all()?.to_vec1::<f32>()?;
            for (a, b) in v.iter().zip([-scale, scale, 0.0, 0.0]) {
                assert!((a - b).abs() < 1e-6, "{v:?}");
            }
        }
        let x = x.to_dtype(DType::F64)?;
        let scale = 1.0 / (1.0f64 + 1e-5).sqrt();
        for out in [instance_norm(&x, 1e-5)?, instance_norm_reference(&x, 1e-5)?] {
            let v = out.flatten_all()?.to_vec1::<f64>()?;
            for (a, b) in v.iter().zip([-scale, scale, 0.0, 0.0]) {
                assert!((a - b).abs() < 1e-14, "{v:?}");
            }
        }
        Ok(())
    }

    #[test]
    fn large_offset_keeps_accuracy() -> Result<()> {
        let x = (Tensor::randn(0f32, 1., (1, 2, 8, 8), &Device::Cpu)? + 1000.0)?;
        let out = instance_norm(&x, 1e-5)?.reshape((2, 64))?;
        let mean = out.mean(1)?.to_vec1::<f32>()?;
        let var = out.sqr()?.mean(1)?.to_vec1::<f32>()?;
        for (m, v) in mean.iter().zip(&var) {
            assert!(m.abs() < 1e-4 && (v - 1.0).abs() < 1e-3, "mean {m} var {v}");
        }
        Ok(())
    }

    #[test]
    fn large_offset_keeps_accuracy_f64() -> Result<()> {
        let x = (Tensor::randn(0f64, 1., (1, 2, 8, 8), &Device::Cpu)? + 1e6)?;
        let out = instance_norm(&x, 0.0)?.reshape((2, 64))?;
        let mean = out.mean(1)?.to_vec1::<f64>()?;
        let var = out.sqr()?.mean(1)?.to_vec1::<f64>()?;
        for (m, v) in mean.iter().zip(&var) {
            assert!(m.abs() < 1e-9 && (v - 1.0).abs() < 1e-9, "mean {m} var {v}");
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_input() -> Result<()> {
        let x = Tensor::zeros((2, 3, 4), DType::F32, &Device::Cpu)?;
        assert!(instance_norm(&x, 1e-5).is_err());
        assert!(instance_norm(&x.unsqueeze(0)?, -1.0).is_err());
        // Other dtypes fall back to the reference; the op itself refuses them.
        let h = x.unsqueeze(0)?.to_dtype(DType::F16)?;
        assert_eq!(route(&[&h], Takes::F32OrF64), Route::Reference);
        assert!(h.apply_op1_no_bwd(&InstanceNorm { eps: 1e-5 }).is_err());
        Ok(())
    }
}
