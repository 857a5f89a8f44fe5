//! The convolutions that are not 3x3 stride-1 (those are Winograd's, in f32
//! and f64): the ConvNeXt stems and downsamples, cnet's stride-2
//! convolutions, the motion encoder's 7x7 and the 1x1 ones.
//!
//! candle's CPU conv2d first copies the input to NHWC on one thread, then
//! builds each im2col tile element by element, one tap row after another per
//! pixel: building the tiles took longer than the GEMMs that use them, and the
//! NHWC copy of fnet's `conv1` input (then an im2col convolution) sat at the
//! memory peak. This version builds the same tiles straight from the NCHW
//! rows and multiplies them by the same GEMM (candle's, with the same
//! shapes), so it gives candle's bits.

use std::mem::MaybeUninit;

use candle_core::{Result, Tensor, WithDType};
use rayon::prelude::*;

use super::{route, with_cpu_slices, Route, SendPtr, Takes};

/// Output pixels per GEMM: candle's tile size. The GEMM's blocking, and so
/// the order of its sums, depends on its shape; the same tiles give the same bits.
const TILE: usize = 512;

/// `F.conv2d(x, weight, stride=stride, padding=padding)` for a square kernel
/// (1x1 kernels with a stride or padding, other devices and dtypes go to candle), with
/// the weight laid out once, when the model loads, as the GEMM's rows of
/// (ky, kx, c) taps, candle's im2col order. Rearranged at every call, it was a
/// strided copy on one thread: 4.7 MiB in f64 for fnet's `conv1`, per image.
#[derive(Debug, Clone)]
pub struct Im2colConv {
    weight: Tensor,
    /// (Cout, taps); `None` for the kernels that candle runs.
    rows: Option<Tensor>,
    stride: usize,
    padding: usize,
}

impl Im2colConv {
    pub fn new(weight: Tensor, stride: usize, padding: usize) -> Result<Self> {
        let (c_out, c_in, kh, kw) = weight.dims4()?;
        let pointwise = kh == 1 && kw == 1 && stride == 1 && padding == 0;
        let rows = if kh == kw && (kh >= 2 && stride > 0 || pointwise) {
            Some(
                weight
                    .permute((0, 2, 3, 1))?
                    .contiguous()?
                    .reshape((c_out, kh * kw * c_in))?,
            )
        } else {
            None
        };
        Ok(Self {
            weight,
            rows,
            stride,
            padding,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, h, w) = x.dims4()?;
        let (c_out, wc, k, _) = self.weight.dims4()?;
        let (stride, padding) = (self.stride, self.padding);
        let reference = || conv2d_reference(x, &self.weight, stride, padding);
        let route = route(&[x, &self.weight], Takes::F32OrF64);
        let fits = h + 2 * padding >= k && w + 2 * padding >= k;
        let Some(rows) = self
            .rows
            .as_ref()
            .filter(|_| route != Route::Reference && wc == c_in && fits)
        else {
            return reference();
        };
        let geo = Geometry::new(c_in, h, w, k, stride, padding);
        if b * c_out * geo.out_h * geo.out_w == 0 {
            return reference();
        }
        let x = x.contiguous()?;
        if k == 1 {
            return pointwise(&x, rows);
        }
        let out = match route {
            Route::F64 => convolve::<f64>(&x, rows, &geo, b)?,
            _ => convolve::<f32>(&x, rows, &geo, b)?,
        };
        out.reshape((b, c_out, geo.out_h, geo.out_w))
    }
}

/// [`Im2colConv`] for a weight used once.
pub fn conv2d(x: &Tensor, weight: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    Im2colConv::new(weight.clone(), stride, padding)?.forward(x)
}

/// Candle-ops version of [`conv2d`].
pub fn conv2d_reference(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    padding: usize,
) -> Result<Tensor> {
    x.conv2d(weight, padding, stride, 1, 1)
}

/// The sizes of one convolution.
struct Geometry {
    c_in: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    padding: usize,
    out_h: usize,
    out_w: usize,
}

impl Geometry {
    fn new(c_in: usize, h: usize, w: usize, k: usize, stride: usize, padding: usize) -> Self {
        let out = |n: usize| (n + 2 * padding - k) / stride + 1;
        Self {
            c_in,
            h,
            w,
            k,
            stride,
            padding,
            out_h: out(h),
            out_w: out(w),
        }
    }

