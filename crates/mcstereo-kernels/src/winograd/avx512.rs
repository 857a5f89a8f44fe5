//! The AVX-512 tier: 16 f32 lanes, masked loads and stores at the image borders.

// The transforms index several arrays with one subscript.
#![allow(clippy::needless_range_loop)]

use super::{chunk_runs, kernel_table, panel_slot, Geometry, TierCode, LANES, MR};
use std::arch::x86_64::*;

/// Tiles per full panel: 3 registers.
pub(super) const PANEL: usize = 48;

pub(super) static CODE: TierCode = TierCode {
    panel: PANEL,
    kernels: kernel_table!(kernel; 1, 2, 3),
    f2x2: super::Transforms {
        input: input_transform,
        output: output_transform,
    },
    f4x4: super::Transforms {
        input: super::avx512_f4x4::input,
        output: super::avx512_f4x4::output,
    },
};

/// Bits `e` of 16 where `lo <= s + e < hi`.
#[inline(always)]
pub(super) fn range_mask(s: isize, lo: isize, hi: isize) -> __mmask16 {
    let a = (lo - s).clamp(0, 16);
    let b = (hi - s).clamp(0, 16);
    if b <= a {
        0
    } else {
        (((1u32 << b) - 1) & !((1u32 << a) - 1)) as __mmask16
    }
}

/// A vector of `f(0) .. f(15)`, for the permutes.
#[inline]
#[target_feature(enable = "avx512f")]
pub(super) fn idx(f: impl Fn(i32) -> i32) -> __m512i {
    let v: [i32; 16] = std::array::from_fn(|e| f(e as i32));
    // SAFETY: reads the 16 values of `v`.
    unsafe { _mm512_loadu_si512(v.as_ptr().cast()) }
}

/// See `super::InputTransform` and `transforms::input` (same arithmetic).
///
/// # Safety
/// The CPU must have AVX-512F; `x` has cin planes, `v` 16 * xi_stride(cin, tpad) values.
#[target_feature(enable = "avx512f")]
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
    let even = idx(|e| 2 * e);
    let odd = idx(|e| 2 * e + 1);
    let vp = v.as_mut_ptr();
    let chunks: Vec<Chunk> = (0..tpad / LANES)
        .map(|q| Chunk::new(geo, t0, tn, tpad, cin, q * LANES))
        .collect();
    for c in 0..cin {
        let xc = x.channel(c).as_ptr();
        // The rows of the next channel, for the prefetcher.
        let xn = if c + 1 < cin {
            x.channel(c + 1).as_ptr()
        } else {
            xc
        };
        for ch in &chunks {
            let z = _mm512_setzero_ps();
            let mut hr = [[z; 4]; 4];
            for i in 0..ch.nruns {
                for (r, hrr) in hr.iter_mut().enumerate() {
                    let iy = ch.row0[i] + r as isize;
                    if iy < 0 || iy >= h {
                        continue;
                    }
                    let pr = xc.wrapping_offset(iy * w + ch.col0[i]);
                    let pn = xn.wrapping_offset(iy * w + ch.col0[i]) as *const i8;
                    _mm_prefetch::<_MM_HINT_T0>(pn);
                    _mm_prefetch::<_MM_HINT_T0>(pn.wrapping_add(64));
                    _mm_prefetch::<_MM_HINT_T0>(pn.wrapping_add(128));
                    let mk = &ch.masks[i];
                    // SAFETY: each load is masked to the pixels of row `iy` of channel `c`
                    // that the run reads, all inside `x`.
                    let [a0, a1, b0, b1] = unsafe {
                        [
                            _mm512_maskz_loadu_ps(mk[0], pr),
                            _mm512_maskz_loadu_ps(mk[1], pr.wrapping_add(16)),
                            _mm512_maskz_loadu_ps(mk[2], pr.wrapping_add(2)),
                            _mm512_maskz_loadu_ps(mk[3], pr.wrapping_add(18)),
                        ]
                    };
                    let d0 = _mm512_permutex2var_ps(a0, even, a1);
                    let d1 = _mm512_permutex2var_ps(a0, odd, a1);
                    let d2 = _mm512_permutex2var_ps(b0, even, b1);
                    let d3 = _mm512_permutex2var_ps(b0, odd, b1);
                    let t = [
                        _mm512_sub_ps(d0, d2),
                        _mm512_add_ps(d1, d2),
                        _mm512_sub_ps(d2, d1),
                        _mm512_sub_ps(d1, d3),
                    ];
                    if ch.single {
                        *hrr = t;
                    } else {
                        for j in 0..4 {
                            hrr[j] = _mm512_mask_mov_ps(hrr[j], ch.lanes[i], t[j]);
                        }
                    }
                }
            }
            let dst = vp.wrapping_add(ch.dst + c * ch.width);
            for j in 0..4 {
                let rows = [
                    _mm512_sub_ps(hr[0][j], hr[2][j]),
                    _mm512_add_ps(hr[1][j], hr[2][j]),
                    _mm512_sub_ps(hr[2][j], hr[1][j]),
                    _mm512_sub_ps(hr[1][j], hr[3][j]),
                ];
                for (k, y) in rows.into_iter().enumerate() {
                    // SAFETY: 16 lanes of channel `c` of this chunk at position 4k + j,
                    // inside `v` (16 * xi_stride).
                    unsafe { _mm512_storeu_ps(dst.wrapping_add((4 * k + j) * xi_stride), y) };
                }
            }
        }
    }
}

