//! Winograd F(4x4, 3x3) for the 3x3 / stride 1 / zero-padding 1 convolutions
//! in f64 on the CPU: `fnet`'s `conv1`, 17.7 G multiply-adds per image at
//! 384x1248 as an im2col GEMM, the largest single layer of the exact path.
//!
//! The output is cut into 4x4 tiles, each computed from a 6x6 input patch,
//! with the transforms of [`super::f43`], run on up to `GROUP` tiles of a
//! tile row at once ([`super::f43::Lanes`]) and compiled for the SIMD tier:
//! the same operations in the same order as on one tile, so every tier gives
//! the bits of a tile-by-tile, pixel-by-pixel transform (tested).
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

use std::cell::RefCell;
use std::mem::MaybeUninit;

use candle_core::{bail, DType, Device, Result, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

use super::f43::{
    filter_transform, patch_transform, tile_transform, Lanes, PATCH, POSITIONS, TILE,
};
use super::isa::{self, Tier};
use super::matmul::gemm_into;
use super::with_cpu_slices;

/// Tile rows per block: a block's transformed input and products take
/// 2 * 36 * 256 * 156 * 8 bytes = 22 MiB per worker for `conv1` at 384x1248
/// (156 tiles: two rows of 78).
const TILE_ROWS_PER_BLOCK: usize = 2;

/// Tiles of a tile row transformed side by side: one AVX-512 register of f64.
const GROUP: usize = 8;

/// The input columns `4 tx - 1 ..` of one row under a group's tiles, zero
/// outside the image.
type Segment = [f64; TILE * GROUP + 2];

/// The output pixels of one row of a group's tiles.
type OutputRow = [f64; TILE * GROUP];

/// Output rows of one channel a block writes: `4 * TILE_ROWS_PER_BLOCK` rows
/// of W pixels (fewer at the bottom), not yet written.
type Rows<'a> = &'a mut [MaybeUninit<f64>];

/// `F.conv2d(x, weight, bias, padding=1)` for a 3x3 weight, in f64, with the
/// weights transformed once.
#[derive(Debug)]
pub struct Conv3x3F64 {
    /// `G g G^T` for every (out, in) filter: (36, Cout, Cin), row-major.
    transformed: Vec<f64>,
    bias: Option<Vec<f64>>,
    c_in: usize,
    c_out: usize,
    /// Compiles the transforms for; every tier gives the same bits.
    tier: Tier,
}

impl Conv3x3F64 {
    /// `weight` (Cout, Cin, 3, 3) and `bias` (Cout), any float dtype, on any
    /// device; the transforms run on `tier`.
    pub fn new(weight: &Tensor, bias: Option<&Tensor>, tier: Tier) -> Result<Self> {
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
            tier,
        })
    }

    /// `x` (B, Cin, H, W), f64 on the CPU.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let transforms = Transforms {
            input: input_for(self.tier),
            output: output_for(self.tier),
        };
        self.forward_with(x, transforms)
    }

    /// [`Self::forward`] with the transforms `transforms`.
    fn forward_with(&self, x: &Tensor, transforms: Transforms) -> Result<Tensor> {
        let (b, c_in, h, w) = x.dims4()?;
        if c_in != self.c_in || x.dtype() != DType::F64 || !x.device().is_cpu() {
            bail!(
                "Conv3x3F64: input must be f64 (B, {}, H, W) on the CPU, got {:?} {:?}",
                self.c_in,
                x.dtype(),
                x.dims()
            );
        }
        let n = b * self.c_out * h * w;
        if n == 0 {
            return Tensor::zeros((b, self.c_out, h, w), DType::F64, &Device::Cpu);
        }
        // Not zeroed first: the blocks write every element (below).
        let mut out = Vec::<f64>::with_capacity(n);
        with_cpu_slices::<f64, 1, _>([x], "Conv3x3F64", |[data]| {
            self.run_blocks(
                data,
                &mut out.spare_capacity_mut()[..n],
                (b, h, w),
                transforms,
            )
        })?;
        // SAFETY: the capacity is `n`, and `run_blocks` hands each of its
        // elements to one block's output transform, which writes them all.
        unsafe { out.set_len(n) };
        Tensor::from_vec(out, (b, self.c_out, h, w), &Device::Cpu)
    }

    /// Every block of tile rows of every image, in parallel, into `out`, the
    /// (B, Cout, H, W) output.
    fn run_blocks(
        &self,
        x: &[f64],
        out: &mut [MaybeUninit<f64>],
        (b, h, w): (usize, usize, usize),
        transforms: Transforms,
    ) {
        let blocks_per_image = h.div_ceil(TILE).div_ceil(TILE_ROWS_PER_BLOCK);
        let plane = h * w;
        // The rows of each output plane, cut at the blocks' edges, by block.
        let mut jobs: Vec<Vec<Rows>> = (0..b * blocks_per_image)
            .map(|_| Vec::with_capacity(self.c_out))
            .collect();
        for (index, channel) in out.chunks_mut(plane).enumerate() {
            let first_job = index / self.c_out * blocks_per_image;
            let rows = channel.chunks_mut(TILE * TILE_ROWS_PER_BLOCK * w);
            for (job, rows) in jobs[first_job..].iter_mut().zip(rows) {
                job.push(rows);
            }
        }
        jobs.into_par_iter()
            .enumerate()
            .for_each(|(job, mut rows)| {
                let (image, block) = (job / blocks_per_image, job % blocks_per_image);
                let first = block * TILE_ROWS_PER_BLOCK;
                let block = Block {
                    rows: first..(first + TILE_ROWS_PER_BLOCK).min(h.div_ceil(TILE)),
                    h,
                    w,
                };
                let input = &x[image * self.c_in * plane..(image + 1) * self.c_in * plane];
                SCRATCH.with_borrow_mut(|scratch| {
                    self.run_block(input, &mut rows, &block, scratch, transforms)
                });
            });
    }

    fn run_block(
        &self,
        input: &[f64],
        out: &mut [Rows],
        block: &Block,
        scratch: &mut Scratch,
        transforms: Transforms,
    ) {
        let tiles = block.tiles();
        scratch.resize(POSITIONS * self.c_in.max(self.c_out) * tiles);
        let (v, m) = (&mut scratch.v, &mut scratch.m);
        let v = &mut v[..POSITIONS * self.c_in * tiles];
        // SAFETY: picked for `self.tier`, which this CPU runs.
        unsafe { (transforms.input)(input, self.c_in, block, v) };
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
        let m = &m[..POSITIONS * self.c_out * tiles];
        // SAFETY: picked for `self.tier`, which this CPU runs.
        unsafe { (transforms.output)(m, self.bias.as_deref(), block, out) };
    }
}