    /// Taps per output pixel: the GEMM's inner dimension.
    fn taps(&self) -> usize {
        self.c_in * self.k * self.k
    }

    /// The input index of output index `o` at tap `t`, if inside `0..n`.
    fn input_index(&self, o: usize, t: usize, n: usize) -> Option<usize> {
        let i = (o * self.stride + t).checked_sub(self.padding)?;
        (i < n).then_some(i)
    }
}

/// (B, Cout, out_h * out_w) from the contiguous input and the (Cout, taps)
/// weight rows, one GEMM per tile of output pixels, tiles in parallel.
fn convolve<T: WithDType>(x: &Tensor, rows: &Tensor, geo: &Geometry, b: usize) -> Result<Tensor> {
    let c_out = rows.dim(0)?;
    let pixels = geo.out_h * geo.out_w;
    let tiles = pixels.div_ceil(TILE);
    // Not zeroed: the tiles write every element.
    let n = b * c_out * pixels;
    let mut out = Vec::<T>::with_capacity(n);
    let dst = SendPtr(out.as_mut_ptr());
    with_cpu_slices([x], "conv2d", |[src]: [&[T]; 1]| {
        let image = geo.c_in * geo.h * geo.w;
        (0..b * tiles).into_par_iter().try_for_each(|job| {
            let (bi, start) = (job / tiles, job % tiles * TILE);
            let len = TILE.min(pixels - start);
            let cols = im2col_tile(&src[bi * image..][..image], geo, start, len);
            let cols = Tensor::from_vec(cols, (geo.taps(), len), x.device())?;
            let product = super::matmul(rows, &cols)?;
            with_cpu_slices([&product], "conv2d", |[p]: [&[T]; 1]| {
                for (o, row) in p.chunks_exact(len).enumerate() {
                    let at = (bi * c_out + o) * pixels + start;
                    // SAFETY: `at..at + len` lies inside `out`'s capacity (o < Cout,
                    // start + len <= pixels), and each (image, tile) job
                    // writes only its own pixels of each channel.
                    unsafe { std::ptr::copy_nonoverlapping(row.as_ptr(), dst.ptr().add(at), len) };
                }
            })
        })
    })??;
    // SAFETY: the capacity is n, and the jobs, which all succeeded, wrote the
    // `len` pixels of every channel of every (image, tile): all n elements.
    unsafe { out.set_len(n) };
    Tensor::from_vec(out, (b, c_out, pixels), x.device())
}

/// A 1x1 convolution (stride 1, no padding) of the contiguous `x`: each image's
/// (Cin, H W) planes times the (Cout, Cin) weight rows, the product candle's
/// `conv2d_1x1` computes (so its bits), without its copies of the input and
/// output element by element on one thread per image (3 % of the update
/// blocks' samples at 480x640 for the motion encoder's `convc1`).
fn pointwise(x: &Tensor, rows: &Tensor) -> Result<Tensor> {
    let (b, c_in, h, w) = x.dims4()?;
    let images = (0..b)
        .map(|bi| super::matmul(rows, &x.get(bi)?.reshape((c_in, h * w))?))
        .collect::<Result<Vec<_>>>()?;
    let out = match images.as_slice() {
        [one] => one.clone(),
        _ => Tensor::stack(&images, 0)?,
    };
    out.reshape((b, rows.dim(0)?, h, w))
}

/// The (taps, len) im2col matrix of output pixels `start..start + len` of one
/// image: row (ky * k + kx) * Cin + c holds input channel c at tap (ky, kx),
/// zero where the tap falls in the padding.
fn im2col_tile<T: WithDType>(image: &[T], geo: &Geometry, start: usize, len: usize) -> Vec<T> {
    let mut cols = Vec::with_capacity(geo.taps() * len);
    let plane = geo.h * geo.w;
    let mut rows = cols.spare_capacity_mut()[..geo.taps() * len].chunks_exact_mut(len);
    for ky in 0..geo.k {
        for kx in 0..geo.k {
            for c in 0..geo.c_in {
                let row = rows.next().expect("one row per tap");
                fill_row(row, &image[c * plane..][..plane], geo, (ky, kx), start);
            }
        }
    }
    // SAFETY: the capacity is taps * len, and the loop gave each of the taps
    // rows of `len` elements to `fill_row`, which writes every element.
    unsafe { cols.set_len(geo.taps() * len) };
    cols
}

/// One im2col row: the input plane at tap `(ky, kx)` for the output pixels
/// from `start` on, one output row's run at a time. Writes every element.
fn fill_row<T: WithDType>(
    row: &mut [MaybeUninit<T>],
    plane: &[T],
    geo: &Geometry,
    (ky, kx): (usize, usize),
    start: usize,
) {
    let mut done = 0;
    while done < row.len() {
        let (oy, ox0) = ((start + done) / geo.out_w, (start + done) % geo.out_w);
        let run = (geo.out_w - ox0).min(row.len() - done);
        let seg = &mut row[done..done + run];
        match geo.input_index(oy, ky, geo.h) {
            None => seg.fill(MaybeUninit::new(T::zero())),
            Some(iy) => {
                let line = &plane[iy * geo.w..][..geo.w];
                for (o, ox) in seg.iter_mut().zip(ox0..) {
                    let v = geo
                        .input_index(ox, kx, geo.w)
                        .map_or(T::zero(), |ix| line[ix]);
                    o.write(v);
                }
            }
        }
        done += run;
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor};

    use super::*;

    fn bits(t: &Tensor) -> Vec<u64> {
        let v = t.flatten_all().unwrap().to_dtype(DType::F64).unwrap();
        v.to_vec1::<f64>()
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect()
    }

    /// The network's shapes (stem 4x4/4, downsample 2x2/2, fnet's 3x3 conv1,
    /// cnet's 3x3/2 with padding, the update blocks' 1x1), odd sizes whose tiles end mid-row, more
    /// than one tile and image, a strided input: candle's bits in f32 and f64.
    #[test]
    fn gives_candles_bits() {
        let dev = Device::Cpu;
        let cases = [
            ((1, 3, 16, 24), (8, 4), 4, 0),
            ((2, 6, 10, 14), (5, 2), 2, 0),
            ((1, 7, 23, 29), (4, 3), 1, 1),
            ((2, 5, 15, 17), (6, 3), 2, 1),
            ((1, 4, 9, 9), (3, 5), 1, 2),
            ((2, 150, 7, 9), (32, 1), 1, 0),
            ((1, 6, 5, 8), (144, 1), 1, 0),
        ];
        for dtype in [DType::F32, DType::F64] {
            for ((b, c, h, w), (c_out, k), stride, padding) in cases {
                let x = Tensor::randn(0f64, 1.0, (b, c, h, w), &dev).unwrap();
                let x = x.to_dtype(dtype).unwrap();
                let wt = Tensor::randn(0f64, 0.5, (c_out, c, k, k), &dev).unwrap();
                let wt = wt.to_dtype(dtype).unwrap();
                let got = conv2d(&x, &wt, stride, padding).unwrap();
                let want = conv2d_reference(&x, &wt, stride, padding).unwrap();
                let case = format!("{dtype:?} {:?} k{k} s{stride} p{padding}", x.dims());
                assert_eq!(got.dims(), want.dims(), "{case}");
                assert_eq!(bits(&got), bits(&want), "{case}");
            }
        }
        let x = Tensor::randn(0f32, 1.0, (1, 3, 12, 20), &dev).unwrap();
        let strided = x.transpose(2, 3).unwrap();
        let wt = Tensor::randn(0f32, 1.0, (4, 3, 3, 3), &dev).unwrap();
        let got = conv2d(&strided, &wt, 1, 1).unwrap();
        assert_eq!(
            bits(&got),
            bits(&conv2d_reference(&strided, &wt, 1, 1).unwrap())
        );
    }

    /// 40x40 outputs are 1600 pixels: three full tiles and a short one.
    #[test]
    fn several_tiles_give_candles_bits() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f64, 1.0, (1, 16, 40, 40), &dev).unwrap();
        let wt = Tensor::randn(0f64, 0.3, (32, 16, 3, 3), &dev).unwrap();
        let got = conv2d(&x, &wt, 1, 1).unwrap();
        assert_eq!(bits(&got), bits(&conv2d_reference(&x, &wt, 1, 1).unwrap()));
    }
}
