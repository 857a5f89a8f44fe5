//! The AVX-512 tier's F(4x4, 3x3) transforms: a chunk of 16 tiles in one
//! register per value, its 6x6 patches cut from each input row by masked
//! loads and permutes, its 4x4 output pixels interleaved back into rows by
//! permutes and written whole.
//!
//! The plain transforms of `transforms` ran 8 lanes at a time and moved every
//! pixel of a patch and of a tile one by one: at 480x640 they took 0.6x the
//! time of the micro-kernel they feed. The arithmetic is [`f43`]'s, run on
//! [`Zmm`] through [`Arith`]: the same additions, subtractions and
//! multiplications in the same order, so the bits are those of every other
//! tier with FMA (`tests::wide_rows_give_the_same_bits`).

use super::avx512::{idx, range_mask};
use super::LANES;
use super::{chunk_runs, panel_slot, Geometry};
use crate::f43::{self, Arith, Lanes};
use std::arch::x86_64::*;

/// 16 f32, one per tile of a chunk: plain Rust arithmetic, which the
/// `#[target_feature(enable = "avx512f")]` functions here compile to one
/// instruction per operation (intrinsics in the operators were not inlined).
type Zmm = Lanes<LANES>;

/// The lanes of a register.
#[inline(always)]
fn lanes(x: __m512) -> Zmm {
    // SAFETY: both are 16 f32, any bits valid.
    Lanes(unsafe { std::mem::transmute::<__m512, [f32; LANES]>(x) })
}

/// The register of 16 lanes.
#[inline(always)]
fn register(x: Zmm) -> __m512 {
    // SAFETY: both are 16 f32, any bits valid.
    unsafe { std::mem::transmute::<[f32; LANES], __m512>(x.0) }
}

/// The permutes that cut a row segment into the six columns of 16 patches.
struct Cutter {
    /// `[k]`: lanes `l < 8` take element `4 l + k` of a pair of registers.
    column: [__m512i; f43::TILE],
    /// `[k]`: lane `l < 15` takes lane `l + 1` of column `k`, lane 15 element `k` of the tail.
    next: [__m512i; 2],
}

impl Cutter {
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn new() -> Self {
        Cutter {
            column: std::array::from_fn(|k| idx(|e| (4 * (e % 8) + k as i32) % 32)),
            next: std::array::from_fn(|k| idx(|e| if e < 15 { e + 1 } else { 16 + k as i32 })),
        }
    }

    /// The six columns `[k][l] = seg[4 l + k]` of the 66 values `seg`: the four
    /// registers `q` and the tail `tail` (values 64 and 65 in lanes 0 and 1).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn columns(&self, q: [__m512; 4], tail: __m512) -> [__m512; f43::PATCH] {
        let first: [__m512; f43::TILE] = std::array::from_fn(|k| {
            let lo = _mm512_permutex2var_ps(q[0], self.column[k], q[1]);
            let hi = _mm512_permutex2var_ps(q[2], self.column[k], q[3]);
            _mm512_shuffle_f32x4::<0b01_00_01_00>(lo, hi)
        });
        let next = |k: usize| _mm512_permutex2var_ps(first[k], self.next[k], tail);
        [first[0], first[1], first[2], first[3], next(0), next(1)]
    }
}

/// One run of consecutive tiles of a chunk, for the input transform: the
/// column of the first value that lane 0 would read (as if the run began at
/// lane 0), the masks of the five loads of a row, the run's lanes, and the
/// input row above its tiles.
#[derive(Clone, Copy, Default)]
struct InRun {
    col0: isize,
    loads: [__mmask16; 5],
    lanes: __mmask16,
    row0: isize,
}

/// A chunk of 16 lanes of a block, for the input transform.
struct InChunk {
    /// Offset of lane 0 of channel 0 in V.
    dst: usize,
    /// Row length of the chunk's panel in V.
    width: usize,
    runs: Vec<InRun>,
    /// One run over all 16 lanes: its values need no merging.
    single: bool,
}

impl InChunk {
    fn new(geo: &Geometry, t0: usize, tn: usize, tpad: usize, cin: usize, tq: usize) -> Self {
        let w = geo.w as isize;
        let slot = panel_slot(tq, super::avx512::PANEL, tpad, cin);
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        let tile = f43::TILE as isize;
        let runs: Vec<InRun> = runs[..nruns]
            .iter()
            .map(|run| {
                let ix0 = tile * run.tx as isize - 1;
                let col0 = ix0 - tile * run.lane as isize;
                let (lo, hi) = (ix0.max(0), (ix0 + tile * run.len as isize + 2).min(w));
                InRun {
                    col0,
                    loads: std::array::from_fn(|k| range_mask(col0 + 16 * k as isize, lo, hi)),
                    lanes: range_mask(0, run.lane as isize, (run.lane + run.len) as isize),
                    row0: tile * run.ty as isize - 1,
                }
            })
            .collect();
        InChunk {
            dst: slot.start + slot.column,
            width: slot.width,
            single: runs.len() == 1 && runs[0].lanes == u16::MAX,
            runs,
        }
    }
}

