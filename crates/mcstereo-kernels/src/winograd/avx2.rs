//! The AVX2 + FMA tier: 8 f32 lanes, 16 registers.
//!
//! The micro-kernel splits the 8-channel x 16*NV-tile product into blocks of
//! up to 6 channels x 2 vectors (12 accumulators, 2 loads and a broadcast in
//! the 16 registers; 4 x 3 blocks spilled and ran slower) and one block of
//! the last 2 channels x all vectors, with the same FMA per product in the same
//! order as the AVX-512 kernel. The transforms are written for 8 lanes with masked loads
//! and stores, with the arithmetic of `transforms`.
//!
//! A panel is 32 tiles (4 registers), not the 48 of AVX-512: with 8 lanes a
//! 48-tile panel's accumulators and loads no longer fit the 16 registers, and
//! 32-tile panels ran faster than 48 or 64 on every shape of
//! `cargo run --release --example conv3x3` on a Zen 3 EPYC.

use super::{lane_runs, panel_slot, prefetch, Geometry, TierCode, LANES, MR, PREFETCH_AHEAD};
use std::arch::x86_64::*;

pub(super) static CODE: TierCode = TierCode {
    panel: PANEL,
    kernels: super::kernel_table!(kernel; 1, 2),
    f2x2: super::Transforms {
        input: input_transform,
        output: output_transform,
    },
    f4x4: super::Transforms {
        input: super::avx2_f4x4::input,
        output: super::avx2_f4x4::output,
    },
};

/// f32 per register.
pub(super) const W: usize = 8;
/// Tiles per full panel: 4 registers (see the module comment).
pub(super) const PANEL: usize = 32;
/// Rows and registers of one block.
const BR: usize = 6;
const BC: usize = 2;

/// The lanes `lo <= s + e < hi` of 8, as a load or blend mask.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn range_mask(s: isize, lo: isize, hi: isize) -> __m256i {
    let m: [i32; W] = std::array::from_fn(|e| -i32::from((lo..hi).contains(&(s + e as isize))));
    // SAFETY: reads the 8 values of m.
    unsafe { _mm256_loadu_si256(m.as_ptr().cast()) }
}

/// The even and the odd elements of `a ++ b`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn deinterleave(a: __m256, b: __m256) -> (__m256, __m256) {
    // Per 128-bit half: a0 a2 b0 b2 | a4 a6 b4 b6; then the middle 64-bit pairs swap.
    let even = _mm256_shuffle_ps::<0b10_00_10_00>(a, b);
    let odd = _mm256_shuffle_ps::<0b11_01_11_01>(a, b);
    let fix =
        |x: __m256| _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(x)));
    (fix(even), fix(odd))
}

/// Eight lanes of a chunk: where they go in `V` and, per run of consecutive tiles in them,
/// the first input column of lane 0 (as if the run started at lane 0), the masks of the
/// four loads, the lane mask and the top input row.
struct Half {
    dst: usize,
    width: usize,
    nruns: usize,
    single: bool,
    col0: [isize; W],
    masks: [[__m256i; 4]; W],
    lanes: [__m256; W],
    row0: [isize; W],
}

impl Half {
    /// The lanes from block tile `tq` (a multiple of 8).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn new(geo: &Geometry, t0: usize, tn: usize, tpad: usize, cin: usize, tq: usize) -> Self {
        let slot = panel_slot(tq, PANEL, tpad, cin);
        let (runs, nruns) = lane_runs(geo, t0, tn, tq, W);
        let w = geo.w as isize;
        let mut half = Half {
            dst: slot.start + slot.column,
            width: slot.width,
            nruns,
            single: nruns == 1 && runs[0].len == W,
            col0: [0; W],
            masks: [[_mm256_setzero_si256(); 4]; W],
            lanes: [_mm256_setzero_ps(); W],
            row0: [0; W],
        };
        for (i, run) in runs[..nruns].iter().enumerate() {
            let ix0 = 2 * run.tx as isize - 1;
            let s0 = ix0 - 2 * run.lane as isize;
            let (lo, hi) = (ix0.max(0), (ix0 + 2 * run.len as isize + 2).min(w));
            half.col0[i] = s0;
            for (k, off) in [0isize, 8, 2, 10].into_iter().enumerate() {
                half.masks[i][k] = range_mask(s0 + off, lo, hi);
            }
            let (l0, l1) = (run.lane as isize, (run.lane + run.len) as isize);
            half.lanes[i] = _mm256_castsi256_ps(range_mask(0, l0, l1));
            half.row0[i] = 2 * run.ty as isize - 1;
        }
        half
    }
}