/// One chunk of 16 lanes: where they go in `V` and, per run of consecutive tiles
/// in them, the first input column of lane 0 (as if the run started at lane 0),
/// the masks of the four loads, the lane mask and the top input row.
struct Chunk {
    dst: usize,
    width: usize,
    nruns: usize,
    single: bool,
    col0: [isize; LANES],
    masks: [[__mmask16; 4]; LANES],
    lanes: [__mmask16; LANES],
    row0: [isize; LANES],
}

impl Chunk {
    /// The lanes from block tile `tq` (a multiple of 16).
    fn new(geo: &Geometry, t0: usize, tn: usize, tpad: usize, cin: usize, tq: usize) -> Self {
        let w = geo.w as isize;
        let slot = panel_slot(tq, PANEL, tpad, cin);
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        let mut ch = Chunk {
            dst: slot.start + slot.column,
            width: slot.width,
            nruns,
            single: nruns == 1 && runs[0].len == LANES,
            col0: [0; LANES],
            masks: [[0; 4]; LANES],
            lanes: [0; LANES],
            row0: [0; LANES],
        };
        for (i, run) in runs[..nruns].iter().enumerate() {
            let ix0 = 2 * run.tx as isize - 1;
            let s0 = ix0 - 2 * run.lane as isize;
            let (lo, hi) = (ix0.max(0), (ix0 + 2 * run.len as isize + 2).min(w));
            ch.col0[i] = s0;
            for (k, off) in [0isize, 16, 2, 18].into_iter().enumerate() {
                ch.masks[i][k] = range_mask(s0 + off, lo, hi);
            }
            ch.lanes[i] = range_mask(0, run.lane as isize, (run.lane + run.len) as isize);
            ch.row0[i] = 2 * run.ty as isize - 1;
        }
        ch
    }
}

