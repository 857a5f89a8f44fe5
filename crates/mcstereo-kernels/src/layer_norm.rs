//! LayerNorm over the channels, in the two layouts the ConvNeXt backbone uses,
//! with candle's arithmetic (the same constants and summation order), so the
//! results are bit-identical to [`layer_norm_reference`].

use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::float::{build, build_written, Float, CHUNK};
use super::with_cpu_slices;

/// LayerNorm over the channels of `x`: the last dim of a (..., C) tensor
/// (`channels_last`, the ConvNeXt blocks) or dim 1 of an NCHW tensor (the stem
/// and the downsample), with `weight` and `bias` of C values. `unbiased`
/// divides the variance by C - 1. Shapes, devices and dtypes the CPU code does
/// not take go to [`layer_norm_reference`].
pub fn layer_norm(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    unbiased: bool,
    channels_last: bool,
) -> Result<Tensor> {
    let fallback = || layer_norm_reference(x, weight, bias, eps, unbiased, channels_last);
    let c = weight.elem_count();
    let dim = if channels_last {
        x.rank().saturating_sub(1)
    } else {
        1
    };
    let shape_ok = x.rank() >= 2 && x.dims()[dim] == c && bias.elem_count() == c;
    if c < 2 || !shape_ok || (!channels_last && x.rank() != 4) {
        return fallback();
    }
    let stats = NormStats::new(c, eps, unbiased);
    by_float!(
        &[x, weight, bias],
        |T| match channels_last {
            true => norm_last::<T>(x, weight, bias, stats.typed()),
            false => norm_nchw::<T>(x, weight, bias, stats.typed()),
        },
        fallback()
    )
}

/// [`layer_norm`] with candle ops: mean, centred squares, their sum over the
/// divisor, then scale and shift.
pub fn layer_norm_reference(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    unbiased: bool,
    channels_last: bool,
) -> Result<Tensor> {
    let dim = if channels_last {
        x.rank().saturating_sub(1)
    } else {
        1
    };
    let c = x.dim(dim)?;
    let divisor = if unbiased { c.saturating_sub(1) } else { c } as f64;
    let mut along = vec![1; x.rank()];
    along[dim] = c;
    let centred = x.broadcast_sub(&x.mean_keepdim(dim)?)?;
    let var = (centred.sqr()?.sum_keepdim(dim)? / divisor)?;
    let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?;
    normed
        .broadcast_mul(&weight.reshape(along.as_slice())?)?
        .broadcast_add(&bias.reshape(along.as_slice())?)
}

fn norm_last<T: Float>(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stats: NormStats<T>,
) -> Result<Tensor> {
    let c = weight.elem_count();
    let rows_per_task = (CHUNK / c).max(1);
    let inputs = [x, weight, bias];
    with_cpu_slices(inputs, "layer_norm", |[xs, ws, bs]: [&[T]; 3]| {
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
    })?
}

fn norm_nchw<T: Float>(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stats: NormStats<T>,
) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let plane = h * w;
    let inputs = [x, weight, bias];
    with_cpu_slices(inputs, "layer_norm", |[xs, ws, bs]: [&[T]; 3]| {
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
        // SAFETY: a chunk is one plane, and the loop writes each of its pixels.
        unsafe {
            build_written(x.shape().clone(), plane, |at, out| {
                let (img, ch) = (at / (c * plane), (at / plane) % c);
                let px = &pixels[img * plane..(img + 1) * plane];
                for ((o, &v), &(mean, std)) in out.iter_mut().zip(&xs[at..]).zip(px) {
                    o.write((v - mean) / std * ws[ch] + bs[ch]);
                }
            })
        }
    })?
}

/// The constants of candle's LayerNorm arithmetic: `mean_keepdim` multiplies
/// by 1/C, `/ divisor` by 1/divisor, `+ eps` is an affine op (x * 1 + eps).
#[derive(Clone, Copy)]
struct NormStats<T> {
    inv_c: T,
    inv_divisor: T,
    eps: T,
}

impl NormStats<f64> {
    fn new(c: usize, eps: f64, unbiased: bool) -> Self {
        let divisor = if unbiased { c - 1 } else { c } as f64;
        NormStats {
            inv_c: 1.0 / c as f64,
            inv_divisor: 1.0 / divisor,
            eps,
        }
    }

    /// The constants rounded once to `T`.
    fn typed<T: Float>(self) -> NormStats<T> {
        NormStats {
            inv_c: T::from_f64(self.inv_c),
            inv_divisor: T::from_f64(self.inv_divisor),
            eps: T::from_f64(self.eps),
        }
    }
}

impl<T: Float> NormStats<T> {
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

#[cfg(test)]
mod tests {
    use candle_core::DType;

    use super::{layer_norm, layer_norm_reference};
    use crate::testing::{random_tensor, values, Rng};

    /// Both layouts, both variances, both float types, and a strided input,
    /// bit for bit against the candle ops.
    #[test]
    fn layer_norm_is_the_candle_layer_norm() {
        let mut rng = Rng::new(3);
        for dtype in [DType::F32, DType::F64] {
            for (shape, channels_last) in [
                (vec![2, 7, 5, 3], false),
                (vec![1, 130, 3, 9], false),
                (vec![40, 9], true),
                (vec![2, 3, 5, 128], true),
            ] {
                let c = if channels_last {
                    shape[shape.len() - 1]
                } else {
                    shape[1]
                };
                let x = random_tensor(&mut rng, shape.as_slice(), 2.0, dtype);
                let (w, b) = (
                    random_tensor(&mut rng, &[c], 2.0, dtype),
                    random_tensor(&mut rng, &[c], 2.0, dtype),
                );
                let strided = match channels_last {
                    true => x.t().unwrap().contiguous().unwrap().t().unwrap(),
                    false => x
                        .transpose(2, 3)
                        .unwrap()
                        .contiguous()
                        .unwrap()
                        .transpose(2, 3)
                        .unwrap(),
                };
                assert!(!strided.is_contiguous());
                for unbiased in [false, true] {
                    let want =
                        layer_norm_reference(&x, &w, &b, 1e-6, unbiased, channels_last).unwrap();
                    for input in [&x, &strided] {
                        let got = layer_norm(input, &w, &b, 1e-6, unbiased, channels_last).unwrap();
                        assert_eq!(got.dims(), x.dims());
                        assert_eq!(
                            values(&got),
                            values(&want),
                            "{dtype:?} {shape:?} channels_last {channels_last} unbiased {unbiased}"
                        );
                    }
                }
            }
        }
    }

    /// One channel has no CPU code (the unbiased variance would divide by 0):
    /// it goes to candle and gives its result.
    #[test]
    fn one_channel_goes_to_candle() {
        let mut rng = Rng::new(4);
        let x = random_tensor(&mut rng, &[1, 1, 2, 3], 2.0, DType::F32);
        let (w, b) = (
            random_tensor(&mut rng, &[1], 2.0, DType::F32),
            random_tensor(&mut rng, &[1], 2.0, DType::F32),
        );
        let got = layer_norm(&x, &w, &b, 1e-6, false, false).unwrap();
        let want = layer_norm_reference(&x, &w, &b, 1e-6, false, false).unwrap();
        assert_eq!(values(&got), values(&want));
    }
}