/// See `super::InputTransform` and `transforms::input` (same arithmetic): each 16-tile
/// chunk as two halves of 8 lanes, each row's four loads masked to the image.
///
/// # Safety
/// The CPU must have AVX2 and FMA; `x` holds (cin, h, w), `v` 16 * xi_stride(cin, tpad)
/// values.
#[target_feature(enable = "avx2,fma")]
unsafe fn input_transform(
    x: &super::Planes,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
) {
    let (h, w) = (geo.h as isize, geo.w as isize);
    let xi_stride = super::xi_stride(cin, tpad);
    let halves: Vec<Half> = (0..tpad / W)
        .map(|q| Half::new(geo, t0, tn, tpad, cin, q * W))
        .collect();
    let vp = v.as_mut_ptr();
    let span = super::input_span(geo, t0, tn);
    for c in 0..cin {
        let xc = x.channel(c).as_ptr();
        if c + PREFETCH_AHEAD < cin {
            prefetch(&x.channel(c + PREFETCH_AHEAD)[span.clone()]);
        }
        for hf in &halves {
            let z = _mm256_setzero_ps();
            let mut hr = [[z; 4]; 4];
            for i in 0..hf.nruns {
                for (r, hrr) in hr.iter_mut().enumerate() {
                    let iy = hf.row0[i] + r as isize;
                    if iy < 0 || iy >= h {
                        continue;
                    }
                    let pr = xc.wrapping_offset(iy * w + hf.col0[i]);
                    let mk = &hf.masks[i];
                    // SAFETY: each load is masked to the pixels of row `iy` of channel `c`
                    // that the run reads, all inside `x`.
                    let [a0, a1, b0, b1] = unsafe {
                        [
                            _mm256_maskload_ps(pr, mk[0]),
                            _mm256_maskload_ps(pr.wrapping_add(8), mk[1]),
                            _mm256_maskload_ps(pr.wrapping_add(2), mk[2]),
                            _mm256_maskload_ps(pr.wrapping_add(10), mk[3]),
                        ]
                    };
                    let (d0, d1) = deinterleave(a0, a1);
                    let (d2, d3) = deinterleave(b0, b1);
                    let t = [
                        _mm256_sub_ps(d0, d2),
                        _mm256_add_ps(d1, d2),
                        _mm256_sub_ps(d2, d1),
                        _mm256_sub_ps(d1, d3),
                    ];
                    if hf.single {
                        *hrr = t;
                    } else {
                        for j in 0..4 {
                            hrr[j] = _mm256_blendv_ps(hrr[j], t[j], hf.lanes[i]);
                        }
                    }
                }
            }
            let dst = vp.wrapping_add(hf.dst + c * hf.width);
            for j in 0..4 {
                // SAFETY: 8 lanes of channel `c` of this half at position `xi`, inside `v`
                // (16 * xi_stride).
                let st =
                    |xi: usize, y| unsafe { _mm256_storeu_ps(dst.wrapping_add(xi * xi_stride), y) };
                st(j, _mm256_sub_ps(hr[0][j], hr[2][j]));
                st(4 + j, _mm256_add_ps(hr[1][j], hr[2][j]));
                st(8 + j, _mm256_sub_ps(hr[2][j], hr[1][j]));
                st(12 + j, _mm256_sub_ps(hr[1][j], hr[3][j]));
            }
        }
    }
}

/// One 8-lane store of an output row: plain where all 8 pixels belong to the
/// tiles, masked only where the tiles end inside it, because on AMD's Zen 3 a
/// masked store is an order of magnitude slower than a plain one.
#[derive(Clone, Copy)]
enum Store {
    Skip,
    Full,
    Masked(__m256i),
}