/// See `super::OutputTransform` and `transforms::output` (same arithmetic).
///
/// # Safety
/// The CPU must have AVX-512F; `m` holds 16 * xi_stride(cout, tpad) values, `out` is
/// valid for writes at the pixels of these tiles of a (cout, h, w) image.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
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
    let ilo = idx(|e| (e / 2) | ((e & 1) << 4));
    let ihi = idx(|e| (8 + e / 2) | ((e & 1) << 4));
    for q in 0..tn.div_ceil(LANES) {
        let tq = q * LANES;
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        // Per run: output offset of lane 0's first pixel (as if the run started at lane
        // 0), store masks for the two halves of each output row, rows that exist.
        let mut off = [[0isize; 2]; LANES];
        let mut masks = [[0 as __mmask16; 2]; LANES];
        let mut rows = [[false; 2]; LANES];
        for (i, run) in runs[..nruns].iter().enumerate() {
            let c0 = 2 * run.tx as isize;
            let s0 = c0 - 2 * run.lane as isize;
            let hi = (c0 + 2 * run.len as isize).min(w as isize);
            masks[i] = [range_mask(s0, c0, hi), range_mask(s0 + 16, c0, hi)];
            for a in 0..2 {
                let oy = 2 * run.ty + a;
                rows[i][a] = oy < h;
                off[i][a] = (oy * w) as isize + s0;
            }
        }
        for co in 0..cout {
            let bv = _mm512_set1_ps(bias.map_or(0.0, |b| b[co]));
            let base = m.as_ptr().wrapping_add(co * tpad + tq);
            // SAFETY: the chunk's 16 lanes of channel `co` at position `xi` lie inside `m`
            // (16 * xi_stride).
            let ld = |xi: usize| unsafe { _mm512_loadu_ps(base.wrapping_add(xi * xi_stride)) };
            let mut s = [[_mm512_setzero_ps(); 4]; 2];
            for j in 0..4 {
                let (m0, m1, m2, m3) = (ld(j), ld(4 + j), ld(8 + j), ld(12 + j));
                s[0][j] = _mm512_add_ps(_mm512_add_ps(m0, m1), m2);
                s[1][j] = _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
            }
            let oc = out.wrapping_add(co * plane);
            for (a, sa) in s.iter().enumerate() {
                let y0 = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(sa[0], sa[1]), sa[2]), bv);
                let y1 = _mm512_add_ps(_mm512_sub_ps(_mm512_sub_ps(sa[1], sa[2]), sa[3]), bv);
                let lo = _mm512_permutex2var_ps(y0, ilo, y1);
                let hi = _mm512_permutex2var_ps(y0, ihi, y1);
                for i in 0..nruns {
                    if rows[i][a] {
                        let p = oc.wrapping_offset(off[i][a]);
                        // SAFETY: the stores are masked to the pixels of the run's tiles in
                        // output row 2 ty + a, which the caller lets this call write.
                        unsafe {
                            _mm512_mask_storeu_ps(p, masks[i][0], lo);
                            _mm512_mask_storeu_ps(p.wrapping_add(16), masks[i][1], hi);
                        }
                    }
                }
            }
        }
    }
}

/// R x NV accumulators of 16 lanes (R * NV <= 24 of the 32 registers).
///
/// # Safety
/// The CPU must have AVX-512F; sizes as `super::Kernel`.
#[target_feature(enable = "avx512f")]
unsafe fn kernel<const R: usize, const NV: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); NV]; R];
    let mut vp = v;
    let mut up = u;
    for _ in 0..k {
        let mut b = [_mm512_setzero_ps(); NV];
        for (j, bj) in b.iter_mut().enumerate() {
            // SAFETY: this row of `v` holds NV * 16 values (see super::Kernel).
            *bj = unsafe { _mm512_loadu_ps(vp.add(j * LANES)) };
        }
        for (r, ar) in acc.iter_mut().enumerate() {
            // SAFETY: this row of `u` holds MR >= R values.
            let a = _mm512_set1_ps(unsafe { *up.add(r) });
            for (j, aj) in ar.iter_mut().enumerate() {
                *aj = _mm512_fmadd_ps(a, b[j], *aj);
            }
        }
        // SAFETY: the next rows, at most one past the end of `v` and `u`.
        unsafe {
            vp = vp.add(NV * LANES);
            up = up.add(MR);
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        for (j, aj) in ar.iter().enumerate() {
            // SAFETY: `c` holds R rows of NV * 16 values at stride `ldc`.
            unsafe { _mm512_storeu_ps(c.add(r * ldc + j * LANES), *aj) };
        }
    }
}