/// See `super::InputTransform` and `transforms::input_4x4` (same arithmetic,
/// same values in V, lanes past `tn` zero).
///
/// # Safety
/// The CPU must have AVX-512F; `x` has cin planes, `v` 36 * xi_stride(cin, tpad) values.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn input(
    x: &super::Planes,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
) {
    assert!(x.channels() == cin && v.len() >= f43::POSITIONS * super::xi_stride(cin, tpad));
    let xi_stride = super::xi_stride(cin, tpad);
    let cutter = Cutter::new();
    let chunks: Vec<InChunk> = (0..tpad / LANES)
        .map(|q| InChunk::new(geo, t0, tn, tpad, cin, q * LANES))
        .collect();
    let vp = v.as_mut_ptr();
    for c in 0..cin {
        let xc = x.channel(c).as_ptr();
        let ahead = x.ahead_of(c).as_ptr();
        for chunk in &chunks {
            // SAFETY (each row): `xc` and `ahead` are channel planes of `x`.
            let d = super::patch_rows(|r| unsafe { chunk_row(&cutter, chunk, xc, ahead, geo, r) });
            let dst = vp.wrapping_add(chunk.dst + c * chunk.width);
            f43::patch_transform(
                |i, j| lanes(d[i][j]),
                // SAFETY: the 16 lanes of channel `c` of this chunk at position `xi`
                // lie inside `v` (asserted above).
                |xi, value| unsafe { _mm512_storeu_ps(dst.add(xi * xi_stride), register(value)) },
            );
        }
    }
}

/// Row `r` of the 6x6 patches of the chunk's tiles in the channel plane at
/// `xc`, zero outside the image and in lanes of no run.
///
/// # Safety
/// The CPU must have AVX-512F; `xc` must point at an (h, w) plane of `geo`, and
/// `ahead` at one too (which is only prefetched).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn chunk_row(
    cutter: &Cutter,
    chunk: &InChunk,
    xc: *const f32,
    ahead: *const f32,
    geo: &Geometry,
    r: usize,
) -> [__m512; f43::PATCH] {
    let (h, w) = (geo.h as isize, geo.w as isize);
    let mut row = [_mm512_setzero_ps(); f43::PATCH];
    for run in &chunk.runs {
        let iy = run.row0 + r as isize;
        if iy < 0 || iy >= h {
            continue;
        }
        let p = xc.wrapping_offset(iy * w + run.col0);
        let pn = ahead.wrapping_offset(iy * w + run.col0).cast::<i8>();
        for line in 0..5 {
            _mm_prefetch::<_MM_HINT_T0>(pn.wrapping_add(64 * line));
        }
        // SAFETY: each load is masked to the columns of row `iy` that the run
        // reads, all inside the plane; masked-off lanes are not accessed.
        let l = |k: usize| unsafe { _mm512_maskz_loadu_ps(run.loads[k], p.wrapping_add(16 * k)) };
        let columns = cutter.columns([l(0), l(1), l(2), l(3)], l(4));
        if chunk.single {
            row = columns;
        } else {
            for (dk, ck) in row.iter_mut().zip(columns) {
                *dk = _mm512_mask_mov_ps(*dk, run.lanes, ck);
            }
        }
    }
    row
}

/// One run of a chunk for the output transform: where lane 0's first pixel of
/// each tile row would go (as if the run began at lane 0), the masks of the
/// four stores of a row, and which of the four rows lie inside the image.
#[derive(Clone, Copy)]
struct OutRun {
    offsets: [isize; f43::TILE],
    stores: [__mmask16; f43::TILE],
    rows: [bool; f43::TILE],
}

/// The permutes that interleave the four columns of 16 tiles' output rows into
/// 64 consecutive pixels.
struct Interleaver {
    /// Lanes `2 t + b` (b < 2) take lane `t` of column `b`: tiles 0-7, then 8-15.
    pairs: [__m512i; 2],
    /// Lanes `4 t + b` take pair `t` of the first pair register (b < 2) or the
    /// second (b >= 2): tiles 0-3 of the pairs, then 4-7.
    quads: [__m512i; 2],
}

impl Interleaver {
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn new() -> Self {
        let quad = |e: i32| 2 * (e / 4) + e % 2 + 16 * ((e % 4) / 2);
        Interleaver {
            pairs: [
                idx(|e| (e / 2) | ((e & 1) << 4)),
                idx(|e| (8 + e / 2) | ((e & 1) << 4)),
            ],
            quads: [idx(quad), idx(|e| quad(e) + 8)],
        }
    }

