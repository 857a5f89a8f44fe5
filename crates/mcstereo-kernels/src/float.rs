//! What the element-wise, layout, norm and softmax ops share: the float types
//! they take, and how they build a new tensor in parallel.

use std::mem::MaybeUninit;

use candle_core::cpu::kernels::VecOps;
use candle_core::op::UnaryOpT;
use candle_core::{Device, Result, Shape, Tensor, WithDType};

use super::{filled, written, Fdlibm};

/// Elements per rayon task: large enough to amortise the hand-off.
pub(super) const CHUNK: usize = 16 * 1024;

/// The float types these ops take; `apply` picks candle's function for each.
pub(super) trait Float: WithDType + VecOps + Fdlibm + Send + Sync {
    /// `O` of one value: what candle's `O::f32_vec` / `f64_vec` does to each.
    fn unary<O: UnaryOpT>(x: Self) -> Self;
    fn sqrt(self) -> Self;
    fn exp(self) -> Self;
}

impl Float for f32 {
    fn unary<O: UnaryOpT>(x: f32) -> f32 {
        O::f32(x)
    }
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    fn exp(self) -> f32 {
        f32::exp(self)
    }
}

impl Float for f64 {
    fn unary<O: UnaryOpT>(x: f64) -> f64 {
        O::f64(x)
    }
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    fn exp(self) -> f64 {
        f64::exp(self)
    }
}

/// A new CPU tensor of `shape` whose chunks `fill(offset, out)` writes in parallel.
pub(super) fn build<T: Float>(
    shape: impl Into<Shape>,
    chunk: usize,
    fill: impl Fn(usize, &mut [T]) + Sync,
) -> Result<Tensor> {
    let shape = shape.into();
    let out = filled(shape.elem_count(), chunk, fill);
    Tensor::from_vec(out, shape, &Device::Cpu)
}

/// [`build`] for a `fill` that writes each element of its chunk itself, which
/// is then not zeroed first.
///
/// # Safety
/// `fill(offset, out)` must write every element of `out`.
pub(super) unsafe fn build_written<T: Float>(
    shape: impl Into<Shape>,
    chunk: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<T>]) + Sync,
) -> Result<Tensor> {
    let shape = shape.into();
    // SAFETY: the caller's guarantee is the one `written` asks for.
    let out = unsafe { written(shape.elem_count(), chunk, fill) };
    Tensor::from_vec(out, shape, &Device::Cpu)
}
