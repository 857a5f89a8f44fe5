//! The AVX2 tier's F(4x4, 3x3) transforms: as `avx512_f4x4`, with 8 tiles (half
//! a chunk) in one register per value. Each input row's patches are cut by
//! masked loads and shuffles straight from the image, and each output row is
//! interleaved in registers and stored whole.
//!
//! The plain transforms of `transforms` copied every row segment that crosses
//! the image's edge into a zero-padded buffer and went through arrays of tile
//! values: at 480x640 on 2 threads they took 10 % of an AVX2 frame, 2.5 % of it
//! in `memset` and `memcpy`. The arithmetic is [`f43`]'s on [`Ymm`], so the
//! bits are those of every other tier with FMA.

use super::avx2::{range_mask, PANEL, W};
use super::{lane_runs, panel_slot, xi_stride, Geometry, Planes};
use crate::f43::{self, Arith, Lanes};
use std::arch::x86_64::*;

/// 8 f32, one per tile: plain Rust arithmetic, which the
/// `#[target_feature(enable = "avx2,fma")]` functions here compile to one
/// instruction per operation.
type Ymm = Lanes<W>;

/// The lanes of a register.
#[inline(always)]
fn lanes(x: __m256) -> Ymm {
    // SAFETY: both are 8 f32, any bits valid.
    Lanes(unsafe { std::mem::transmute::<__m256, [f32; W]>(x) })
}

/// The register of 8 lanes.
#[inline(always)]
fn register(x: Ymm) -> __m256 {
    // SAFETY: both are 8 f32, any bits valid.
    unsafe { std::mem::transmute::<[f32; W], __m256>(x.0) }
}

/// The six columns `[k][l] = seg[4 l + k]` of the 34 values `seg` under 8
/// tiles: the four registers `q` (values 0-31) and `tail` (32 and 33 in lanes 0
/// and 1).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn columns(q: [__m256; 4], tail: __m256) -> [__m256; f43::PATCH] {
    // Per 128-bit half, the first pixel of tiles 0, 2 (a, b) and 4, 6 (c, d), and so
    // on: [l0 l2 l4 l6 l1 l3 l5 l7], put back in order by `order`.
    let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    let [a, b, c, d] = q;
    let (t0, t1) = (_mm256_unpacklo_ps(a, b), _mm256_unpackhi_ps(a, b));
    let (t2, t3) = (_mm256_unpacklo_ps(c, d), _mm256_unpackhi_ps(c, d));
    let first = [
        _mm256_shuffle_ps::<0x44>(t0, t2),
        _mm256_shuffle_ps::<0xEE>(t0, t2),
        _mm256_shuffle_ps::<0x44>(t1, t3),
        _mm256_shuffle_ps::<0xEE>(t1, t3),
    ]
    .map(|column| _mm256_permutevar8x32_ps(column, order));
    // Columns 4 and 5 are columns 0 and 1 of the next tile: one lane on, with
    // lane 7 from the tail.
    let next_lane = _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 7);
    let next = |k: i32| {
        let shifted = _mm256_permutevar8x32_ps(first[k as usize], next_lane);
        let last = _mm256_permutevar8x32_ps(tail, _mm256_set1_epi32(k));
        _mm256_blend_ps::<0x80>(shifted, last)
    };
    [first[0], first[1], first[2], first[3], next(0), next(1)]
}

/// One run of consecutive tiles of a half chunk, for the input transform: the
/// column of the first value that lane 0 would read (as if the run began at
/// lane 0), the masks of the five loads of a row, the run's lanes, and the
/// input row above its tiles.
#[derive(Clone, Copy)]
struct InRun {
    col0: isize,
    loads: [__m256i; 5],
    lanes: __m256,
    row0: isize,
}

/// The 8 lanes of a block from tile `tq`, for the input transform.
struct InHalf {
    /// Offset of lane 0 of channel 0 in V.
    dst: usize,
    /// Row length of the half's panel in V.
    width: usize,
    runs: Vec<InRun>,
    /// One run over all 8 lanes: its values need no blending.
    single: bool,
}

impl InHalf {
    #[target_feature(enable = "avx2,fma")]
    fn new(geo: &Geometry, t0: usize, tn: usize, tpad: usize, cin: usize, tq: usize) -> Self {
        let w = geo.w as isize;
        let slot = panel_slot(tq, PANEL, tpad, cin);
        let (runs, nruns) = lane_runs(geo, t0, tn, tq, W);
        let single = nruns == 1 && runs[0].len == W;
        let tile = f43::TILE as isize;
        let runs: Vec<InRun> = runs[..nruns]
            .iter()
            .map(|run| {
                let ix0 = tile * run.tx as isize - 1;
                let col0 = ix0 - tile * run.lane as isize;
                let (lo, hi) = (ix0.max(0), (ix0 + tile * run.len as isize + 2).min(w));
                let (l0, l1) = (run.lane as isize, (run.lane + run.len) as isize);
                InRun {
                    col0,
                    loads: std::array::from_fn(|k| range_mask(col0 + (W * k) as isize, lo, hi)),
                    lanes: _mm256_castsi256_ps(range_mask(0, l0, l1)),
                    row0: tile * run.ty as isize - 1,
                }
            })
            .collect();
        InHalf {
            dst: slot.start + slot.column,
            width: slot.width,
            single,
            runs,
        }
    }
}

