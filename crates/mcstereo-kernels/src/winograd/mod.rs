//! Winograd F(2x2, 3x3) and F(4x4, 3x3) convolution for 3x3 / stride 1 / zero-padding 1
//! convolutions on the CPU.
//!
//! The output is cut into 2x2 tiles; each tile needs a 4x4 input patch. With the transforms
//!
//! ```text
//!   B^T = [1  0 -1  0]    G = [1    0    0  ]    A^T = [1  1  1  0]
//!         [0  1  1  0]        [1/2  1/2  1/2]          [0  1 -1 -1]
//!         [0 -1  1  0]        [1/2 -1/2  1/2]
//!         [0  1  0 -1]        [0    0    1  ]
//! ```
//!
//! a tile is `Y = A^T [ sum_ci (G g G^T) ⊙ (B^T d B) ] A`, i.e. for each of the 16 positions
//! `xi` of the 4x4 transformed domain one matrix product `M[xi] = U[xi] (Cout x Cin) · V[xi]
//! (Cin x tiles)`. That is 16 multiplies per 2x2 outputs instead of 36 (2.25x fewer), and all
//! transform coefficients are 0, ±1 or ±1/2, so the rounding error stays near that of a direct
//! convolution: 6.7e-7 relative L2 against an f64 direct convolution at Cin 512, Cout 128, 32x64
//! (candle's conv2d: 4.0e-7).
//!
//! [`Tile::F4x4`] is F(4x4, 3x3) with the transforms of `kernels::f43`: 36 products per 16
//! outputs (1.78x fewer again), for 4.4e-6 on the same data (11x the direct convolution's).
//! The model runs it (`model::layers`): every parity case keeps every pick with it, on
//! every tier and precision (docs/journal/2026-12-22-winograd-f4x4.md). Its input
//! transform gathers each tile's 6x6 patch and transforms 8 tiles at a time in
//! plain Rust, compiled for each tier; AVX-512 and AVX2 have their own
//! (`avx512_f4x4`, `avx2_f4x4`), 16 and 8 tiles to a register, cut from the
//! image by masked loads, with the same arithmetic.
//!
//! Work is split into blocks of tiles (parallel over blocks with rayon). For each block the
//! input transform writes `V` directly in the panel layout of the matrix micro-kernel, the
//! products (one per position) are done by a register-blocked micro-kernel (8 output channels x one panel of
//! tiles per call, the tier's width: 48 tiles for AVX-512, NEON and portable, 32 for AVX2),
//! and the output transform adds the bias and writes straight into the output buffer.
//! Each SIMD tier ([`Tier`]) has its own micro-kernel file (`avx512`, `avx2`, `neon`,
//! `simd128`, `portable`); the kernels that have no hand-written transforms use the plain
//! ones of `transforms`, compiled for their vector width. The tiers with FMA (all but
//! `simd128` and `portable`) accumulate with one FMA per product in the same order, so they
//! give the same bits; `simd128` and `portable` multiply and add in that order, and give
//! the same bits as each other. The filter transform `U` is
//! computed once, on the first call (`filters`: in f64, rounded once to f32), and stored
//! pre-packed for the kernel; every call runs on the tier given to [`Conv3x3::new`].

// The transforms index several arrays with one subscript.
#![allow(clippy::needless_range_loop)]

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx2_f4x4;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod avx512_f4x4;
mod filters;
#[cfg(target_arch = "aarch64")]
mod neon;
mod portable;
#[cfg(target_arch = "wasm32")]
mod simd128;
#[cfg(test)]
mod tests;
mod transforms;

use self::filters::Filters;
use super::f43;
use super::isa::{self, Tier};
use super::{with_cpu_slice_list, SendPtr};
use candle_core::{bail, DType, Device, Result, Tensor};
use rayon::prelude::*;
use std::cell::RefCell;
use std::ops::Range;

/// `0..total` cut into `parts` contiguous ranges of equal whole vectors of
/// tiles, as near as they divide (the last range takes the ragged end).
fn equal_shares(total: usize, parts: usize) -> Vec<Range<usize>> {
    let vectors = total.div_ceil(LANES);
    let edge = |i: usize| (i * vectors / parts * LANES).min(total);
    (0..parts)
        .map(|i| edge(i)..edge(i + 1))
        .filter(|r| !r.is_empty())
        .collect()
}