impl Store {
    /// The store of the lanes `mask` sets.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn new(mask: __m256i) -> Self {
        match _mm256_movemask_ps(_mm256_castsi256_ps(mask)) {
            0 => Store::Skip,
            0xff => Store::Full,
            _ => Store::Masked(mask),
        }
    }

    /// Writes the lanes of `y` this store covers to `p ..`.
    ///
    /// # Safety
    /// `p` must be valid for writes at the lanes this store covers.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn write(self, p: *mut f32, y: __m256) {
        match self {
            Store::Skip => {}
            // SAFETY: all 8 lanes are covered, which the caller lets this write.
            Store::Full => unsafe { _mm256_storeu_ps(p, y) },
            // SAFETY: only the lanes of `mask` are written, which the caller lets this write.
            Store::Masked(mask) => unsafe { _mm256_maskstore_ps(p, mask, y) },
        }
    }
}

/// See `super::OutputTransform` and `transforms::output` (same arithmetic), 8 tiles at
/// a time, each output row's two stores limited to the pixels of the tiles.
///
/// # Safety
/// The CPU must have AVX2 and FMA; `m` holds 16 * xi_stride(cout, tpad) values, `out` is
/// valid for writes at the pixels of these tiles of a (cout, h, w) image.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
unsafe fn output_transform(
    m: &[f32],
    out: *mut f32,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cout: usize,
    bias: Option<&[f32]>,
) {
    let (h, w) = (geo.h, geo.w);
    let plane = h * w;
    let xi_stride = super::xi_stride(cout, tpad);
    for q in 0..tn.div_ceil(W) {
        let tq = q * W;
        let (runs, nruns) = lane_runs(geo, t0, tn, tq, W);
        // Per run: output offset of lane 0's first pixel (as if the run started at lane
        // 0), and the two stores of each output row.
        let mut off = [[0isize; 2]; W];
        let mut stores = [[[Store::Skip; 2]; 2]; W];
        for (i, run) in runs[..nruns].iter().enumerate() {
            let c0 = 2 * run.tx as isize;
            let s0 = c0 - 2 * run.lane as isize;
            let hi = (c0 + 2 * run.len as isize).min(w as isize);
            let halves = [
                Store::new(range_mask(s0, c0, hi)),
                Store::new(range_mask(s0 + 8, c0, hi)),
            ];
            for a in 0..2 {
                let oy = 2 * run.ty + a;
                if oy < h {
                    stores[i][a] = halves;
                }
                off[i][a] = (oy * w) as isize + s0;
            }
        }
        for co in 0..cout {
            let bv = _mm256_set1_ps(bias.map_or(0.0, |b| b[co]));
            let base = m.as_ptr().wrapping_add(co * tpad + tq);
            // SAFETY: the 8 lanes of channel `co` at position `xi` lie inside `m`
            // (16 * xi_stride).
            let ld = |xi: usize| unsafe { _mm256_loadu_ps(base.wrapping_add(xi * xi_stride)) };
            let mut s = [[_mm256_setzero_ps(); 4]; 2];
            for j in 0..4 {
                let (m0, m1, m2, m3) = (ld(j), ld(4 + j), ld(8 + j), ld(12 + j));
                s[0][j] = _mm256_add_ps(_mm256_add_ps(m0, m1), m2);
                s[1][j] = _mm256_sub_ps(_mm256_sub_ps(m1, m2), m3);
            }
            let oc = out.wrapping_add(co * plane);
            for (a, sa) in s.iter().enumerate() {
                let y0 = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(sa[0], sa[1]), sa[2]), bv);
                let y1 = _mm256_add_ps(_mm256_sub_ps(_mm256_sub_ps(sa[1], sa[2]), sa[3]), bv);
                // Pixel pairs (y0, y1) of tiles 0-3, then of tiles 4-7.
                let (ulo, uhi) = (_mm256_unpacklo_ps(y0, y1), _mm256_unpackhi_ps(y0, y1));
                let lo = _mm256_permute2f128_ps::<0x20>(ulo, uhi);
                let hi = _mm256_permute2f128_ps::<0x31>(ulo, uhi);
                for i in 0..nruns {
                    let p = oc.wrapping_offset(off[i][a]);
                    let [st_lo, st_hi] = stores[i][a];
                    // SAFETY: each store writes only pixels of the run's tiles in output row
                    // 2 ty + a (see Store), which the caller lets this call write.
                    unsafe {
                        st_lo.write(p, lo);
                        st_hi.write(p.wrapping_add(8), hi);
                    }
                }
            }
        }
    }
}