thread_local! {
    /// Each worker's scratch, kept from call to call: it is as large as the
    /// output of a block's channels, and a fresh one per block was a `memset`.
    static SCRATCH: RefCell<Scratch> = RefCell::default();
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
            self.v = vec![0.0; len];
            self.m = vec![0.0; len];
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

    /// Each tile row of the block with the (first tile column, tiles) of its
    /// groups, and the column in `v` and `m` of its first tile.
    fn groups(&self) -> impl Iterator<Item = (usize, usize, usize, usize)> {
        let cols = self.tile_cols();
        let first_row = self.rows.start;
        self.rows.clone().flat_map(move |ty| {
            (0..cols).step_by(GROUP).map(move |tx| {
                let t = (ty - first_row) * cols + tx;
                (ty, tx, (cols - tx).min(GROUP), t)
            })
        })
    }
}

/// The input and output transforms of one tier.
#[derive(Clone, Copy)]
struct Transforms {
    input: InputTransform,
    output: OutputTransform,
}

/// `(input, c_in, block, v)`: see [`input_transform`].
type InputTransform = unsafe fn(&[f64], usize, &Block, &mut [f64]);
/// `(m, bias, block, out)`: see [`output_transform`].
type OutputTransform = unsafe fn(&[f64], Option<&[f64]>, &Block, &mut [Rows]);

isa::tiered! {
    /// [`input_transform`] for a tier.
    fn input_for(input: &[f64], c_in: usize, block: &Block, v: &mut [f64]) => input_transform, Winograd
}

isa::tiered! {
    /// [`output_transform`] for a tier.
    fn output_for(m: &[f64], bias: Option<&[f64]>, block: &Block, out: &mut [Rows]) => output_transform, Winograd
}

