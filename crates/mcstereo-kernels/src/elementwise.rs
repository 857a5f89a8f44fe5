//! Element-wise ops of the network, run on rayon instead of candle's CPU
//! element-wise pool.
//!
//! candle splits large element-wise ops over a pool of its own whose threads
//! spin for a while after every op, fighting the rayon kernels for the cores,
//! and whose size can only be set through environment variables. These versions
//! run on the rayon pool the caller runs in (the model's pool, see
//! `mcstereo::MCStereo::with_threads`), so the thread
//! count is the model's. Each computes every element with the same arithmetic
//! as the candle ops it replaces (the same `UnaryOpT` functions, the same
//! order), so results are bit-identical; each `*_reference` is that candle
//! version, which other devices, dtypes and shapes fall back to. Only the
//! GELU has code per tier (it takes the tier as an argument); every tier gives
//! the same bits.

use std::mem::MaybeUninit;

use candle_core::op::{Relu, Tanh, UnaryOpT};
use candle_core::{bail, CpuStorage, InplaceOp1, Layout, Result, Tensor, WithDType};
use rayon::prelude::*;

use super::float::{build, build_written, Float, CHUNK};
use super::isa::Tier;
use super::{gelu_fn, route, with_cpu_slices, Route, Takes};

fn unary_typed<T: Float, O: UnaryOpT>(x: &Tensor) -> Result<Tensor> {
    with_cpu_slices([x], "unary", |[xs]: [&[T]; 1]| {
        // SAFETY: the loop writes each element of `out`, as `xs` holds as many.
        unsafe {
            build_written(x.shape().clone(), CHUNK, |at, out| {
                let xs = &xs[at..at + out.len()];
                for (o, &x) in out.iter_mut().zip(xs) {
                    o.write(T::unary::<O>(x));
                }
            })
        }
    })?
}

/// `x.unary_op::<O>()`, parallel; `fallback` is the candle op.
fn unary<O: UnaryOpT>(x: &Tensor, fallback: fn(&Tensor) -> Result<Tensor>) -> Result<Tensor> {
    by_float!(&[x], |T| unary_typed::<T, O>(x), fallback(x))
}

/// `x.relu()`.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    unary::<Relu>(x, Tensor::relu)
}

/// `x.tanh()`.
pub fn tanh(x: &Tensor) -> Result<Tensor> {
    unary::<Tanh>(x, Tensor::tanh)
}

/// `x.gelu_erf()`, with the GELU pass of `tier`.
pub fn gelu_erf(x: &Tensor, tier: Tier) -> Result<Tensor> {
    by_float!(&[x], |T| gelu_typed::<T>(x, tier), x.gelu_erf())
}

/// [`gelu_erf`] on the CPU: each chunk copied, then the tier's GELU pass over it.
fn gelu_typed<T: Float>(x: &Tensor, tier: Tier) -> Result<Tensor> {
    let gelu = gelu_fn::<T>(tier);
    with_cpu_slices([x], "gelu_erf", |[xs]: [&[T]; 1]| {
        build(x.shape().clone(), CHUNK, |at, out| {
            out.copy_from_slice(&xs[at..at + out.len()]);
            // SAFETY: picked for `tier`, which this CPU runs.
            unsafe { gelu(out) }
        })
    })?
}

fn zip_typed<T: Float>(a: &Tensor, b: &Tensor, f: impl Fn(T, T) -> T + Sync) -> Result<Tensor> {
    with_cpu_slices([a, b], "zip", |[xa, xb]: [&[T]; 2]| {
        // SAFETY: the loop writes each element of `out`.
        unsafe {
            build_written(a.shape().clone(), CHUNK, |at, out| {
                for (i, o) in out.iter_mut().enumerate() {
                    o.write(f(xa[at + i], xb[at + i]));
                }
            })
        }
    })?
}

/// `a + b` for tensors of one shape (others go to candle, which refuses them).
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    if a.dims() != b.dims() {
        return a + b;
    }
    by_float!(&[a, b], |T| zip_typed::<T>(a, b, |x, y| x + y), a + b)
}

/// `relu(a + b)` for tensors of one shape (the residual blocks' output).
pub fn add_relu(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let reference = || (a + b)?.relu();
    if a.dims() != b.dims() {
        return reference();
    }
    by_float!(
        &[a, b],
        |T| zip_typed::<T>(a, b, |x, y| (x + y).max(T::from_f64(0.0))),
        reference()
    )
}