/// See `super::InputTransform` and `transforms::input_4x4` (same arithmetic,
/// same values in V, lanes past `tn` zero).
///
/// # Safety
/// The CPU must have AVX2 and FMA; sizes are asserted.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn input(
    x: &Planes,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
) {
    let xi_stride = xi_stride(cin, tpad);
    assert!(x.channels() == cin && v.len() >= f43::POSITIONS * xi_stride);
    let halves: Vec<InHalf> = (0..tpad / W)
        .map(|q| InHalf::new(geo, t0, tn, tpad, cin, q * W))
        .collect();
    let vp = v.as_mut_ptr();
    for c in 0..cin {
        let xc = x.channel(c).as_ptr();
        let ahead = x.ahead_of(c).as_ptr();
        for half in &halves {
            // SAFETY (each row): `xc` and `ahead` are channel planes of `x`.
            let d = super::patch_rows(|r| unsafe { half_row(half, xc, ahead, geo, r) });
            let dst = vp.wrapping_add(half.dst + c * half.width);
            f43::patch_transform(
                |i, j| lanes(d[i][j]),
                // SAFETY: the 8 lanes of channel `c` of this half at position `xi`
                // lie inside `v` (asserted above).
                |xi, value| unsafe { _mm256_storeu_ps(dst.add(xi * xi_stride), register(value)) },
            );
        }
    }
}

/// Row `r` of the 6x6 patches of the half's tiles in the channel plane at
/// `xc`, zero outside the image and in lanes of no run.
///
/// # Safety
/// The CPU must have AVX2; `xc` must point at an (h, w) plane of `geo`, and
/// `ahead` at one too (which is only prefetched).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn half_row(
    half: &InHalf,
    xc: *const f32,
    ahead: *const f32,
    geo: &Geometry,
    r: usize,
) -> [__m256; f43::PATCH] {
    let zero = [_mm256_setzero_ps(); f43::PATCH];
    // SAFETY (both calls): the caller's guarantees are `run_row`'s.
    if half.single {
        // The common case, without the blends and without a zeroed row to start
        // from: that was a `memset` of the whole patch array per half and channel.
        return unsafe { run_row(&half.runs[0], xc, ahead, geo, r) }.unwrap_or(zero);
    }
    let mut row = zero;
    for run in &half.runs {
        if let Some(columns) = unsafe { run_row(run, xc, ahead, geo, r) } {
            for (dk, ck) in row.iter_mut().zip(columns) {
                *dk = _mm256_blendv_ps(*dk, ck, run.lanes);
            }
        }
    }
    row
}

/// Row `r` of the patches of `run`'s tiles in all 8 lanes (lanes outside the
/// run hold other pixels of the row, or zeros outside the image); none where
/// the row lies above or below the image.
///
/// # Safety
/// As [`half_row`].
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_row(
    run: &InRun,
    xc: *const f32,
    ahead: *const f32,
    geo: &Geometry,
    r: usize,
) -> Option<[__m256; f43::PATCH]> {
    let (h, w) = (geo.h as isize, geo.w as isize);
    let iy = run.row0 + r as isize;
    if iy < 0 || iy >= h {
        return None;
    }
    let p = xc.wrapping_offset(iy * w + run.col0);
    // The 34 values a row reads span at most four cache lines.
    let pn = ahead.wrapping_offset(iy * w + run.col0).cast::<i8>();
    for byte in [0, 64, 128, 135] {
        _mm_prefetch::<_MM_HINT_T0>(pn.wrapping_add(byte));
    }
    // SAFETY: each load is masked to the columns of row `iy` that the run reads,
    // all inside the plane; masked-off lanes are not accessed.
    let l = |k: usize| unsafe { _mm256_maskload_ps(p.wrapping_add(W * k), run.loads[k]) };
    Some(columns([l(0), l(1), l(2), l(3)], l(4)))
}

/// One run of a half chunk for the output transform: where lane 0's first
/// pixel of each tile row would go (as if the run began at lane 0), which of
/// the four rows lie inside the image, and which of its tiles lie inside it
/// whole (lanes `lane .. whole_end`), the next one by `cut` pixels.
#[derive(Clone, Copy)]
struct OutRun {
    offsets: [isize; f43::TILE],
    rows: [bool; f43::TILE],
    lane: usize,
    whole_end: usize,
    cut: usize,
}