/// `B^T d B` of every 6x6 patch of the block, into `v` as (36, Cin, tiles):
/// the patches of up to `GROUP` tiles of a tile row side by side.
#[inline(always)]
fn input_transform(input: &[f64], c_in: usize, block: &Block, v: &mut [f64]) {
    let (h, w) = (block.h, block.w);
    let tiles = block.tiles();
    // The rows of a patch at the image's edges, zero-padded.
    let mut padded = [[0.0; TILE * GROUP + 2]; PATCH];
    for (ci, plane) in input.chunks_exact(h * w).enumerate() {
        for (ty, tx, n, t) in block.groups() {
            // The patch starts one pixel up and left of its tile.
            let mut i = 0;
            let rows = padded.each_mut().map(|pad| {
                let y = (TILE * ty + i).wrapping_sub(1);
                i += 1;
                segment(plane, (h, w), y, TILE * tx, pad)
            });
            patch_transform(
                |i, j| Lanes(std::array::from_fn(|l| rows[i][TILE * l + j])),
                |p, value: Lanes<GROUP, f64>| {
                    copy_lanes(&mut v[(p * c_in + ci) * tiles + t..], &value.0, n);
                },
            );
        }
    }
}

/// Row `y` of `plane` (H x W), columns `x0 - 1 ..`: the row itself where they
/// all lie inside the image, else `pad` filled with them, zero outside.
#[inline(always)]
fn segment<'a>(
    plane: &'a [f64],
    (h, w): (usize, usize),
    y: usize,
    x0: usize,
    pad: &'a mut Segment,
) -> &'a Segment {
    let row = (y < h).then(|| &plane[y * w..(y + 1) * w]);
    let inside = |row: &'a [f64]| row.get(x0.checked_sub(1)?..x0 - 1 + pad.len());
    if let Some(inside) = row.and_then(inside) {
        return inside.try_into().expect("a segment's length");
    }
    pad.fill(0.0);
    let Some(row) = row else {
        return pad;
    };
    // Columns x0 - 1 + k for k in lo..hi lie inside.
    let lo = usize::from(x0 == 0);
    let hi = pad.len().min(w + 1 - x0);
    pad[lo..hi].copy_from_slice(&row[x0 + lo - 1..x0 + hi - 1]);
    pad
}

/// The first `n` (at most `GROUP`) of `src` into `dst`: a whole group in one
/// fixed-size copy (a copy of a length known only at run time calls `memcpy`).
#[inline(always)]
fn copy_lanes(dst: &mut [f64], src: &[f64], n: usize) {
    if n == GROUP {
        dst[..GROUP].copy_from_slice(&src[..GROUP]);
    } else {
        dst[..n].copy_from_slice(&src[..n]);
    }
}

/// `A^T m A` of every tile's products `m` (36, Cout, tiles), plus the bias,
/// into the block's rows `out` of each output channel, up to `GROUP` tiles of
/// a tile row side by side: straight into the output where all their pixels
/// lie inside the image, else through a buffer of the tiles' rows.
#[inline(always)]
fn output_transform(m: &[f64], bias: Option<&[f64]>, block: &Block, out: &mut [Rows]) {
    let (h, w) = (block.h, block.w);
    let (c_out, tiles) = (out.len(), block.tiles());
    let first_y = TILE * block.rows.start;
    for (co, rows) in out.iter_mut().enumerate() {
        let b = Lanes::<GROUP, f64>([bias.map_or(0.0, |b| b[co]); GROUP]);
        for (ty, tx, n, t) in block.groups() {
            let at = |i: usize, j: usize| {
                let mut lanes = [0.0; GROUP];
                copy_lanes(
                    &mut lanes,
                    &m[((i * PATCH + j) * c_out + co) * tiles + t..],
                    n,
                );
                Lanes(lanes)
            };
            let x0 = TILE * tx;
            let width = (TILE * n).min(w - x0);
            // The output rows of this tile row inside the image, up to 4.
            let mut lines = rows[(TILE * ty - first_y) * w..]
                .chunks_exact_mut(w)
                .take(TILE)
                .map(|line| &mut line[x0..x0 + width]);
            let whole = width == TILE * GROUP && TILE * ty + TILE <= h;
            if whole {
                let mut dst: [&mut [MaybeUninit<f64>; TILE * GROUP]; TILE] =
                    std::array::from_fn(|_| {
                        let line = lines.next().expect("four rows inside");
                        line.try_into().expect("a whole group's width")
                    });
                tile_transform(at, |i, j, value: Lanes<GROUP, f64>| {
                    for (l, value) in (value + b).0.into_iter().enumerate() {
                        dst[i][TILE * l + j].write(value);
                    }
                });
            } else {
                let mut pixels: [OutputRow; TILE] = [[0.0; TILE * GROUP]; TILE];
                tile_transform(at, |i, j, value: Lanes<GROUP, f64>| {
                    for (l, value) in (value + b).0.into_iter().enumerate() {
                        pixels[i][TILE * l + j] = value;
                    }
                });
                for (line, row) in lines.zip(&pixels) {
                    line.write_copy_of_slice(&row[..width]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