/// `range` cut into consecutive blocks of `size` tiles (the last may be shorter).
fn cut(range: Range<usize>, size: usize) -> Vec<Range<usize>> {
    let end = range.end;
    range
        .step_by(size)
        .map(|t0| t0..(t0 + size).min(end))
        .collect()
}

/// Output channels per micro-kernel call (rows of the register tile).
const MR: usize = 8;
/// Tiles per SIMD vector.
const LANES: usize = 16;

/// The output tile of a Winograd convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tile {
    /// F(2x2, 3x3): 16 products per 4 outputs.
    F2x2,
    /// F(4x4, 3x3) (the transforms of `kernels::f43`): 36 products per 16 outputs.
    F4x4,
}

impl Tile {
    pub const ALL: [Tile; 2] = [Tile::F2x2, Tile::F4x4];

    /// Output pixels per tile side.
    pub fn side(self) -> usize {
        match self {
            Tile::F2x2 => 2,
            Tile::F4x4 => f43::TILE,
        }
    }

    /// Positions of the transformed domain: one matrix product each.
    fn positions(self) -> usize {
        (self.side() + 2).pow(2)
    }
}

/// A 3x3, stride 1, padding 1 convolution with pre-transformed (Winograd) weights.
pub struct Conv3x3 {
    cin: usize,
    cout: usize,
    cout_panels: usize,
    tile: Tile,
    filters: Filters,
    bias: Option<Vec<f32>>,
    /// Tiles per block; 0 picks a size from the problem shape.
    tiles_per_block: usize,
    tier: Tier,
    code: &'static TierCode,
}

impl std::fmt::Debug for Conv3x3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Conv3x3")
            .field("cin", &self.cin)
            .field("cout", &self.cout)
            .field("bias", &self.bias.is_some())
            .field("tile", &self.tile)
            .field("tier", &self.tier)
            .finish()
    }
}

/// `x.conv2d(weight, padding 1, stride 1)` plus an optional per-channel bias, through candle.
/// Only the tests compare with it: [`Conv3x3`] takes no other device or dtype.
#[cfg(any(test, feature = "reference"))]
pub fn conv3x3_reference(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let y = x.conv2d(weight, 1, 1, 1, 1)?;
    match bias {
        None => Ok(y),
        Some(b) => {
            let cout = b.elem_count();
            y.broadcast_add(&b.reshape((1, cout, 1, 1))?)
        }
    }
}

impl Conv3x3 {
    /// `weight`: (Cout, Cin, 3, 3) f32, `bias`: (Cout) f32. Runs on `tier`,
    /// kept for every call, with output tiles of `tile`. The weights are
    /// checked now and transformed on the first [`Conv3x3::forward`].
    pub fn new(weight: &Tensor, bias: Option<&Tensor>, tier: Tier, tile: Tile) -> Result<Self> {
        let dims = weight.dims();
        if dims.len() != 4 || dims[2] != 3 || dims[3] != 3 {
            bail!("Conv3x3: weight must be (Cout, Cin, 3, 3), got {:?}", dims);
        }
        if weight.dtype() != DType::F32 {
            bail!("Conv3x3: weight must be f32, got {:?}", weight.dtype());
        }
        let (cout, cin) = (dims[0], dims[1]);
        if cout == 0 || cin == 0 {
            bail!("Conv3x3: empty weight {:?}", dims);
        }
        let bias_v = match bias {
            None => None,
            Some(b) => {
                if b.dtype() != DType::F32 {
                    bail!("Conv3x3: bias must be f32, got {:?}", b.dtype());
                }
                if b.elem_count() != cout || b.rank() > 1 {
                    bail!("Conv3x3: bias must be ({cout}), got {:?}", b.dims());
                }
                Some(b.flatten_all()?.to_vec1::<f32>()?)
            }
        };
        if !weight.device().is_cpu() {
            bail!("Conv3x3: weight must be on the CPU");
        }
        Ok(Self {
            cin,
            cout,
            cout_panels: cout.div_ceil(MR),
            tile,
            filters: Filters::new(&weight.contiguous()?, tile),
            bias: bias_v,
            tiles_per_block: 0,
            tier,
            code: TierCode::of(tier),
        })
    }

