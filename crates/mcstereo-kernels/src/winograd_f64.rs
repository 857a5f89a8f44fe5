//! Winograd F(4x4, 3x3) for the 3x3 / stride 1 / zero-padding 1 convolutions
//! in f64 on the CPU: `fnet`'s `conv1`, 17.7 G multiply-adds per image at
//! 384x1248 as an im2col GEMM, the largest single layer of the exact path.
//!
//! The output is cut into 4x4 tiles, each computed from a 6x6 input patch,
//! with the transforms of [`super::f43`].
//!
//! A tile is `Y = A^T [ sum_ci (G g G^T) ⊙ (B^T d B) ] A`: for each of the 36
//! positions of the transformed domain, one GEMM `M = U (Cout x Cin) · V (Cin x
//! tiles)`, 36 products per 16 outputs instead of 144, a quarter of the
//! multiply-adds. In f32 (`winograd`) this tile has 11x a direct
//! convolution's rounding error; in f64 the same growth leaves the
//! largest error near 2e-14 of the largest output (256 channels, against
//! candle's f64 direct convolution), six orders of magnitude below the float32
//! rounding of the original that the f64 path is there to follow. The GEMMs
//! are the `gemm` crate's, one per position and block of tile rows, blocks in
//! parallel.

use candle_core::{bail, DType, Device, Result, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

use super::f43::{filter_transform, patch_transform, tile_transform, PATCH, POSITIONS, TILE};
use super::matmul::gemm_into;
use super::{with_cpu_slices, zeroed, SendPtr};

/// Tile rows per block: a block's transformed input and products take
/// 2 * 36 * 256 * 156 * 8 bytes = 22 MiB per worker for `conv1` at 384x1248
/// (156 tiles: two rows of 78).
const TILE_ROWS_PER_BLOCK: usize = 2;

/// `F.conv2d(x, weight, bias, padding=1)` for a 3x3 weight, in f64, with the
/// weights transformed once.
#[derive(Debug)]
pub struct Conv3x3F64 {
    /// `G g G^T` for every (out, in) filter: (36, Cout, Cin), row-major.
    transformed: Vec<f64>,
    bias: Option<Vec<f64>>,
    c_in: usize,
    c_out: usize,
}

impl Conv3x3F64 {
    /// `weight` (Cout, Cin, 3, 3) and `bias` (Cout), any float dtype, on any device.
    pub fn new(weight: &Tensor, bias: Option<&Tensor>) -> Result<Self> {
        let (c_out, c_in, kh, kw) = weight.dims4()?;
        if (kh, kw) != (3, 3) {
            bail!(
                "Conv3x3F64: weight must be (Cout, Cin, 3, 3), got {:?}",
                weight.dims()
            );
        }
        let g = weight
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let mut transformed = vec![0.0; POSITIONS * c_out * c_in];
        for (filter, taps) in g.chunks_exact(9).enumerate() {
            let u = filter_transform(taps.try_into().expect("9 taps"));
            for (p, &value) in u.iter().enumerate() {
                transformed[p * c_out * c_in + filter] = value;
            }
        }
        let bias = match bias {
            Some(b) if b.dims() == [c_out] => Some(b.to_dtype(DType::F64)?.to_vec1::<f64>()?),
            Some(b) => bail!("Conv3x3F64: bias must be ({c_out}), got {:?}", b.dims()),
            None => None,
        };
        Ok(Self {
            transformed,
            bias,
            c_in,
            c_out,
        })
    }

    /// `x` (B, Cin, H, W), f64 on the CPU.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, h, w) = x.dims4()?;
        if c_in != self.c_in || x.dtype() != DType::F64 || !x.device().is_cpu() {
            bail!(
                "Conv3x3F64: input must be f64 (B, {}, H, W) on the CPU, got {:?} {:?}",
                self.c_in,
                x.dtype(),
                x.dims()
            );
        }
        let mut out = zeroed::<f64>(b * self.c_out * h * w);
        if !out.is_empty() {
            let dst = SendPtr(out.as_mut_ptr());
            with_cpu_slices::<f64, 1, _>([x], "Conv3x3F64", |[data]| {
                self.run_blocks(data, dst, (b, h, w))
            })?;
        }
        Tensor::from_vec(out, (b, self.c_out, h, w), &Device::Cpu)
    }

    /// Every block of tile rows of every image, in parallel, into `dst`, a
    /// (B, Cout, H, W) buffer.
    fn run_blocks(&self, x: &[f64], dst: SendPtr<f64>, (b, h, w): (usize, usize, usize)) {
        let tile_rows = h.div_ceil(TILE);
        let blocks_per_image = tile_rows.div_ceil(TILE_ROWS_PER_BLOCK);
        let plane = h * w;
        (0..b * blocks_per_image).into_par_iter().for_each_init(
            Scratch::default,
            |scratch, job| {
                let (image, block) = (job / blocks_per_image, job % blocks_per_image);
                let rows =
                    block * TILE_ROWS_PER_BLOCK..((block + 1) * TILE_ROWS_PER_BLOCK).min(tile_rows);
                let input = &x[image * self.c_in * plane..(image + 1) * self.c_in * plane];
                let block = Block { rows, h, w };
                // SAFETY: `dst` holds B * Cout * H * W elements, and this
                // image's planes start at `image * Cout * H * W`. The block
                // writes only output rows `4 * rows`, which no other block
                // of this image writes, and nothing reads `dst` meanwhile.
                let out = unsafe { dst.ptr().add(image * self.c_out * plane) };
                self.run_block(input, SendPtr(out), &block, scratch);
            },
        );
    }

    fn run_block(&self, input: &[f64], out: SendPtr<f64>, block: &Block, scratch: &mut Scratch) {
        let tiles = block.tiles();
        scratch.resize(POSITIONS * self.c_in.max(self.c_out) * tiles);
        let (v, m) = (&mut scratch.v, &mut scratch.m);
        input_transform(
            input,
            self.c_in,
            block,
            &mut v[..POSITIONS * self.c_in * tiles],
        );
        for p in 0..POSITIONS {
            let u = &self.transformed[p * self.c_out * self.c_in..(p + 1) * self.c_out * self.c_in];
            let vp = &v[p * self.c_in * tiles..(p + 1) * self.c_in * tiles];
            let mp = &mut m[p * self.c_out * tiles..(p + 1) * self.c_out * tiles];
            // SAFETY: `mp` holds the Cout * tiles products, its own slice.
            unsafe {
                gemm_into(
                    u,
                    vp,
                    mp.as_mut_ptr(),
                    (self.c_out, self.c_in, tiles),
                    Parallelism::None,
                )
            };
        }
        output_transform(
            &m[..POSITIONS * self.c_out * tiles],
            self.c_out,
            self.bias.as_deref(),
            block,
            out,
        );
    }
}