/// `c[r][0..8*C] = sum_k u[k*MR + r] * v[k*vs + ..]` for r < R.
type Block = unsafe fn(usize, *const f32, *const f32, usize, *mut f32, usize);

/// `[R - 1][C - 1]`: the blocks of the first `BR` rows, `BC` registers at a time.
const HEAD: [[Block; BC]; BR] = [
    [block::<1, 1>, block::<1, 2>],
    [block::<2, 1>, block::<2, 2>],
    [block::<3, 1>, block::<3, 2>],
    [block::<4, 1>, block::<4, 2>],
    [block::<5, 1>, block::<5, 2>],
    [block::<6, 1>, block::<6, 2>],
];

/// Registers per panel, at most.
const REGS: usize = PANEL / W;

/// `[R - 1][C - 1]`: the rows past `BR` (at most `MR - BR`) across all registers at once,
/// so that this block too keeps 12 accumulators in flight when the panel is full (a 2 x 2
/// block has 4, too few to cover the FMA latency).
const TAIL: [[Block; REGS]; MR - BR] = [
    [block::<1, 1>, block::<1, 2>, block::<1, 3>, block::<1, 4>],
    [block::<2, 1>, block::<2, 2>, block::<2, 3>, block::<2, 4>],
];

/// See `super::Kernel`. Column blocks outside, row blocks inside, so the second
/// row block reads the same part of `v` from L1.
///
/// # Safety
/// The CPU must have AVX2 and FMA; sizes as `super::Kernel`.
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel<const R: usize, const NV: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    const { assert!(R <= MR && NV * LANES <= PANEL) };
    let regs = NV * LANES / W;
    let vs = NV * LANES;
    let head = R.min(BR);
    for c0 in (0..regs).step_by(BC) {
        let nc = BC.min(regs - c0);
        // SAFETY: rows 0 .. head <= R and registers c0 .. c0 + nc of the caller's u, v
        // and c (see super::Kernel); AVX2 and FMA as the caller guarantees.
        unsafe { HEAD[head - 1][nc - 1](k, u, v.add(c0 * W), vs, c.add(c0 * W), ldc) };
    }
    if R > BR {
        // SAFETY: rows BR .. R and all registers of the caller's u, v and c.
        unsafe { TAIL[R - BR - 1][regs - 1](k, u.add(BR), v, vs, c.add(BR * ldc), ldc) };
    }
}

/// One register block: R rows of `u` (stride MR per k) times C registers of `v`
/// (stride `vs` per k).
///
/// # Safety
/// The CPU must have AVX2 and FMA; `u` holds k x MR values, `v` k rows of `vs`
/// values of which the first 8*C are read, `c` R rows of 8*C at stride `ldc`.
#[target_feature(enable = "avx2,fma")]
unsafe fn block<const R: usize, const C: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    vs: usize,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [[_mm256_setzero_ps(); C]; R];
    for kk in 0..k {
        // SAFETY: row `kk` of `v` and of `u`, inside them (see above).
        let (vp, up) = unsafe { (v.add(kk * vs), u.add(kk * MR)) };
        let mut b = [_mm256_setzero_ps(); C];
        for (j, bj) in b.iter_mut().enumerate() {
            // SAFETY: the first 8 * C values of the row are read.
            *bj = unsafe { _mm256_loadu_ps(vp.add(j * W)) };
        }
        for (r, ar) in acc.iter_mut().enumerate() {
            // SAFETY: the row of `u` holds MR >= R values.
            let a = _mm256_broadcast_ss(unsafe { &*up.add(r) });
            for (j, aj) in ar.iter_mut().enumerate() {
                *aj = _mm256_fmadd_ps(a, b[j], *aj);
            }
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        for (j, aj) in ar.iter().enumerate() {
            // SAFETY: `c` holds R rows of 8 * C values at stride `ldc`.
            unsafe { _mm256_storeu_ps(c.add(r * ldc + j * W), *aj) };
        }
    }
}