    /// Overrides the number of tiles per work block (rounded up to a multiple of 16;
    /// 0 = automatic). Only for tuning.
    pub fn with_tiles_per_block(mut self, tiles: usize) -> Self {
        self.tiles_per_block = tiles;
        self
    }

    /// The tier this convolution runs on.
    pub fn tier(&self) -> Tier {
        self.tier
    }

    /// The output tile of its Winograd transforms.
    pub fn tile(&self) -> Tile {
        self.tile
    }

    pub fn in_channels(&self) -> usize {
        self.cin
    }

    pub fn out_channels(&self) -> usize {
        self.cout
    }

    /// Whether a call has transformed the filters yet. Until then the
    /// convolution holds its raw weights: a quarter of the F(4x4) transformed
    /// ones, 9/16 of the F(2x2) ones.
    pub fn is_transformed(&self) -> bool {
        self.filters.is_transformed()
    }

    /// x: (B, Cin, H, W) f32. Returns (B, Cout, H, W) (stride 1, zero padding 1, bias added).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_cat(&[x])
    }

    /// The convolution of the concatenation of `parts` along the channels, without
    /// making it: each part is (B, Ci, H, W) f32 with the same B, H and W, and the Ci
    /// add up to Cin. A GRU's gates read the hidden state and the update's inputs this
    /// way, where `Tensor::cat` copied them all for each of its two convolutions.
    pub fn forward_cat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        let Some(first) = parts.first() else {
            bail!("Conv3x3: no input");
        };
        let (b, h, w) = input_image(first)?;
        let mut cin = first.dims()[1];
        for part in &parts[1..] {
            if input_image(part)? != (b, h, w) {
                bail!(
                    "Conv3x3: inputs to concatenate differ in (B, H, W): {:?} and {:?}",
                    first.dims(),
                    part.dims()
                );
            }
            cin += part.dims()[1];
        }
        if cin != self.cin {
            bail!(
                "Conv3x3: input has {cin} channels, weight expects {}",
                self.cin
            );
        }
        let cout = self.cout;
        if b == 0 || h == 0 || w == 0 {
            return Tensor::zeros((b, cout, h, w), DType::F32, &Device::Cpu);
        }
        let u = self.filters.transformed()?;
        isa::record(isa::Kernel::Winograd, self.tier);
        // Not zeroed first: the blocks write every output element (below).
        let n = b * cout * h * w;
        let mut out = Vec::<f32>::with_capacity(n);
        let dst = out.spare_capacity_mut()[..n].as_mut_ptr().cast::<f32>();
        with_cpu_slice_list::<f32, _>(parts, "Conv3x3", |data| {
            // SAFETY: `dst` has room for the (B, Cout, H, W) output.
            unsafe { self.run_blocks(u, data, dst, b, h, w) }
        })?;
        // SAFETY: the capacity is `n`; the blocks cover every tile of every image,
        // and each tile's output transform writes its pixels inside the image in
        // every output channel, so all `n` elements are written.
        unsafe { out.set_len(n) };
        Tensor::from_vec(out, (b, cout, h, w), &Device::Cpu)
    }

    /// All blocks of all images, in parallel, with the transformed filters `u`.
    /// `parts`: the (B, Ci, H, W) inputs whose channels follow each other, `out`:
    /// (B, Cout, H, W).
    ///
    /// # Safety
    /// `out` must be valid for writes of B * Cout * H * W floats that nothing else
    /// reads or writes during the call.
    unsafe fn run_blocks(
        &self,
        u: &[f32],
        parts: &[&[f32]],
        out: *mut f32,
        b: usize,
        h: usize,
        w: usize,
    ) {
        let geo = Geometry::new(h, w, self.tile.side());
        let blocks = self.blocks(geo.tiles_y * geo.tiles_x, b);
        let nblk = blocks.len();
        let out_ptr = SendPtr(out);
        let out_plane = self.cout * h * w;
        (0..b * nblk).into_par_iter().for_each(|job| {
            let (bi, tiles) = (job / nblk, &blocks[job % nblk]);
            let x = Planes::of_image(parts, bi, b, h * w);
            SCRATCH.with(|s| {
                let mut s = s.borrow_mut();
                // SAFETY: blocks write disjoint output pixels of image `bi`, inside `out`.
                unsafe {
                    let out = out_ptr.ptr().add(bi * out_plane);
                    self.process_block(u, &x, out, &geo, tiles, &mut s)
                }
            });
        });
    }

    /// The tile ranges of one image's work blocks. Each thread's share of the
    /// image is the same number of tiles (in whole vectors), so no thread waits
    /// at the end for another's extra block: with one rule for all threads, the
    /// 512 tiles of a 1/4-scale GRU at 128x256 fell into 11 blocks, 6 on one
    /// thread and 5 on the other, and the 32 tiles at 1/16 into one block.
    fn blocks(&self, total: usize, batch: usize) -> Vec<Range<usize>> {
        if self.tiles_per_block > 0 {
            return cut(0..total, self.tiles_per_block.div_ceil(LANES) * LANES);
        }
        let shares = rayon::current_num_threads().max(1).div_ceil(batch);
        equal_shares(total, shares)
            .into_iter()
            .flat_map(|share| {
                let size = self.block_size(share.len());
                cut(share, size)
            })
            .collect()
    }

    /// Tiles per block within one thread's share of `share` tiles.
    fn block_size(&self, share: usize) -> usize {
        // Keep a block's transformed input V (positions * cin * tiles floats) around 1 MiB,
        // the L2 of one core, and give each thread a few blocks to trade if one is held up.
        const BLOCKS_PER_SHARE: usize = 3;
        let positions = self.tile.positions();
        let in_l2 = (262144 / (positions * self.cin)).clamp(32, 192);
        // Every block reads all of U. Where U is larger than what stays in a shared L3
        // from one block to the next, each block streams it from memory, so blocks grow
        // until that stream is at most 64 KiB per tile: gru08's 384 -> 256 (13.5 MiB of U)
        // at 120x160 ran 18-22 % faster at 192-256 tiles than at 32-48, on AVX2 and
        // AVX-512, while 384 -> 128 (6.75 MiB) and 128 -> 256 were as fast or faster at 32-48.
        const U_STAYS_IN_L3: usize = 8 << 20;
        let u_bytes = positions * self.cin * self.cout * std::mem::size_of::<f32>();
        let target = if u_bytes > U_STAYS_IN_L3 {
            in_l2.max(u_bytes.div_ceil(64 << 10))
        } else {
            in_l2
        };
        let nblk = share
            .div_ceil(target)
            .max(BLOCKS_PER_SHARE)
            .min(share.div_ceil(LANES))
            .max(1);
        let tpb = share.div_ceil(nblk).div_ceil(LANES) * LANES;
        // Whole panels run the widest micro-kernel; take them when that keeps enough
        // blocks.
        let panel = self.code.panel;
        let whole = (tpb + panel / 2) / panel * panel;
        if whole > 0 && share.div_ceil(whole) >= nblk.min(BLOCKS_PER_SHARE) {
            whole
        } else {
            tpb
        }
    }

    /// One block of `tiles` of one image, with the transformed filters `u`.
    ///
    /// # Safety
    /// `out` must point at a (Cout, H, W) buffer that no other thread writes at the pixels of
    /// these tiles.
    unsafe fn process_block(
        &self,
        u: &[f32],
        x: &Planes,
        out: *mut f32,
        geo: &Geometry,
        tiles: &Range<usize>,
        scratch: &mut Vec<f32>,
    ) {
        let (cin, cout) = (self.cin, self.cout);
        let (t0, tn) = (tiles.start, tiles.len());
        let tpad = tn.div_ceil(LANES) * LANES;
        let positions = self.tile.positions();
        let v_len = positions * xi_stride(cin, tpad);
        let m_len = positions * xi_stride(cout, tpad);
        let need = v_len + m_len + 16;
        if scratch.len() < need {
            scratch.resize(need, 0.0);
        }
        // Align V (and, as v_len is a multiple of 16, M) to 64 bytes.
        let skew = (scratch.as_ptr() as usize / 4).wrapping_neg() % 16;
        let (v, m) = scratch[skew..skew + v_len + m_len].split_at_mut(v_len);
        assert!(x.channels() == cin && x.plane == geo.h * geo.w);
        // SAFETY: the code is `self.tier`'s, which this CPU runs; `x` holds the image and
        // `v`, `m` the sizes the transforms need (above); `out` is the caller's.
        unsafe {
            let transforms = self.code.transforms(self.tile);
            (transforms.input)(x, geo, t0, tn, tpad, cin, v);
            self.gemms(u, tpad, v, m);
            (transforms.output)(m, out, geo, t0, tn, tpad, cout, self.bias.as_deref());
        }
    }
    /// M[xi][co][t] = sum_c U[xi][co][c] V[xi][c][t].
    ///
    /// # Safety
    /// `u` must be this convolution's transformed filters (the code is
    /// `self.tier`'s, which this CPU runs).
    unsafe fn gemms(&self, u: &[f32], tpad: usize, v: &[f32], m: &mut [f32]) {
        let (cin, cout, cps) = (self.cin, self.cout, self.cout_panels);
        let (kernels, panel) = (&self.code.kernels, self.code.panel);
        let npanels = tpad.div_ceil(panel);
        for xi in 0..self.tile.positions() {
            for p in 0..npanels {
                let slot = panel_slot(p * panel, panel, tpad, cin);
                let width = slot.width;
                let nv = width / LANES;
                let vp = &v[xi * xi_stride(cin, tpad) + slot.start..][..cin * width];
                for cp in 0..cps {
                    let rows = MR.min(cout - cp * MR);
                    let up = &u[(xi * cps + cp) * cin * MR..][..cin * MR];
                    let c_off = xi * xi_stride(cout, tpad) + cp * MR * tpad + p * panel;
                    let cm = &mut m[c_off..c_off + (rows - 1) * tpad + width];
                    // SAFETY: `up` holds cin x MR, `vp` cin x width, `cm` rows x width at stride
                    // tpad; the kernel is `self.tier`'s, which this CPU runs.
                    unsafe {
                        (kernels[rows - 1][nv - 1])(
                            cin,
                            up.as_ptr(),
                            vp.as_ptr(),
                            cm.as_mut_ptr(),
                            tpad,
                        )
                    };
                }
            }
        }
    }
}