/// `leaky_relu(x, slope)` as candle-nn computes it: `max(x, 0) + min(x, 0) * slope`,
/// written over `x` (see `in_place`).
pub fn leaky_relu(x: Tensor, slope: f64) -> Result<Tensor> {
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

/// Rows of `x` (..., C) plus `bias` (C), optionally through exact GELU on the
/// pass of `tier`: the bias of a `Linear` fused with its activation, written
/// over `x` (see `in_place`).
pub fn bias_add(x: Tensor, bias: &Tensor, gelu: bool, tier: Tier) -> Result<Tensor> {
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
        |xs: &mut [f32]| add_bias_rows(xs, bias, gelu.then_some(tier)),
        |xs: &mut [f64]| add_bias_rows(xs, bias, gelu.then_some(tier)),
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

/// Adds `bias` to every row of `xs`, then with `gelu` runs that tier's GELU.
fn add_bias_rows<T: Float>(xs: &mut [T], bias: &Tensor, gelu: Option<Tier>) -> Result<()> {
    let c = bias.elem_count();
    let rows_per_task = (CHUNK / c).max(1);
    let gelu_rows = gelu.map(gelu_fn::<T>);
    with_cpu_slices([bias], "bias_add", |[b]: [&[T]; 1]| {
        xs.par_chunks_mut(rows_per_task * c).for_each(|rows| {
            for (v, &bv) in rows.iter_mut().zip(b.iter().cycle()) {
                *v += bv;
            }
            if let Some(gelu_rows) = gelu_rows {
                // SAFETY: picked for the tier given to `bias_add`, which this CPU runs.
                unsafe { gelu_rows(rows) };
            }
        });
    })
}

/// `x * scale + shift` per channel of an NCHW tensor (a folded BatchNorm),
/// `scale` and `shift` holding C values; with `relu`, followed by ReLU.
pub fn channel_affine(x: &Tensor, scale: &Tensor, shift: &Tensor, relu: bool) -> Result<Tensor> {
    let fallback = || channel_affine_reference(x, scale, shift, relu);
    let Ok((_, c, h, w)) = x.dims4() else {
        return fallback();
    };
    if scale.elem_count() != c || shift.elem_count() != c || h * w == 0 {
        return fallback();
    }
    by_float!(
        &[x, scale, shift],
        |T| channel_affine_typed::<T>(x, scale, shift, relu),
        fallback()
    )
}

/// [`channel_affine`] with candle ops.
pub fn channel_affine_reference(
    x: &Tensor,
    scale: &Tensor,
    shift: &Tensor,
    relu: bool,
) -> Result<Tensor> {
    let y = x
        .broadcast_mul(&scale.reshape((1, (), 1, 1))?)?
        .broadcast_add(&shift.reshape((1, (), 1, 1))?)?;
    if relu {
        y.relu()
    } else {
        Ok(y)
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
    let inputs = [x, scale, shift];
    with_cpu_slices(inputs, "channel_affine", |[xs, s, t]: [&[T]; 3]| {
        build(x.shape().clone(), plane, |at, out| {
            let ch = (at / plane) % c;
            for (o, &v) in out.iter_mut().zip(&xs[at..]) {
                let y = v * s[ch] + t[ch];
                *o = if relu { y.max(T::zero()) } else { y };
            }
        })
    })?
}

/// `x + bias` per channel of an NCHW tensor (a convolution's bias), `bias` (C).
pub fn channel_bias(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let fallback = || channel_bias_reference(x, bias);
    let Ok((_, c, h, w)) = x.dims4() else {
        return fallback();
    };
    if bias.elem_count() != c || h * w == 0 {
        return fallback();
    }
    by_float!(&[x, bias], |T| channel_bias_typed::<T>(x, bias), fallback())
}

/// [`channel_bias`] with candle ops.
pub fn channel_bias_reference(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    x.broadcast_add(&bias.reshape((1, (), 1, 1))?)
}

fn channel_bias_typed<T: Float>(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (_, c, h, w) = x.dims4()?;
    let plane = h * w;
    with_cpu_slices([x, bias], "channel_bias", |[xs, bs]: [&[T]; 2]| {
        build(x.shape().clone(), plane, |at, out| {
            let b = bs[(at / plane) % c];
            for (o, &v) in out.iter_mut().zip(&xs[at..]) {
                *o = v + b;
            }
        })
    })?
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
    let fallback = || layer_scale_residual_reference(y, bias, gamma, x);
    if y.dims() != [b * h * w, c] || h * w == 0 {
        return fallback();
    }
    by_float!(
        &[y, bias, gamma, x],
        |T| layer_scale_residual_typed::<T>(y, bias, gamma, x),
        fallback()
    )
}

/// [`layer_scale_residual`] with candle ops.
pub fn layer_scale_residual_reference(
    y: &Tensor,
    bias: &Tensor,
    gamma: &Tensor,
    x: &Tensor,
) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    y.broadcast_add(bias)?
        .broadcast_mul(gamma)?
        .reshape((b, h, w, c))?
        .permute((0, 3, 1, 2))?
        + x
}

fn layer_scale_residual_typed<T: Float>(
    y: &Tensor,
    bias: &Tensor,
    gamma: &Tensor,
    x: &Tensor,
) -> Result<Tensor> {
    let (_, c, h, w) = x.dims4()?;
    let plane = h * w;
    // A task writes the planes of a group of channels that share a cache line
    // of each row of `y`, so each line is read once. One plane per task read
    // each line once per channel, from memory at 384x1248, where the rows are
    // 30 MiB (f64).
    const PIXELS_PER_TILE: usize = 256;
    let group = gcd(c, 64 / std::mem::size_of::<T>());
    let inputs = [bias, gamma, y, x];
    with_cpu_slices(
        inputs,
        "layer_scale_residual",
        |[bs, gs, ys, xs]: [&[T]; 4]| {
            let fill = |at: usize, out: &mut [MaybeUninit<T>]| {
                let (img, ch0) = (at / (c * plane), (at / plane) % c);
                let rows = &ys[img * plane * c..(img + 1) * plane * c];
                // A tile's lines of `y` stay in cache while the group's planes read them.
                for p0 in (0..plane).step_by(PIXELS_PER_TILE) {
                    let tile = p0..(p0 + PIXELS_PER_TILE).min(plane);
                    for (g, ch) in (ch0..ch0 + group).enumerate() {
                        let (o, x) = (&mut out[g * plane..], &xs[at + g * plane..]);
                        for p in tile.clone() {
                            o[p].write((rows[p * c + ch] + bs[ch]) * gs[ch] + x[p]);
                        }
                    }
                }
            };
            // SAFETY: a chunk is `group` whole planes; the tiles cover a plane,
            // so `fill` writes each pixel of each of them.
            unsafe { build_written(x.shape().clone(), group * plane, fill) }
        },
    )?
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// `x.unsqueeze(2) + offsets` for `x` (B, K, H, W) and `offsets` (J): each
/// plane of `x` shifted by every offset, (B, K, J, H, W).
pub fn plane_offsets(x: &Tensor, offsets: &Tensor) -> Result<Tensor> {
    let (b, k, h, w) = x.dims4()?;
    let j = offsets.elem_count();
    let fallback = || plane_offsets_reference(x, offsets);
    if h * w == 0 || j == 0 {
        return fallback();
    }
    by_float!(
        &[x, offsets],
        |T| plane_offsets_typed::<T>(x, offsets, (b, k, j, h, w)),
        fallback()
    )
}

/// [`plane_offsets`] with candle ops.
pub fn plane_offsets_reference(x: &Tensor, offsets: &Tensor) -> Result<Tensor> {
    let (b, k, h, w) = x.dims4()?;
    let j = offsets.elem_count();
    x.reshape((b, k, 1, h, w))?
        .broadcast_add(&offsets.reshape((1, 1, j, 1, 1))?)
}

fn plane_offsets_typed<T: Float>(
    x: &Tensor,
    offsets: &Tensor,
    shape: (usize, usize, usize, usize, usize),
) -> Result<Tensor> {
    let (_, _, j, h, w) = shape;
    let plane = h * w;
    with_cpu_slices([x, offsets], "plane_offsets", |[xs, off]: [&[T]; 2]| {
        build(shape, plane, |at, out| {
            let (src, shift) = (at / (j * plane), off[(at / plane) % j]);
            for (o, &v) in out.iter_mut().zip(&xs[src * plane..]) {
                *o = v + shift;
            }
        })
    })?
}

#[cfg(test)]
mod tests;
