//! The CPU kernels of mcstereo: the model's hot spots, written as candle
//! custom ops or rayon passes, and the element-wise, layout, norm and softmax
//! ops it runs on every pass. This crate holds the SIMD code and nearly all of
//! the project's `unsafe`; the model (the `mcstereo` crate) sits on top and
//! has none of its own.
//!
//! Every kernel comes as a pair: `foo` (or a method of a struct that holds
//! the kernel's tier or prepared weights, as `Gru::gates` and
//! `Conv3x3::forward`) runs rayon-parallel CPU code when all inputs are f32
//! tensors on the CPU, and `foo_reference` (plain candle ops) otherwise, so
//! other devices keep working and the tests have an independent
//! implementation to compare against (public with the `reference` feature,
//! for the tests of the crates above). `conv2d`, `conv_transpose2d_s2`,
//! `depthwise_conv2d`, `instance_norm`, `correlation_volume`, `matmul` and the
//! element-wise, layout, norm and softmax ops also take f64 CPU tensors (the
//! feature encoder and the volume run in f64 on the CPU), when all their
//! inputs share it; `Conv3x3F64` is the f64 twin of `Conv3x3`, tested against
//! candle's conv2d.
//!
//! The kernels with code per SIMD tier (`Conv3x3`, `Gru`,
//! `depthwise_conv2d`, `correlation_volume`, `gelu_erf`) take the tier as a
//! [`isa::Tier`]: a token that only detection makes, so holding one proves
//! the CPU runs it and no kernel checks again. The model makes it once when
//! it is built.

#![deny(unsafe_op_in_unsafe_fn)]

/// `match route(inputs, Takes::F32OrF64)` written once: `$body` with the type
/// alias `$t` set to the inputs' float type when they take the CPU code,
/// `$fallback` (candle ops) otherwise.
macro_rules! by_float {
    ($inputs:expr, |$t:ident| $body:expr, $fallback:expr $(,)?) => {
        match $crate::route($inputs, $crate::Takes::F32OrF64) {
            $crate::Route::F32 => {
                type $t = f32;
                $body
            }
            $crate::Route::F64 => {
                type $t = f64;
                $body
            }
            $crate::Route::Reference => $fallback,
        }
    };
}

pub mod alloc;
mod buffer;
mod conv;
mod convex;
mod correlation;
mod deconv;
mod dense;
mod dwconv;
mod elementwise;
mod erf;
mod f43;
mod float;
mod gather;
#[cfg(test)]
mod golden;
mod gru;
mod instance_norm;
pub mod isa;
mod layer_norm;
mod layout;
mod matmul;
mod resample;
mod simd_math;
mod softmax;
// Seeded inputs and NaN-safe comparisons for the tests of this crate and of
// the crates above: shared, but not part of the API.
#[doc(hidden)]
pub mod testing;
mod topk;
mod winograd;
mod winograd_f64;

pub use conv::{conv2d, Im2colConv};
pub use convex::convex_upsample;
pub use correlation::correlation_volume;
pub use deconv::{conv_transpose2d_s2, ConvTranspose4x4S2};
pub use dense::Dense;
pub use dwconv::depthwise_conv2d;
pub use elementwise::{
    add, add_relu, bias_add, channel_affine, channel_bias, gelu_erf, layer_scale_residual,
    leaky_relu, plane_offsets, relu, tanh,
};
pub use gather::window_gather;
pub use gru::Gru;
pub use instance_norm::instance_norm;
pub use layer_norm::layer_norm;
pub use layout::{cat_channels, channels_last};
pub use matmul::matmul;
pub use resample::{avg_pool3x3_s2, bilinear_align_corners};
pub use softmax::{expectation, softmax_channels};
pub use topk::topk_channels;
pub use winograd::{Conv3x3, Tile};
pub use winograd_f64::Conv3x3F64;

/// The candle-ops twin of every kernel, for tests that compare the two.
#[cfg(feature = "reference")]
pub use {
    conv::conv2d_reference,
    convex::convex_upsample_reference,
    correlation::correlation_volume_reference,
    deconv::conv_transpose2d_s2_reference,
    dwconv::depthwise_conv2d_reference,
    elementwise::{
        channel_affine_reference, channel_bias_reference, layer_scale_residual_reference,
        plane_offsets_reference,
    },
    gather::window_gather_reference,
    gru::{gru_blend_reference, gru_gates_reference},
    instance_norm::instance_norm_reference,
    layer_norm::layer_norm_reference,
    layout::channels_last_reference,
    matmul::matmul_reference,
    resample::{avg_pool3x3_s2_reference, bilinear_align_corners_reference},
    softmax::{expectation_reference, softmax_channels_reference},
    topk::topk_channels_reference,
    winograd::conv3x3_reference,
};

pub(crate) use buffer::{fill_uninit, filled, written, zeroed, SendPtr};
pub(crate) use erf::{gelu_fn, Fdlibm};

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, DType, Layout, Result, Storage, Tensor, WithDType};