/// Lanes `lane .. lane + len` of a chunk are the consecutive tiles `(ty, tx ..)` of one tile row.
#[derive(Clone, Copy, Default)]
struct Run {
    lane: usize,
    len: usize,
    ty: usize,
    tx: usize,
}

/// The runs of the 16 lanes of the chunk that starts at block tile `tq` (only live lanes).
fn chunk_runs(geo: &Geometry, t0: usize, tn: usize, tq: usize) -> ([Run; LANES], usize) {
    lane_runs(geo, t0, tn, tq, LANES)
}

/// The runs of the `lanes` (at most 16) lanes that start at block tile `tq` (only live lanes).
fn lane_runs(
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tq: usize,
    lanes: usize,
) -> ([Run; LANES], usize) {
    let mut runs = [Run::default(); LANES];
    let mut nruns = 0;
    for l in 0..lanes.min(tn.saturating_sub(tq)) {
        let g = t0 + tq + l;
        let (ty, tx) = (g / geo.tiles_x, g % geo.tiles_x);
        if l == 0 || tx == 0 {
            runs[nruns] = Run {
                lane: l,
                len: 0,
                ty,
                tx,
            };
            nruns += 1;
        }
        runs[nruns - 1].len += 1;
    }
    (runs, nruns)
}

/// Channels ahead of the one being transformed whose pixels are asked for. Each
/// channel's rows lie in other pages than the last one's, where the hardware
/// prefetchers lose the stream: without this, the first load of each channel
/// waits on memory (the gain is in docs/journal/2026-12-22-winograd-f4x4.md).
const PREFETCH_AHEAD: usize = 4;

