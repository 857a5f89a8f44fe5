//! The softmax over the channels of a cost volume and the expectation under
//! it, per pixel, with candle-nn's arithmetic (bit-identical to the
//! `*_reference` candle ops). The channels of a pixel are strided in NCHW, so
//! each task gathers an image row's columns, works on them, and scatters them
//! back.

use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::float::{build_written, Float};
use super::with_cpu_slices;

/// `softmax(x, 1)` of an NCHW tensor, as candle-nn computes it: per pixel the
/// channel max, `exp(x - max)`, their sum in channel order, and the quotient.
pub fn softmax_channels(x: &Tensor) -> Result<Tensor> {
    let non_empty = matches!(x.dims4(), Ok((_, c, h, w)) if c * h * w > 0);
    if !non_empty {
        return softmax_channels_reference(x);
    }
    by_float!(
        &[x],
        |T| per_pixel::<T>(x, softmax_pixel),
        softmax_channels_reference(x)
    )
}

/// [`softmax_channels`] with candle-nn.
pub fn softmax_channels_reference(x: &Tensor) -> Result<Tensor> {
    candle_nn::ops::softmax(x, 1)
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
    with_cpu_slices([x], "softmax_channels", |[xs]: [&[T]; 1]| {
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
        // SAFETY: a chunk is one image row of one channel, copied whole.
        unsafe {
            build_written(x.shape().clone(), w, |at, out| {
                let (img, ch, y) = (at / (c * plane), (at / plane) % c, (at % plane) / w);
                out.write_copy_of_slice(&rows[img * h + y][ch * w..(ch + 1) * w]);
            })
        }
    })?
}

/// `(prob * samples).sum_keepdim(1)` for NCHW tensors of one shape: the
/// expected value per pixel, summed in channel order as candle does.
pub fn expectation(prob: &Tensor, samples: &Tensor) -> Result<Tensor> {
    let fallback = || expectation_reference(prob, samples);
    let Ok((b, c, h, w)) = prob.dims4() else {
        return fallback();
    };
    if prob.dims() != samples.dims() || h * w == 0 {
        return fallback();
    }
    by_float!(
        &[prob, samples],
        |T| expectation_typed::<T>(prob, samples, (b, c, h, w)),
        fallback()
    )
}

/// [`expectation`] with candle ops.
pub fn expectation_reference(prob: &Tensor, samples: &Tensor) -> Result<Tensor> {
    (prob * samples)?.sum_keepdim(1)
}

fn expectation_typed<T: Float>(
    prob: &Tensor,
    samples: &Tensor,
    (b, c, h, w): (usize, usize, usize, usize),
) -> Result<Tensor> {
    let plane = h * w;
    with_cpu_slices([prob, samples], "expectation", |[ps, ss]: [&[T]; 2]| {
        // One image row per task.
        // SAFETY: the loop writes each element of the chunk.
        unsafe {
            build_written((b, 1, h, w), w, |at, out| {
                let (img, offset) = (at / plane, at % plane);
                let base = img * c * plane + offset;
                for (i, o) in out.iter_mut().enumerate() {
                    o.write((0..c).fold(T::zero(), |s, ch| {
                        let k = base + ch * plane + i;
                        s + ps[k] * ss[k]
                    }));
                }
            })
        }
    })?
}

#[cfg(test)]
mod tests {
    use candle_core::DType;

    use super::*;
    use crate::testing::{random_tensor, values, Rng};

    /// Contiguous and strided inputs of both float types, one channel and many.
    #[test]
    fn softmax_and_expectation_are_the_candle_ops() {
        let mut rng = Rng::new(5);
        for dtype in [DType::F32, DType::F64] {
            for shape in [(1, 1, 3, 4), (2, 9, 5, 7), (1, 48, 6, 33)] {
                let x = random_tensor(&mut rng, shape, 8.0, dtype);
                let strided = x
                    .transpose(2, 3)
                    .unwrap()
                    .contiguous()
                    .unwrap()
                    .transpose(2, 3)
                    .unwrap();
                assert!(!strided.is_contiguous());
                let want = softmax_channels_reference(&x).unwrap();
                for input in [&x, &strided] {
                    let got = softmax_channels(input).unwrap();
                    assert_eq!(values(&got), values(&want), "softmax {dtype:?} {shape:?}");
                }
                let samples = random_tensor(&mut rng, shape, 8.0, dtype);
                let want = expectation_reference(&want, &samples).unwrap();
                let got = expectation(&softmax_channels(&strided).unwrap(), &samples).unwrap();
                assert_eq!(got.dims(), [shape.0, 1, shape.2, shape.3]);
                assert_eq!(
                    values(&got),
                    values(&want),
                    "expectation {dtype:?} {shape:?}"
                );
            }
        }
    }
}