/// The precisions a kernel has CPU code for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Takes {
    F32,
    F32OrF64,
}

/// Which implementation a kernel call takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Route {
    /// The CPU kernel in f32.
    F32,
    /// The CPU kernel in f64.
    F64,
    /// The candle-ops `*_reference` (other devices, other or mixed dtypes).
    Reference,
}

/// The one place that decides between a kernel's CPU code and its reference:
/// every input on the CPU in one dtype the kernel takes.
pub fn route(ts: &[&Tensor], takes: Takes) -> Route {
    let Some(first) = ts.first() else {
        return Route::Reference;
    };
    let dtype = first.dtype();
    if !ts.iter().all(|t| t.device().is_cpu() && t.dtype() == dtype) {
        return Route::Reference;
    }
    match (dtype, takes) {
        (DType::F32, _) => Route::F32,
        (DType::F64, Takes::F32OrF64) => Route::F64,
        _ => Route::Reference,
    }
}

/// The `T` data of a contiguous CPU storage, without its offset. The dispatch
/// functions make inputs contiguous, so a strided layout here is a bug.
fn cpu_slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [T]> {
    if s.dtype() != T::DTYPE {
        bail!("{op}: expected {:?} storage, got {:?}", T::DTYPE, s.dtype());
    }
    let data = T::cpu_storage_as_slice(s)?;
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: input must be contiguous"),
    }
}

/// Calls `f` with the `T` data of CPU tensors (strided ones copied first), for
/// the kernels that are not candle custom ops (those get their storages from
/// candle and use [`cpu_slice`] directly).
pub(crate) fn with_cpu_slices<T: WithDType, const N: usize, R>(
    ts: [&Tensor; N],
    op: &str,
    f: impl FnOnce([&[T]; N]) -> R,
) -> Result<R> {
    with_cpu_slice_list(&ts, op, |slices| f(std::array::from_fn(|i| slices[i])))
}

/// [`with_cpu_slices`] for a list of tensors whose length is known at run time.
pub(crate) fn with_cpu_slice_list<T: WithDType, R>(
    ts: &[&Tensor],
    op: &str,
    f: impl FnOnce(&[&[T]]) -> R,
) -> Result<R> {
    let ts = ts
        .iter()
        .map(|t| t.contiguous())
        .collect::<Result<Vec<_>>>()?;
    let guards: Vec<_> = ts.iter().map(|t| t.storage_and_layout()).collect();
    let mut slices: Vec<&[T]> = Vec::with_capacity(ts.len());
    for (storage, layout) in guards.iter() {
        let Storage::Cpu(cpu) = &**storage else {
            bail!("{op}: input is not on the CPU");
        };
        slices.push(cpu_slice::<T>(cpu, layout, op)?);
    }
    Ok(f(&slices))
}

/// Splits an NCHW buffer into one group per image row `(b, y)`, holding that row
/// of every channel in channel order. Rayon can then hand out whole image rows
/// (each pixel visited once) while the output stays NCHW. `w` must be non-zero.
fn rows_per_image_row<T>(
    buf: &mut [T],
    b: usize,
    c: usize,
    h: usize,
    w: usize,
) -> Vec<Vec<&mut [T]>> {
    let mut groups: Vec<Vec<&mut [T]>> = (0..b * h).map(|_| Vec::with_capacity(c)).collect();
    for (i, row) in buf.chunks_exact_mut(w).enumerate() {
        // Row i of the buffer is (bi, ch, y) with i = (bi * c + ch) * h + y.
        let (bi, y) = (i / (c * h), i % h);
        groups[bi * h + y].push(row);
    }
    groups
}

#[cfg(test)]
pub(crate) mod test_util {
    use candle_core::{DType, Result, Tensor};

    /// [`crate::testing::max_abs_diff`] for kernel tests, which work in candle's
    /// `Result` and also insist on equal dtypes. NaN anywhere gives NaN (so
    /// `max_abs_diff(..) < tol` fails), unlike candle's `max` and `f64::max`,
    /// which drop NaN.
    pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f64> {
        assert_eq!(a.dims(), b.dims(), "shape mismatch");
        assert_eq!(a.dtype(), b.dtype(), "dtype mismatch");
        let values = |t: &Tensor| t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>();
        Ok(crate::testing::max_abs_diff_slices(
            &values(a)?,
            &values(b)?,
        ))
    }

    #[test]
    fn a_nan_is_never_close() -> Result<()> {
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[1f32, f32::NAN, 2.0], &dev)?;
        let b = Tensor::new(&[1f32, 0.0, 2.0], &dev)?;
        assert!(max_abs_diff(&a, &b)?.is_nan());
        assert!(max_abs_diff(&b, &a)?.is_nan());
        assert!(max_abs_diff(&a, &a)?.is_nan());
        assert_eq!(max_abs_diff(&b, &(&b + 0.5)?)?, 0.5);
        Ok(())
    }
}