/// Asks for the cache lines of `data` to be brought into L1 (a no-op but on x86_64).
#[inline(always)]
fn prefetch(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let start = data.as_ptr() as usize;
        for line in (start & !63..start + 4 * data.len()).step_by(64) {
            // SAFETY: a prefetch only hints at the cache; it reads nothing and cannot fault.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(line as *const i8) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// The offsets within one channel plane of the pixels that the F(2x2) input transform of
/// tiles `t0 .. t0 + tn` reads (with their halo), as one span: the rows between the
/// first tile and the last are read whole anyway.
#[cfg(target_arch = "x86_64")]
fn input_span(geo: &Geometry, t0: usize, tn: usize) -> Range<usize> {
    let pixel = |tile: usize, dy: isize, dx: isize| {
        let (ty, tx) = (tile / geo.tiles_x, tile % geo.tiles_x);
        let (y, x) = (2 * ty as isize + dy, 2 * tx as isize + dx);
        (y * geo.w as isize + x).clamp(0, (geo.h * geo.w) as isize) as usize
    };
    pixel(t0, -1, -1)..pixel(t0 + tn - 1, 2, 3)
}

/// Where block tile `tq` sits in one of V's matrices, one per position (`rows` = cin rows): V is
/// stored panel by panel, panel `p` holding tiles `p * panel ..` as a `rows` x
/// `width` matrix (the last panel may be narrower) that starts at `rows * panel * p`.
#[derive(Clone, Copy)]
struct PanelSlot {
    /// Offset of the tile's panel within the matrix.
    start: usize,
    /// Tiles in that panel: the row length.
    width: usize,
    /// The tile's column within the panel.
    column: usize,
}

#[inline(always)]
fn panel_slot(tq: usize, panel: usize, tpad: usize, rows: usize) -> PanelSlot {
    let p = tq / panel;
    PanelSlot {
        start: rows * panel * p,
        width: panel.min(tpad - p * panel),
        column: tq - p * panel,
    }
}

/// Distance between the matrices (one per position) of V (rows = cin) or M (rows = cout) of a
/// block: rounded up to 4 KiB plus one cache line, so that the streams of a transform do not
/// alias in the caches.
fn xi_stride(rows: usize, tpad: usize) -> usize {
    (rows * tpad).div_ceil(1024) * 1024 + 16
}

struct Geometry {
    h: usize,
    w: usize,
    tiles_y: usize,
    tiles_x: usize,
}

impl Geometry {
    fn new(h: usize, w: usize, side: usize) -> Self {
        Self {
            h,
            w,
            tiles_y: h.div_ceil(side),
            tiles_x: w.div_ceil(side),
        }
    }
}

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// `kernel(k, u, v, c, ldc)`: c[r][0..16*NV] = sum_k u[k*MR + r] * v[k*16*NV + ..], r < R.
/// Safety: `u` holds k x MR values, `v` k x 16*NV, `c` R rows of 16*NV at stride `ldc`.
type Kernel = unsafe fn(usize, *const f32, *const f32, *mut f32, usize);
/// `[R - 1][NV - 1]`: the micro-kernel for R output channels and NV vectors of 16 tiles,
/// for every NV up to the tier's panel.
type KernelTable = [&'static [Kernel]; MR];

/// `(x, geo, t0, tn, tpad, cin, v)`: V for tiles `t0 .. t0 + tn` of the (cin, h, w) image
/// `x` (see `transforms::input`). Safety: `x` has cin planes of h * w values, `v` positions *
/// xi_stride(cin, tpad).
type InputTransform = unsafe fn(&Planes, &Geometry, usize, usize, usize, usize, &mut [f32]);

/// `(m, out, geo, t0, tn, tpad, cout, bias)`: Y = A^T M A plus bias into the (cout, h, w)
/// image at `out`. Safety: as `transforms::output` (`output_4x4` for F(4x4)).
type OutputTransform =
    unsafe fn(&[f32], *mut f32, &Geometry, usize, usize, usize, usize, Option<&[f32]>);

/// The input and output transforms of one tile size.
struct Transforms {
    input: InputTransform,
    output: OutputTransform,
}

/// The (h, w) channel planes of one image of a convolution's input, taken in turn
/// from the parts whose channels follow each other.
pub(super) struct Planes<'a> {
    /// Each part's channels of the image: a whole number of planes.
    parts: Vec<&'a [f32]>,
    plane: usize,
}

impl<'a> Planes<'a> {
    /// Image `bi` of the `batch` images of each (batch, Ci, h, w) part.
    fn of_image(parts: &[&'a [f32]], bi: usize, batch: usize, plane: usize) -> Self {
        let parts = parts
            .iter()
            .map(|part| {
                let image = part.len() / batch;
                &part[bi * image..(bi + 1) * image]
            })
            .collect();
        Planes { parts, plane }
    }

    fn channels(&self) -> usize {
        self.parts.iter().map(|part| part.len() / self.plane).sum()
    }

    /// Channel `c`'s plane; empty past the last channel (a prefetch that reaches
    /// beyond the input asks for nothing).
    #[inline(always)]
    fn channel(&self, mut c: usize) -> &'a [f32] {
        for part in &self.parts {
            let planes = part.len() / self.plane;
            if c < planes {
                return &part[c * self.plane..(c + 1) * self.plane];
            }
            c -= planes;
        }
        &[]
    }

    /// The plane whose pixels are prefetched while channel `c` is transformed:
    /// `PREFETCH_AHEAD` channels on, or `c`'s own near the end (for the x86_64
    /// transforms, which prefetch by pointer).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn ahead_of(&self, c: usize) -> &'a [f32] {
        match self.channel(c + PREFETCH_AHEAD) {
            [] => self.channel(c),
            ahead => ahead,
        }
    }
}

/// The 6x6 patches of a group of F(4x4) tiles, `[row][column]` of registers
/// `R`, row by row into uninitialised memory: a zeroed array was a `memset`
/// per group and channel, and `std::array::from_fn` a call per row.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn patch_rows<R: Copy>(
    mut row: impl FnMut(usize) -> [R; f43::PATCH],
) -> [[R; f43::PATCH]; f43::PATCH] {
    let mut d = std::mem::MaybeUninit::<[[R; f43::PATCH]; f43::PATCH]>::uninit();
    let rows = d.as_mut_ptr().cast::<[R; f43::PATCH]>();
    for r in 0..f43::PATCH {
        // SAFETY: row `r` < PATCH of the array.
        unsafe { rows.add(r).write(row(r)) };
    }
    // SAFETY: every row was written above.
    unsafe { d.assume_init() }
}