    /// The 64 pixels `[4 l + b] = y[b][l]` of one output row.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn row(&self, y: &[__m512; f43::TILE]) -> [__m512; 4] {
        let p01 = self.pairs.map(|i| _mm512_permutex2var_ps(y[0], i, y[1]));
        let p23 = self.pairs.map(|i| _mm512_permutex2var_ps(y[2], i, y[3]));
        std::array::from_fn(|k| _mm512_permutex2var_ps(p01[k / 2], self.quads[k % 2], p23[k / 2]))
    }
}

/// See `super::OutputTransform` and `transforms::output_4x4` (same arithmetic).
///
/// # Safety
/// The CPU must have AVX-512F; `m` holds 36 * xi_stride(cout, tpad) values,
/// `out` is valid for writes at the pixels of these tiles of a (cout, h, w) image.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn output(
    m: &[f32],
    out: *mut f32,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cout: usize,
    bias: Option<&[f32]>,
) {
    let xi_stride = super::xi_stride(cout, tpad);
    assert!(m.len() >= f43::POSITIONS * xi_stride);
    let plane = geo.h * geo.w;
    let interleaver = Interleaver::new();
    for q in 0..tn.div_ceil(LANES) {
        let tq = q * LANES;
        let runs = out_runs(geo, t0, tn, tq);
        for co in 0..cout {
            let bias = Zmm::splat(bias.map_or(0.0, |b| b[co]));
            let base = m[co * tpad + tq..].as_ptr();
            let oc = out.wrapping_add(co * plane);
            // Each output row is stored as soon as its four columns are done:
            // a 4x4 array of registers for the tile was a `memset` per channel.
            let mut row = [_mm512_setzero_ps(); f43::TILE];
            f43::tile_transform(
                // SAFETY: the chunk's 16 lanes of channel `co` at position (i, j) lie
                // inside `m` (asserted above).
                |i, j| {
                    lanes(unsafe { _mm512_loadu_ps(base.add((i * f43::PATCH + j) * xi_stride)) })
                },
                |a, b, value| {
                    row[b] = register(value + bias);
                    if b + 1 == f43::TILE {
                        // SAFETY: as this function's: the tiles' pixels of row `a`.
                        unsafe { store_row(&interleaver, &runs, oc, a, &row) };
                    }
                },
            );
        }
    }
}

/// Output row `a` of the chunk's tiles, `y[b][l]` for column `b` of tile `l`,
/// into the runs' pixels of the channel plane at `oc`.
///
/// # Safety
/// The CPU must have AVX-512F; `oc` must be valid for writes at those pixels.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn store_row(
    interleaver: &Interleaver,
    runs: &[OutRun],
    oc: *mut f32,
    a: usize,
    y: &[__m512; f43::TILE],
) {
    let pixels = interleaver.row(y);
    for run in runs.iter().filter(|run| run.rows[a]) {
        let p = oc.wrapping_offset(run.offsets[a]);
        for (k, value) in pixels.into_iter().enumerate() {
            // SAFETY: the stores are masked to the pixels of the run's tiles in
            // output row a of the tile row, which the caller lets us write.
            unsafe { store(p.wrapping_add(16 * k), run.stores[k], value) };
        }
    }
}

/// The runs of the chunk at block tile `tq`, for the output transform.
fn out_runs(geo: &Geometry, t0: usize, tn: usize, tq: usize) -> Vec<OutRun> {
    let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
    let tile = f43::TILE as isize;
    runs[..nruns]
        .iter()
        .map(|run| {
            let c0 = tile * run.tx as isize;
            let s0 = c0 - tile * run.lane as isize;
            let hi = (c0 + tile * run.len as isize).min(geo.w as isize);
            let oy = |a: usize| f43::TILE * run.ty + a;
            OutRun {
                offsets: std::array::from_fn(|a| (oy(a) * geo.w) as isize + s0),
                stores: std::array::from_fn(|k| range_mask(s0 + 16 * k as isize, c0, hi)),
                rows: std::array::from_fn(|a| oy(a) < geo.h),
            }
        })
        .collect()
}

/// Writes the lanes of `value` that `mask` sets to `p ..`: a plain store where
/// it sets all 16.
///
/// # Safety
/// The CPU must have AVX-512F; `p` must be valid for writes at those lanes.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn store(p: *mut f32, mask: __mmask16, value: __m512) {
    // SAFETY: only the lanes of `mask` are written, which the caller allows.
    unsafe {
        match mask {
            0 => {}
            u16::MAX => _mm512_storeu_ps(p, value),
            _ => _mm512_mask_storeu_ps(p, mask, value),
        }
    }
}