/// One worker's transformed inputs `v` and products `m`, (36, C, tiles) each.
#[derive(Default)]
struct Scratch {
    v: Vec<f64>,
    m: Vec<f64>,
}

impl Scratch {
    fn resize(&mut self, len: usize) {
        if self.v.len() < len {
            self.v.resize(len, 0.0);
            self.m.resize(len, 0.0);
        }
    }
}

/// The tile rows `rows` of an H x W image.
struct Block {
    rows: std::ops::Range<usize>,
    h: usize,
    w: usize,
}

impl Block {
    fn tile_cols(&self) -> usize {
        self.w.div_ceil(TILE)
    }

    fn tiles(&self) -> usize {
        self.rows.len() * self.tile_cols()
    }

    /// (tile row, tile column) of each tile, in the order of its column in
    /// `v` and `m`.
    fn tile_positions(&self) -> impl Iterator<Item = (usize, usize)> {
        let cols = self.tile_cols();
        self.rows
            .clone()
            .flat_map(move |ty| (0..cols).map(move |tx| (ty, tx)))
    }
}

/// `B^T d B` of every 6x6 patch of the block, into `v` as (36, Cin, tiles).
fn input_transform(input: &[f64], c_in: usize, block: &Block, v: &mut [f64]) {
    let (h, w) = (block.h, block.w);
    let tiles = block.tiles();
    for ci in 0..c_in {
        let plane = &input[ci * h * w..(ci + 1) * h * w];
        for (t, (ty, tx)) in block.tile_positions().enumerate() {
            // The patch starts one pixel up and left of its tile.
            let (y0, x0) = (ty * TILE, tx * TILE);
            let inside = y0 >= 1 && x0 >= 1 && y0 + PATCH - 1 <= h && x0 + PATCH - 1 <= w;
            let mut put = |p: usize, value: f64| v[(p * c_in + ci) * tiles + t] = value;
            if inside {
                let origin = (y0 - 1) * w + x0 - 1;
                patch_transform(|i, j| plane[origin + i * w + j], &mut put);
            } else {
                // Zero padding outside the image.
                let at = |i: usize, j: usize| {
                    let (y, x) = ((y0 + i).wrapping_sub(1), (x0 + j).wrapping_sub(1));
                    if y < h && x < w {
                        plane[y * w + x]
                    } else {
                        0.0
                    }
                };
                patch_transform(at, &mut put);
            }
        }
    }
}

