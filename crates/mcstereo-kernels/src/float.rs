//! What the element-wise, layout, norm and softmax ops share: the float types
//! they take, and how they build a new tensor in parallel.

use candle_core::cpu::kernels::VecOps;
use candle_core::op::UnaryOpT;
use candle_core::{Device, Result, Shape, Tensor, WithDType};

use super::{filled, Fdlibm};

/// Elements per rayon task: large enough to amortise the hand-off.
pub(super) const CHUNK: usize = 16 * 1024;

/// The float types these ops take; `apply` picks candle's function for each.
pub(super) trait Float: WithDType + VecOps + Fdlibm + Send + Sync {
    fn apply<O: UnaryOpT>(xs: &[Self], ys: &mut [Self]);
    fn sqrt(self) -> Self;
    fn exp(self) -> Self;
}

impl Float for f32 {
    fn apply<O: UnaryOpT>(xs: &[f32], ys: &mut [f32]) {
        O::f32_vec(xs, ys)
    }
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    fn exp(self) -> f32 {
        f32::exp(self)
    }
}

impl Float for f64 {
    fn apply<O: UnaryOpT>(xs: &[f64], ys: &mut [f64]) {
        O::f64_vec(xs, ys)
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