/// The runs of the half chunk at block tile `tq`, for the output transform.
fn out_runs(geo: &Geometry, t0: usize, tn: usize, tq: usize) -> Vec<OutRun> {
    let (runs, nruns) = lane_runs(geo, t0, tn, tq, W);
    let tile = f43::TILE;
    runs[..nruns]
        .iter()
        .map(|run| {
            let x0 = tile * run.tx;
            // Tiles of the run whose four pixels are inside; only a row's last can be cut.
            let whole = run.len.min((geo.w - x0) / tile);
            let oy = |a: usize| tile * run.ty + a;
            OutRun {
                offsets: std::array::from_fn(|a| {
                    (oy(a) * geo.w + x0) as isize - (tile * run.lane) as isize
                }),
                rows: std::array::from_fn(|a| oy(a) < geo.h),
                lane: run.lane,
                whole_end: run.lane + whole,
                cut: if whole < run.len {
                    geo.w - x0 - tile * whole
                } else {
                    0
                },
            }
        })
        .collect()
}

/// See `super::OutputTransform` and `transforms::output_4x4` (same arithmetic).
///
/// # Safety
/// The CPU must have AVX2 and FMA; `m` holds 36 * xi_stride(cout, tpad) values
/// (asserted), `out` is valid for writes at the pixels of these tiles of a
/// (cout, h, w) image.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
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
    let xi_stride = xi_stride(cout, tpad);
    assert!(m.len() >= f43::POSITIONS * xi_stride);
    let plane = geo.h * geo.w;
    for q in 0..tn.div_ceil(W) {
        let tq = q * W;
        let runs = out_runs(geo, t0, tn, tq);
        for co in 0..cout {
            let bias = Ymm::splat(bias.map_or(0.0, |b| b[co]));
            let base = m[co * tpad + tq..].as_ptr();
            let oc = out.wrapping_add(co * plane);
            // Each output row is stored as soon as its four columns are done.
            let mut row = [_mm256_setzero_ps(); f43::TILE];
            f43::tile_transform(
                // SAFETY: the half's 8 lanes of channel `co` at position (i, j) lie
                // inside `m` (asserted above).
                |i, j| {
                    lanes(unsafe { _mm256_loadu_ps(base.add((i * f43::PATCH + j) * xi_stride)) })
                },
                |a, b, value| {
                    row[b] = register(value + bias);
                    if b + 1 == f43::TILE {
                        // SAFETY: as this function's: the tiles' pixels of row `a`.
                        unsafe { store_row(&runs, oc, a, &row) };
                    }
                },
            );
        }
    }
}

/// The 32 pixels `[4 t + b] = y[b][t]` of one output row of 8 tiles: tiles
/// `2 k` and `2 k + 1` in register `k`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn interleave(y: &[__m256; f43::TILE]) -> [__m256; 4] {
    let (t0, t1) = (
        _mm256_unpacklo_ps(y[0], y[1]),
        _mm256_unpackhi_ps(y[0], y[1]),
    );
    let (t2, t3) = (
        _mm256_unpacklo_ps(y[2], y[3]),
        _mm256_unpackhi_ps(y[2], y[3]),
    );
    // Tiles 0 | 4, 1 | 5, 2 | 6 and 3 | 7, four pixels each.
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u1),
        _mm256_permute2f128_ps::<0x20>(u2, u3),
        _mm256_permute2f128_ps::<0x31>(u0, u1),
        _mm256_permute2f128_ps::<0x31>(u2, u3),
    ]
}

/// Output row `a` of the half's tiles, `y[b][t]` for column `b` of tile `t`,
/// into the runs' pixels of the channel plane at `oc`: whole registers where a
/// run has all 8 tiles inside the image, else tile by tile (a masked store is
/// an order of magnitude slower than a plain one on AMD's Zen 3).
///
/// # Safety
/// The CPU must have AVX2; `oc` must be valid for writes at those pixels.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn store_row(runs: &[OutRun], oc: *mut f32, a: usize, y: &[__m256; f43::TILE]) {
    let pixels = interleave(y);
    for run in runs.iter().filter(|run| run.rows[a]) {
        let p = oc.wrapping_offset(run.offsets[a]);
        if run.lane == 0 && run.whole_end == W {
            for (k, value) in pixels.into_iter().enumerate() {
                // SAFETY: the 32 pixels of the run's 8 tiles in row `a`, all inside.
                unsafe { _mm256_storeu_ps(p.add(W * k), value) };
            }
            continue;
        }
        let tile = |t: usize| {
            let pair = pixels[t / 2];
            if t.is_multiple_of(2) {
                _mm256_castps256_ps128(pair)
            } else {
                _mm256_extractf128_ps::<1>(pair)
            }
        };
        for t in run.lane..run.whole_end {
            // SAFETY: the four pixels of tile `t`, inside the image.
            unsafe { _mm_storeu_ps(p.add(f43::TILE * t), tile(t)) };
        }
        if run.cut > 0 {
            let mut last = [0f32; f43::TILE];
            // SAFETY: `last` holds 4 values.
            unsafe { _mm_storeu_ps(last.as_mut_ptr(), tile(run.whole_end)) };
            for (b, &value) in last[..run.cut].iter().enumerate() {
                // SAFETY: the first `cut` pixels of the row's last tile, inside.
                unsafe { *p.add(f43::TILE * run.whole_end + b) = value };
            }
        }
    }
}