/// `A^T m A` of every tile's products `m` (36, Cout, tiles), plus the bias,
/// into the block's output rows of `out`, (Cout, H, W).
fn output_transform(
    m: &[f64],
    c_out: usize,
    bias: Option<&[f64]>,
    block: &Block,
    out: SendPtr<f64>,
) {
    let (h, w) = (block.h, block.w);
    let tiles = block.tiles();
    for co in 0..c_out {
        let b = bias.map_or(0.0, |b| b[co]);
        for (t, (ty, tx)) in block.tile_positions().enumerate() {
            let (y0, x0) = (ty * TILE, tx * TILE);
            let at = |i: usize, j: usize| m[((i * PATCH + j) * c_out + co) * tiles + t];
            tile_transform(at, |i, j, value| {
                let (y, x) = (y0 + i, x0 + j);
                if y < h && x < w {
                    // SAFETY: (co, y, x) lies in this block's output rows of
                    // the (Cout, H, W) planes `out` points to (see `run_blocks`).
                    unsafe { *out.ptr().add((co * h + y) * w + x) = value + b };
                }
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Result, Tensor};

    use super::Conv3x3F64;
    use crate::test_util::max_abs_diff;

    /// Against candle's f64 conv2d, at sizes that leave partial tiles and
    /// blocks, `conv1`'s channels among them, with and without bias, on one
    /// and two threads. The bound is on the largest error over the largest
    /// output: 2.2e-14 at 256 channels, 32x64, when this was written.
    #[test]
    fn matches_a_direct_convolution() -> Result<()> {
        let dev = Device::Cpu;
        let cases = [
            (1, 3, 5, 1, 1),
            (1, 256, 256, 12, 20),
            (2, 8, 4, 9, 14),
            (1, 16, 24, 20, 33),
            (1, 5, 7, 4, 4),
        ];
        for threads in crate::testing::thread_counts([1, 2]) {
            for &(b, c_in, c_out, h, w) in &cases {
                let x = Tensor::randn(0f64, 1.0, (b, c_in, h, w), &dev)?;
                let weight = Tensor::randn(0f64, 1.0, (c_out, c_in, 3, 3), &dev)?;
                let bias = Tensor::randn(0f64, 1.0, c_out, &dev)?;
                for bias in [None, Some(&bias)] {
                    let conv = Conv3x3F64::new(&weight, bias)?;
                    let ours = crate::testing::on_threads(threads, || conv.forward(&x))?;
                    let mut want = x.conv2d(&weight, 1, 1, 1, 1)?;
                    if let Some(bias) = bias {
                        want = want.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?;
                    }
                    let scale = want.abs()?.max_all()?.to_scalar::<f64>()?;
                    let err = max_abs_diff(&ours, &want)? / scale;
                    assert!(
                        err < 1e-13,
                        "{:?}: relative error {err:e}",
                        (b, c_in, c_out, h, w)
                    );
                }
            }
        }
        Ok(())
    }

    #[test]
    fn refuses_other_inputs() -> Result<()> {
        let dev = Device::Cpu;
        let conv = Conv3x3F64::new(&Tensor::zeros((2, 3, 3, 3), DType::F64, &dev)?, None)?;
        assert!(conv
            .forward(&Tensor::zeros((1, 3, 4, 4), DType::F32, &dev)?)
            .is_err());
        assert!(conv
            .forward(&Tensor::zeros((1, 4, 4, 4), DType::F64, &dev)?)
            .is_err());
        assert!(Conv3x3F64::new(&Tensor::zeros((2, 3, 2, 2), DType::F64, &dev)?, None).is_err());
        let empty = conv.forward(&Tensor::zeros((1, 3, 0, 4), DType::F64, &dev)?)?;
        assert_eq!(empty.dims(), [1, 2, 0, 4]);
        Ok(())
    }
}
