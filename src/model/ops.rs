//! Element-wise ops of the network, run on rayon instead of candle's CPU
//! element-wise pool.
//!
//! candle splits large element-wise ops over a pool of its own whose threads
//! spin for a while after every op, fighting the rayon kernels for the cores,
//! and whose size can only be set through environment variables. These versions
//! run on the rayon pool the caller runs in (the model's pool, see
//! [`MCStereo::with_threads`](crate::MCStereo::with_threads)), so the thread
//! count is the model's. Each computes every element with the same arithmetic
//! as the candle ops it replaces (the same `UnaryOpT` functions, the same
//! summation order), so results are bit-identical. Other devices, dtypes and
//! layouts fall back to the candle ops.

use candle_core::cpu::kernels::VecOps;
use candle_core::op::{Relu, Tanh, UnaryOpT};
use candle_core::{bail, CpuStorage, Device, InplaceOp1, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use crate::kernels::isa;
use crate::kernels::{
    filled, gelu_fn, route, with_cpu_slice_list, with_cpu_slices, Fdlibm, Route, Takes,
};

/// Elements per rayon task: large enough to amortise the hand-off.
const CHUNK: usize = 16 * 1024;

/// The float types these ops take; `unary` picks candle's function for each.
trait Float: WithDType + VecOps + Fdlibm + Send + Sync {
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

/// Calls `f` with the contiguous data of `t` (copied first if strided).
fn with_data<T: WithDType, R>(t: &Tensor, f: impl FnOnce(&[T]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    with_cpu_slices([&t], "ops", |[data]: [&[T]; 1]| f(data))?
}

fn with_data2<T: WithDType, R>(
    a: &Tensor,
    b: &Tensor,
    f: impl FnOnce(&[T], &[T]) -> Result<R>,
) -> Result<R> {
    with_data(a, |a| with_data(b, |b| f(a, b)))
}

fn with_data3<T: WithDType, R>(
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
    f: impl FnOnce(&[T], &[T], &[T]) -> Result<R>,
) -> Result<R> {
    with_data(a, |a| with_data2(b, c, |b, c| f(a, b, c)))
}

/// A new CPU tensor of `shape` whose chunks `fill(offset, out)` writes in parallel.
fn build<T: Float>(
    shape: impl Into<Shape>,
    chunk: usize,
    fill: impl Fn(usize, &mut [T]) + Sync,
) -> Result<Tensor> {
    let shape = shape.into();
    let out = filled(shape.elem_count(), chunk, fill);
    Tensor::from_vec(out, shape, &Device::Cpu)
}

fn unary_typed<T: Float, O: UnaryOpT>(x: &Tensor) -> Result<Tensor> {
    with_data(x, |xs: &[T]| {
        build(x.shape().clone(), CHUNK, |at, out| {
            T::apply::<O>(&xs[at..at + out.len()], out)
        })
    })
}

/// `x.unary_op::<O>()`, parallel; `fallback` is the candle op.
fn unary<O: UnaryOpT>(x: &Tensor, fallback: fn(&Tensor) -> Result<Tensor>) -> Result<Tensor> {
    match route(&[x], Takes::F32OrF64) {
        Route::F32 => unary_typed::<f32, O>(x),
        Route::F64 => unary_typed::<f64, O>(x),
        _ => fallback(x),
    }
}

pub fn relu(x: &Tensor) -> Result<Tensor> {
    unary::<Relu>(x, Tensor::relu)
}

pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    match route(&[x], Takes::F32OrF64) {
        Route::F32 => gelu_typed::<f32>(x),
        Route::F64 => gelu_typed::<f64>(x),
        _ => x.gelu_erf(),
    }
}

/// [`gelu_erf`] on the CPU: each chunk copied, then the tier's GELU pass over it.
fn gelu_typed<T: Float>(x: &Tensor) -> Result<Tensor> {
    let gelu = gelu_fn::<T>(isa::current());
    with_data(x, |xs: &[T]| {
        build(x.shape().clone(), CHUNK, |at, out| {
            out.copy_from_slice(&xs[at..at + out.len()]);
            // SAFETY: `isa::current` returns only tiers the CPU runs.
            unsafe { gelu(out) }
        })
    })
}

pub fn tanh(x: &Tensor) -> Result<Tensor> {
    unary::<Tanh>(x, Tensor::tanh)
}

fn zip_typed<T: Float>(a: &Tensor, b: &Tensor, f: impl Fn(T, T) -> T + Sync) -> Result<Tensor> {
    with_data2(a, b, |xa: &[T], xb: &[T]| {
        build(a.shape().clone(), CHUNK, |at, out| {
            for (i, o) in out.iter_mut().enumerate() {
                *o = f(xa[at + i], xb[at + i]);
            }
        })
    })
}

/// `Tensor::cat(ts, 1)` for NCHW tensors of one batch and image size, copied in
/// parallel: candle copies on one thread, and the GRUs concatenate their inputs
/// at every iteration (about 3 % of a 1-thread run, all of it serial).
pub fn cat_channels(ts: &[&Tensor]) -> Result<Tensor> {
    let reference = || Tensor::cat(ts, 1);
    let Some(first) = ts.first() else {
        return reference();
    };
    let same_image = |t: &&Tensor| {
        t.rank() == 4 && t.dims()[0] == first.dims()[0] && t.dims()[2..] == first.dims()[2..]
    };
    if !ts.iter().all(same_image) {
        return reference();
    }
    match route(ts, Takes::F32OrF64) {
        Route::F32 => cat_channels_typed::<f32>(ts),
        Route::F64 => cat_channels_typed::<f64>(ts),
        _ => reference(),
    }
}

fn cat_channels_typed<T: Float>(ts: &[&Tensor]) -> Result<Tensor> {
    let (b, _, h, w) = ts[0].dims4()?;
    let plane = h * w;
    let ts = ts
        .iter()
        .map(|t| t.contiguous())
        .collect::<Result<Vec<_>>>()?;
    let channels: Vec<usize> = ts.iter().map(|t| t.dims()[1]).collect();
    let total: usize = channels.iter().sum();
    // The (input, channel) each output channel copies.
    let sources: Vec<(usize, usize)> = channels
        .iter()
        .enumerate()
        .flat_map(|(i, &c)| (0..c).map(move |ch| (i, ch)))
        .collect();
    let refs: Vec<&Tensor> = ts.iter().collect();
    with_cpu_slice_list(&refs, "cat_channels", |srcs: &[&[T]]| {
        build((b, total, h, w), plane.max(1), |at, out| {
            let (img, ch) = (at / (total * plane), (at / plane) % total);
            let (i, c) = sources[ch];
            let start = (img * channels[i] + c) * plane;
            out.copy_from_slice(&srcs[i][start..start + plane]);
        })
    })?
}

/// `x.permute((0, 2, 3, 1)).contiguous()`: NCHW to (B, H, W, C) rows, copied
/// in parallel. candle's strided copy runs on one thread, and the ConvNeXt
/// blocks turn every output of their depthwise convolution into rows for the
/// MLP: 2-3 % of the encoders' samples, each a stretch the other core waits out.
pub fn channels_last(x: &Tensor) -> Result<Tensor> {
    let reference = || x.permute((0, 2, 3, 1))?.contiguous();
    if x.rank() != 4 || x.elem_count() == 0 {
        return reference();
    }
    match route(&[x], Takes::F32OrF64) {
        Route::F32 => channels_last_typed::<f32>(x),
        Route::F64 => channels_last_typed::<f64>(x),
        _ => reference(),
    }
}

fn channels_last_typed<T: Float>(x: &Tensor) -> Result<Tensor> {
    // Pixels per task, and channels per sweep over a task's pixels: 32 planes
    // read side by side stay within the hardware prefetchers' reach.
    const PIXELS: usize = 256;
    const CHANNELS: usize = 32;
    let (b, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_data(x, |xs: &[T]| {
        build((b, h, w, c), PIXELS * c, |at, out| {
            let first = at / c;
            for c0 in (0..c).step_by(CHANNELS) {
                let c1 = (c0 + CHANNELS).min(c);
                for (q, row) in (first..).zip(out.chunks_exact_mut(c)) {
                    let (img, p) = (q / plane, q % plane);
                    let src = &xs[img * c * plane + p..];
                    for (ch, o) in (c0..c1).zip(&mut row[c0..c1]) {
                        *o = src[ch * plane];
                    }
                }
            }
        })
    })
}

/// `a + b` for tensors of one shape.
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    match route(&[a, b], Takes::F32OrF64) {
        Route::F32 | Route::F64 if a.dims() != b.dims() => a + b,
        Route::F32 => zip_typed::<f32>(a, b, |x, y| x + y),
        Route::F64 => zip_typed::<f64>(a, b, |x, y| x + y),
        _ => a + b,
    }
}

/// `relu(a + b)` for tensors of one shape (the residual blocks' output).
pub fn add_relu(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    match route(&[a, b], Takes::F32OrF64) {
        Route::F32 | Route::F64 if a.dims() != b.dims() => (a + b)?.relu(),
        Route::F32 => zip_typed::<f32>(a, b, |x, y| Relu::f32(x + y)),
        Route::F64 => zip_typed::<f64>(a, b, |x, y| Relu::f64(x + y)),
        _ => (a + b)?.relu(),
    }
}

/// `leaky_relu(x, slope)` as candle-nn computes it: `max(x, 0) + min(x, 0) * slope`,
/// written over `x` (see [`in_place`]).
pub(crate) fn leaky_relu(x: Tensor, slope: f64) -> Result<Tensor> {
    fn apply<T: Float>(xs: &mut [T], f: impl Fn(T) -> T + Sync) -> Result<()> {
        xs.par_chunks_mut(CHUNK)
            .for_each(|chunk| chunk.iter_mut().for_each(|v| *v = f(*v)));
        Ok(())
    }
    let s = slope as f32;
    in_place(
        x,
        "leaky_relu",
        |xs: &mut [f32]| apply(xs, |v| v.max(0.0) + (v.min(0.0) * s + 0.0)),
        |xs: &mut [f64]| apply(xs, |v| v.max(0.0) + (v.min(0.0) * slope + 0.0)),
        |x| candle_nn::ops::leaky_relu(&x, slope),
    )
}

/// Rows of `x` (..., C) plus `bias` (C), optionally through exact GELU: the
/// bias of a `Linear` fused with its activation, written over `x` (see
/// [`in_place`]).
pub(crate) fn bias_add(x: Tensor, bias: &Tensor, gelu: bool) -> Result<Tensor> {
    let c = bias.elem_count();
    let reference = |x: Tensor| {
        let y = x.broadcast_add(bias)?;
        if gelu {
            y.gelu_erf()
        } else {
            Ok(y)
        }
    };
    if c == 0 || x.dims().last() != Some(&c) || bias.dtype() != x.dtype() {
        return reference(x);
    }
    in_place(
        x,
        "bias_add",
        |xs: &mut [f32]| add_bias_rows(xs, bias, gelu),
        |xs: &mut [f64]| add_bias_rows(xs, bias, gelu),
        reference,
    )
}

/// Runs `f32`/`f64` over the data of `x` in its own storage and returns `x`,
/// or `fallback(x)` (candle ops) for other devices and dtypes. Only for a
/// tensor nobody else holds, such as a kernel's fresh output: a clone would see
/// the change. The encoders' largest tensors (the MLP's 4x-wide hidden layer,
/// fnet's output) are built this way, without a second copy at their peak.
fn in_place(
    x: Tensor,
    name: &'static str,
    f32: impl Fn(&mut [f32]) -> Result<()>,
    f64: impl Fn(&mut [f64]) -> Result<()>,
    fallback: impl FnOnce(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    if route(&[&x], Takes::F32OrF64) == Route::Reference {
        return fallback(x);
    }
    let x = x.contiguous()?;
    x.inplace_op1(&InPlace { name, f32, f64 })?;
    Ok(x)
}

/// [`in_place`] as a candle in-place op, which hands over the storage.
struct InPlace<A, B> {
    name: &'static str,
    f32: A,
    f64: B,
}

impl<A, B> InplaceOp1 for InPlace<A, B>
where
    A: Fn(&mut [f32]) -> Result<()>,
    B: Fn(&mut [f64]) -> Result<()>,
{
    fn name(&self) -> &'static str {
        self.name
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> Result<()> {
        let Some((start, end)) = layout.contiguous_offsets() else {
            bail!("{}: input must be contiguous", self.name);
        };
        match storage {
            CpuStorage::F32(xs) => (self.f32)(&mut xs[start..end]),
            CpuStorage::F64(xs) => (self.f64)(&mut xs[start..end]),
            _ => bail!("{}: takes f32 or f64 only", self.name),
        }
    }
}

fn add_bias_rows<T: Float>(xs: &mut [T], bias: &Tensor, gelu: bool) -> Result<()> {
    let c = bias.elem_count();
    let rows_per_task = (CHUNK / c).max(1);
    let gelu_rows = gelu_fn::<T>(isa::current());
    with_data(bias, |b: &[T]| {
        xs.par_chunks_mut(rows_per_task * c).for_each(|rows| {
            for (v, &bv) in rows.iter_mut().zip(b.iter().cycle()) {
                *v += bv;
            }
            if gelu {
                // SAFETY: `isa::current` returns only tiers the CPU runs.
                unsafe { gelu_rows(rows) };
            }
        });
        Ok(())
    })
}

/// `x * scale + shift` per channel of an NCHW tensor (a folded BatchNorm),
/// `scale` and `shift` holding C values; with `relu`, followed by ReLU.
pub fn channel_affine(x: &Tensor, scale: &Tensor, shift: &Tensor, relu: bool) -> Result<Tensor> {
    let fallback = || {
        let y = x
            .broadcast_mul(&scale.reshape((1, (), 1, 1))?)?
            .broadcast_add(&shift.reshape((1, (), 1, 1))?)?;
        if relu {
            y.relu()
        } else {
            Ok(y)
        }
    };
    let Ok((_, c, h, w)) = x.dims4() else {
        return fallback();
    };
    if scale.elem_count() != c || shift.elem_count() != c || h * w == 0 {
        return fallback();
    }
    match route(&[x, scale, shift], Takes::F32OrF64) {
        Route::F32 => channel_affine_typed::<f32>(x, scale, shift, relu),
        Route::F64 => channel_affine_typed::<f64>(x, scale, shift, relu),
        _ => fallback(),
    }
}

fn channel_affine_typed<T: Float>(
    x: &Tensor,
    scale: &Tensor,
    shift: &Tensor,
    relu: bool,
) -> Result<Tensor> {
    let (_, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_data3(x, scale, shift, |xs: &[T], s: &[T], t: &[T]| {
        build(x.shape().clone(), plane, |at, out| {
            let ch = (at / plane) % c;
            for (o, &v) in out.iter_mut().zip(&xs[at..]) {
                let y = v * s[ch] + t[ch];
                *o = if relu { y.max(T::zero()) } else { y };
            }
        })
    })
}

/// `x + bias` per channel of an NCHW tensor (a convolution's bias), `bias` (C).
pub fn channel_bias(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let fallback = || x.broadcast_add(&bias.reshape((1, (), 1, 1))?);
    let Ok((_, c, h, w)) = x.dims4() else {
        return fallback();
    };
    if bias.elem_count() != c || h * w == 0 {
        return fallback();
    }
    match route(&[x, bias], Takes::F32OrF64) {
        Route::F32 => channel_bias_typed::<f32>(x, bias),
        Route::F64 => channel_bias_typed::<f64>(x, bias),
        _ => fallback(),
    }
}

fn channel_bias_typed<T: Float>(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (_, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_data2(x, bias, |xs: &[T], bs: &[T]| {
        build(x.shape().clone(), plane, |at, out| {
            let b = bs[(at / plane) % c];
            for (o, &v) in out.iter_mut().zip(&xs[at..]) {
                *o = v + b;
            }
        })
    })
}

/// timm's ConvNeXt block tail: `x + gamma * (y + bias)` with `y` the fc2 GEMM
/// output in NHWC rows (B*H*W, C) and `x`, the result, NCHW. Replaces the bias
/// add, the layer scale, the permute and the residual add.
pub fn layer_scale_residual(
    y: &Tensor,
    bias: &Tensor,
    gamma: &Tensor,
    x: &Tensor,
) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let fallback = || {
        y.broadcast_add(bias)?
            .broadcast_mul(gamma)?
            .reshape((b, h, w, c))?
            .permute((0, 3, 1, 2))?
            + x
    };
    if y.dims() != [b * h * w, c] || h * w == 0 {
        return fallback();
    }
    match route(&[y, bias, gamma, x], Takes::F32OrF64) {
        Route::F32 => layer_scale_residual_typed::<f32>(y, bias, gamma, x),
        Route::F64 => layer_scale_residual_typed::<f64>(y, bias, gamma, x),
        _ => fallback(),
    }
}

fn layer_scale_residual_typed<T: Float>(
    y: &Tensor,
    bias: &Tensor,
    gamma: &Tensor,
    x: &Tensor,
) -> Result<Tensor> {
    let (_, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_data2(bias, gamma, |bs: &[T], gs: &[T]| {
        with_data2(y, x, |ys: &[T], xs: &[T]| {
            // One output plane (image, channel) per task.
            build(x.shape().clone(), plane, |at, out| {
                let (img, ch) = (at / (c * plane), (at / plane) % c);
                let rows = &ys[img * plane * c..];
                for (p, o) in out.iter_mut().enumerate() {
                    *o = (rows[p * c + ch] + bs[ch]) * gs[ch] + xs[at + p];
                }
            })
        })
    })
}

/// LayerNorm over the channels of `x`: the last dim of a contiguous (..., C)
/// tensor (`channels_last`, the ConvNeXt blocks) or dim 1 of an NCHW tensor (the
/// stem and the downsample). `unbiased` divides the variance by C - 1. `None`
/// when these ops do not take the tensors (the caller uses candle ops).
pub fn layer_norm(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    unbiased: bool,
    channels_last: bool,
) -> Result<Option<Tensor>> {
    let c = weight.elem_count();
    let dim = if channels_last {
        x.rank().saturating_sub(1)
    } else {
        1
    };
    let shape_ok = x.rank() >= 2 && x.dims()[dim] == c && bias.elem_count() == c;
    if c < 2 || !shape_ok || (!channels_last && x.rank() != 4) {
        return Ok(None);
    }
    let norm = match (route(&[x, weight, bias], Takes::F32OrF64), channels_last) {
        (Route::F32, true) => norm_last::<f32>(x, weight, bias, eps, unbiased)?,
        (Route::F64, true) => norm_last::<f64>(x, weight, bias, eps, unbiased)?,
        (Route::F32, false) => norm_nchw::<f32>(x, weight, bias, eps, unbiased)?,
        (Route::F64, false) => norm_nchw::<f64>(x, weight, bias, eps, unbiased)?,
        _ => return Ok(None),
    };
    Ok(Some(norm))
}

fn norm_last<T: Float>(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    unbiased: bool,
) -> Result<Tensor> {
    let c = weight.elem_count();
    let rows_per_task = (CHUNK / c).max(1);
    let stats = NormStats::<T>::new(c, eps, unbiased);
    with_data3(x, weight, bias, |xs: &[T], ws: &[T], bs: &[T]| {
        build(x.shape().clone(), rows_per_task * c, |at, out| {
            let mut squares = vec![T::zero(); c];
            for (r, o) in out.chunks_exact_mut(c).enumerate() {
                let row = &xs[at + r * c..at + (r + 1) * c];
                let mean = stats.mean(sum(row));
                for ((o, sq), &v) in o.iter_mut().zip(squares.iter_mut()).zip(row) {
                    *o = v - mean;
                    *sq = *o * *o;
                }
                let std = stats.std(sum(&squares));
                for ((o, &wv), &bv) in o.iter_mut().zip(ws).zip(bs) {
                    *o = *o / std * wv + bv;
                }
            }
        })
    })
}

fn norm_nchw<T: Float>(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    unbiased: bool,
) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let plane = h * w;
    let stats = NormStats::<T>::new(c, eps, unbiased);
    with_data3(x, weight, bias, |xs: &[T], ws: &[T], bs: &[T]| {
        // Pass 1, per pixel: mean and std, summing over the channels in order
        // as candle's strided reduction does.
        let pixels: Vec<(T, T)> = (0..b * plane)
            .into_par_iter()
            .with_min_len(CHUNK / c.max(1))
            .map(|i| {
                let base = (i / plane) * c * plane + i % plane;
                let channel = |ch: usize| xs[base + ch * plane];
                let mean = stats.mean((0..c).fold(T::zero(), |s, ch| s + channel(ch)));
                let sq = (0..c).fold(T::zero(), |s, ch| {
                    let d = channel(ch) - mean;
                    s + d * d
                });
                (mean, stats.std(sq))
            })
            .collect();
        // Pass 2, per output plane.
        build(x.shape().clone(), plane, |at, out| {
            let (img, ch) = (at / (c * plane), (at / plane) % c);
            let px = &pixels[img * plane..(img + 1) * plane];
            for ((o, &v), &(mean, std)) in out.iter_mut().zip(&xs[at..]).zip(px) {
                *o = (v - mean) / std * ws[ch] + bs[ch];
            }
        })
    })
}

/// The constants of candle's LayerNorm arithmetic: `mean_keepdim` multiplies
/// by 1/C, `/ divisor` by 1/divisor, `+ eps` is an affine op (x * 1 + eps).
struct NormStats<T> {
    inv_c: T,
    inv_divisor: T,
    eps: T,
}

impl<T: Float> NormStats<T> {
    fn new(c: usize, eps: f64, unbiased: bool) -> Self {
        let divisor = if unbiased { c - 1 } else { c } as f64;
        NormStats {
            inv_c: T::from_f64(1.0 / c as f64),
            inv_divisor: T::from_f64(1.0 / divisor),
            eps: T::from_f64(eps),
        }
    }

    fn mean(&self, sum: T) -> T {
        sum * self.inv_c + T::zero()
    }

    /// The standard deviation from the sum of squared deviations.
    fn std(&self, sum_sq: T) -> T {
        let var = sum_sq * self.inv_divisor + T::zero();
        (var * T::one() + self.eps).sqrt()
    }
}

/// candle's contiguous last-dim sum (SIMD for f32, so the same order as candle).
fn sum<T: Float>(xs: &[T]) -> T {
    let mut total = T::zero();
    // SAFETY: `xs` is a valid slice of `xs.len()` elements and `total` a valid output.
    unsafe { T::vec_reduce_sum(xs.as_ptr(), &mut total, xs.len()) };
    total
}

/// `softmax(x, 1)` of an NCHW tensor, as candle-nn computes it: per pixel the
/// channel max, `exp(x - max)`, their sum in channel order, and the quotient.
pub fn softmax_channels(x: &Tensor) -> Result<Tensor> {
    let non_empty = matches!(x.dims4(), Ok((_, c, h, w)) if c * h * w > 0);
    match route(&[x], Takes::F32OrF64) {
        Route::F32 if non_empty => per_pixel::<f32>(x, softmax_pixel),
        Route::F64 if non_empty => per_pixel::<f64>(x, softmax_pixel),
        _ => candle_nn::ops::softmax(x, 1),
    }
}

fn softmax_pixel<T: Float>(column: &mut [T]) {
    let max = column[1..].iter().fold(column[0], |m, &v| m.max(v));
    for v in column.iter_mut() {
        *v = (*v - max).exp();
    }
    let den = column.iter().fold(T::zero(), |s, &v| s + v);
    for v in column.iter_mut() {
        *v /= den;
    }
}

/// Applies `f` to each pixel's channel column of a non-empty NCHW tensor,
/// gathering and scattering the strided values; parallel over image rows.
fn per_pixel<T: Float>(x: &Tensor, f: fn(&mut [T])) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_data(x, |xs: &[T]| {
        let rows: Vec<Vec<T>> = (0..b * h)
            .into_par_iter()
            .map(|r| {
                let (img, y) = (r / h, r % h);
                let mut out = vec![T::zero(); c * w];
                let mut column = vec![T::zero(); c];
                for px in 0..w {
                    let base = img * c * plane + y * w + px;
                    for (ch, v) in column.iter_mut().enumerate() {
                        *v = xs[base + ch * plane];
                    }
                    f(&mut column);
                    for (ch, &v) in column.iter().enumerate() {
                        out[ch * w + px] = v;
                    }
                }
                out
            })
            .collect();
        // Rows back into NCHW: row (img, y) holds channel ch at [ch * w..].
        build(x.shape().clone(), w, |at, out| {
            let (img, ch, y) = (at / (c * plane), (at / plane) % c, (at % plane) / w);
            out.copy_from_slice(&rows[img * h + y][ch * w..(ch + 1) * w]);
        })
    })
}

/// `(prob * samples).sum_keepdim(1)` for NCHW tensors of one shape: the
/// expected value per pixel, summed in channel order as candle does.
pub fn expectation(prob: &Tensor, samples: &Tensor) -> Result<Tensor> {
    let fallback = || (prob * samples)?.sum_keepdim(1);
    let Ok((b, c, h, w)) = prob.dims4() else {
        return fallback();
    };
    if prob.dims() != samples.dims() || h * w == 0 {
        return fallback();
    }
    match route(&[prob, samples], Takes::F32OrF64) {
        Route::F32 => expectation_typed::<f32>(prob, samples, (b, c, h, w)),
        Route::F64 => expectation_typed::<f64>(prob, samples, (b, c, h, w)),
        _ => fallback(),
    }
}

fn expectation_typed<T: Float>(
    prob: &Tensor,
    samples: &Tensor,
    (b, c, h, w): (usize, usize, usize, usize),
) -> Result<Tensor> {
    let plane = h * w;
    with_data2(prob, samples, |ps: &[T], ss: &[T]| {
        // One image row per task.
        build((b, 1, h, w), w, |at, out| {
            let (img, offset) = (at / plane, at % plane);
            let base = img * c * plane + offset;
            for (i, o) in out.iter_mut().enumerate() {
                *o = (0..c).fold(T::zero(), |s, ch| {
                    let k = base + ch * plane + i;
                    s + ps[k] * ss[k]
                });
            }
        })
    })
}

/// `x.unsqueeze(2) + offsets` for `x` (B, K, H, W) and `offsets` (J): each
/// plane of `x` shifted by every offset, (B, K, J, H, W).
pub fn plane_offsets(x: &Tensor, offsets: &Tensor) -> Result<Tensor> {
    let (b, k, h, w) = x.dims4()?;
    let j = offsets.elem_count();
    let fallback = || {
        x.reshape((b, k, 1, h, w))?
            .broadcast_add(&offsets.reshape((1, 1, j, 1, 1))?)
    };
    if h * w == 0 || j == 0 {
        return fallback();
    }
    match route(&[x, offsets], Takes::F32OrF64) {
        Route::F32 => plane_offsets_typed::<f32>(x, offsets, (b, k, j, h, w)),
        Route::F64 => plane_offsets_typed::<f64>(x, offsets, (b, k, j, h, w)),
        _ => fallback(),
    }
}

fn plane_offsets_typed<T: Float>(
    x: &Tensor,
    offsets: &Tensor,
    shape: (usize, usize, usize, usize, usize),
) -> Result<Tensor> {
    let (_, _, j, h, w) = shape;
    let plane = h * w;
    with_data2(x, offsets, |xs: &[T], off: &[T]| {
        build(shape, plane, |at, out| {
            let (src, shift) = (at / (j * plane), off[(at / plane) % j]);
            for (o, &v) in out.iter_mut().zip(&xs[src * plane..]) {
                *o = v + shift;
            }
        })
    })
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor};

    fn values(t: &Tensor) -> Vec<f64> {
        t.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    /// The parallel copy gives exactly candle's concatenation, for a batch of
    /// two, three inputs, one of them strided (a channel slice of a batch),
    /// and both float types; other shapes go to candle and give its result.
    #[test]
    fn cat_channels_is_candles_cat() {
        let dev = Device::Cpu;
        for dtype in [DType::F32, DType::F64] {
            let a = Tensor::randn(0f32, 1.0, (2, 3, 4, 5), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let wide = Tensor::randn(0f32, 1.0, (2, 6, 4, 5), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let strided = wide.narrow(1, 2, 2).unwrap();
            assert!(!strided.is_contiguous());
            let c = Tensor::randn(0f32, 1.0, (2, 1, 4, 5), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let ts = [&a, &strided, &c];
            let got = super::cat_channels(&ts).unwrap();
            assert_eq!(got.dims(), [2, 6, 4, 5]);
            assert_eq!(values(&got), values(&Tensor::cat(&ts, 1).unwrap()));
        }
        let flat = Tensor::ones((2, 3), DType::F32, &dev).unwrap();
        let got = super::cat_channels(&[&flat, &flat]).unwrap();
        assert_eq!(got.dims(), [2, 6]);
        let other_size = Tensor::ones((1, 2, 4, 6), DType::F32, &dev).unwrap();
        let image = Tensor::ones((1, 2, 4, 5), DType::F32, &dev).unwrap();
        assert!(super::cat_channels(&[&image, &other_size]).is_err());
    }

    /// Shapes with a pixel count that ends a task mid-image, one channel, and
    /// more channels than one sweep takes; a strided input is made contiguous.
    #[test]
    fn channels_last_is_candles_permute() {
        let dev = Device::Cpu;
        for dtype in [DType::F32, DType::F64] {
            for (b, c, h, w) in [
                (1, 128, 16, 32),
                (2, 33, 7, 41),
                (3, 1, 5, 3),
                (2, 70, 1, 300),
            ] {
                let x = Tensor::randn(0f32, 1.0, (b, c, h, w), &dev)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap();
                let want = x.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
                let got = super::channels_last(&x).unwrap();
                assert_eq!(got.dims(), want.dims());
                assert_eq!(values(&got), values(&want), "{dtype:?} {:?}", x.dims());
            }
            let x = Tensor::randn(0f32, 1.0, (2, 5, 9, 4), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap()
                .transpose(2, 3)
                .unwrap();
            let want = x.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
            assert_eq!(values(&super::channels_last(&x).unwrap()), values(&want));
        }
    }

    /// Written over their input, bias + GELU and LeakyReLU still give the
    /// candle ops' bits, and so does the GELU that makes a new tensor.
    #[test]
    fn in_place_ops_match_candle() {
        let dev = Device::Cpu;
        for dtype in [DType::F32, DType::F64] {
            let x = Tensor::randn(0f32, 2.0, (70, 9), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let bias = Tensor::randn(0f32, 1.0, 9, &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            for gelu in [false, true] {
                let sum = x.broadcast_add(&bias).unwrap();
                let want = if gelu { sum.gelu_erf().unwrap() } else { sum };
                let got = super::bias_add(x.copy().unwrap(), &bias, gelu).unwrap();
                assert_eq!(values(&got), values(&want), "{dtype:?} gelu {gelu}");
            }
            let want = candle_nn::ops::leaky_relu(&x, 0.01).unwrap();
            let got = super::leaky_relu(x.copy().unwrap(), 0.01).unwrap();
            assert_eq!(values(&got), values(&want), "{dtype:?} leaky_relu");
            let got = super::gelu_erf(&x).unwrap();
            assert_eq!(
                values(&got),
                values(&x.gelu_erf().unwrap()),
                "{dtype:?} gelu_erf"
            );
        }
    }
}