/// The (B, H, W) of a convolution input `x`, which must be (B, C, H, W) f32 on the CPU.
fn input_image(x: &Tensor) -> Result<(usize, usize, usize)> {
    let dims = x.dims();
    if dims.len() != 4 {
        bail!("Conv3x3: input must be (B, Cin, H, W), got {:?}", dims);
    }
    if x.dtype() != DType::F32 {
        bail!("Conv3x3: input must be f32, got {:?}", x.dtype());
    }
    if !x.device().is_cpu() {
        bail!("Conv3x3: input must be on the CPU");
    }
    Ok((dims[0], dims[2], dims[3]))
}

/// One tier's functions. Safety: call them only when the CPU runs the tier.
struct TierCode {
    /// Tiles per full micro-kernel panel, a multiple of `LANES`: `V` is laid out in
    /// panels of this width, and `kernels` has one kernel per `NV <= panel / LANES`.
    panel: usize,
    kernels: KernelTable,
    f2x2: Transforms,
    f4x4: Transforms,
}

impl TierCode {
    fn transforms(&self, tile: Tile) -> &Transforms {
        match tile {
            Tile::F2x2 => &self.f2x2,
            Tile::F4x4 => &self.f4x4,
        }
    }

    /// The functions of `tier`.
    fn of(tier: Tier) -> &'static TierCode {
        isa::dispatch!(tier => {
            avx512: &avx512::CODE,
            avx2: &avx2::CODE,
            neon: &neon::CODE,
            simd128: &simd128::CODE,
            portable: &portable::CODE,
        })
    }
}

/// A `KernelTable` of `$f::<R, NV>` for every R <= MR and the listed NV.
macro_rules! kernel_table {
    ($f:ident; $($nv:literal),+) => {
        [
            &[$($f::<1, $nv>),+],
            &[$($f::<2, $nv>),+],
            &[$($f::<3, $nv>),+],
            &[$($f::<4, $nv>),+],
            &[$($f::<5, $nv>),+],
            &[$($f::<6, $nv>),+],
            &[$($f::<7, $nv>),+],
            &[$($f::<8, $nv>),+],
        ]
    };
}
use kernel_table;
