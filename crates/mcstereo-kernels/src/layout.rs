//! Layout changes the network makes on every pass, copied in parallel: candle
//! copies strided data on one thread, a serial stretch the other cores wait
//! out.

use std::mem::MaybeUninit;

use candle_core::{Result, Tensor};

use super::float::{build_written, Float};
use super::with_cpu_slice_list;

/// `Tensor::cat(ts, 1)` for NCHW tensors of one batch and image size, copied in
/// parallel: the GRUs concatenate their inputs at every iteration.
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
    by_float!(ts, |T| cat_channels_typed::<T>(ts), reference())
}

fn cat_channels_typed<T: Float>(ts: &[&Tensor]) -> Result<Tensor> {
    let (b, _, h, w) = ts[0].dims4()?;
    let plane = h * w;
    let channels: Vec<usize> = ts.iter().map(|t| t.dims()[1]).collect();
    let total: usize = channels.iter().sum();
    // The (input, channel) each output channel copies.
    let sources: Vec<(usize, usize)> = channels
        .iter()
        .enumerate()
        .flat_map(|(i, &c)| (0..c).map(move |ch| (i, ch)))
        .collect();
    with_cpu_slice_list(ts, "cat_channels", |srcs: &[&[T]]| {
        // SAFETY: each chunk is one plane, which the copy writes whole.
        unsafe {
            build_written((b, total, h, w), plane.max(1), |at, out| {
                let (img, ch) = (at / (total * plane), (at / plane) % total);
                let (i, c) = sources[ch];
                let start = (img * channels[i] + c) * plane;
                out.write_copy_of_slice(&srcs[i][start..start + plane]);
            })
        }
    })?
}

/// `x.permute((0, 2, 3, 1)).contiguous()`: NCHW to (B, H, W, C) rows, copied
/// in parallel. The ConvNeXt blocks turn every output of their depthwise
/// convolution into rows for the MLP.
pub fn channels_last(x: &Tensor) -> Result<Tensor> {
    let reference = || channels_last_reference(x);
    if x.rank() != 4 || x.elem_count() == 0 {
        return reference();
    }
    by_float!(&[x], |T| channels_last_typed::<T>(x), reference())
}

/// [`channels_last`] with candle ops.
pub fn channels_last_reference(x: &Tensor) -> Result<Tensor> {
    x.permute((0, 2, 3, 1))?.contiguous()
}

fn channels_last_typed<T: Float>(x: &Tensor) -> Result<Tensor> {
    // Pixels per task, and channels per sweep over a task's pixels: 32 planes
    // read side by side stay within the hardware prefetchers' reach.
    const PIXELS: usize = 256;
    const CHANNELS: usize = 32;
    let (b, c, h, w) = x.dims4()?;
    let plane = h * w;
    super::with_cpu_slices([x], "channels_last", |[xs]: [&[T]; 1]| {
        let fill = |at: usize, out: &mut [MaybeUninit<T>]| {
            let first = at / c;
            for c0 in (0..c).step_by(CHANNELS) {
                let c1 = (c0 + CHANNELS).min(c);
                for (q, row) in (first..).zip(out.chunks_exact_mut(c)) {
                    let (img, p) = (q / plane, q % plane);
                    let src = &xs[img * c * plane + p..];
                    for (ch, o) in (c0..c1).zip(&mut row[c0..c1]) {
                        o.write(src[ch * plane]);
                    }
                }
            }
        };
        // SAFETY: a chunk is whole rows of `c` channels, and the sweeps of
        // `CHANNELS` cover the channels of each row.
        unsafe { build_written((b, h, w, c), PIXELS * c, fill) }
    })?
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor};

    use crate::testing::{random_tensor, values, Rng};

    /// The parallel copy gives exactly candle's concatenation, for a batch of
    /// two, three inputs, one of them strided (a channel slice of a batch),
    /// and both float types; other shapes go to candle and give its result.
    #[test]
    fn cat_channels_is_candles_cat() {
        let dev = Device::Cpu;
        let mut rng = Rng::new(1);
        for dtype in [DType::F32, DType::F64] {
            let a = random_tensor(&mut rng, (2, 3, 4, 5), 2.0, dtype);
            let wide = random_tensor(&mut rng, (2, 6, 4, 5), 2.0, dtype);
            let strided = wide.narrow(1, 2, 2).unwrap();
            assert!(!strided.is_contiguous());
            let c = random_tensor(&mut rng, (2, 1, 4, 5), 2.0, dtype);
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
        let mut rng = Rng::new(2);
        for dtype in [DType::F32, DType::F64] {
            for shape in [
                (1, 128, 16, 32),
                (2, 33, 7, 41),
                (3, 1, 5, 3),
                (2, 70, 1, 300),
            ] {
                let x = random_tensor(&mut rng, shape, 2.0, dtype);
                let want = super::channels_last_reference(&x).unwrap();
                let got = super::channels_last(&x).unwrap();
                assert_eq!(got.dims(), want.dims());
                assert_eq!(values(&got), values(&want), "{dtype:?} {:?}", x.dims());
            }
            let x = random_tensor(&mut rng, (2, 5, 9, 4), 2.0, dtype)
                .transpose(2, 3)
                .unwrap();
            assert!(!x.is_contiguous());
            let want = super::channels_last_reference(&x).unwrap();
            assert_eq!(values(&super::channels_last(&x).unwrap()), values(&want));
        }
    }
}
