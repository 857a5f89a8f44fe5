//! The AVX-512 micro-kernel of [`super::Dense`]: 12 rows x 32 columns, 24
//! accumulators, 2 loads of the weight panel and a broadcast of `x` per input
//! channel (27 of the 32 registers).

use std::arch::x86_64::*;

use super::{Code, Tile};

pub(super) static CODE: Code = Code {
    nr: NR,
    tiles: &TILES,
};

/// Columns per weight panel: two registers.
const NR: usize = 2 * W;
/// Rows per tile.
const MR: usize = 12;
/// f32 per register.
const W: usize = 16;

/// `[R - 1]`.
const TILES: [Tile; MR] = [
    tile::<1>, tile::<2>, tile::<3>, tile::<4>, tile::<5>, tile::<6>, tile::<7>, tile::<8>,
    tile::<9>, tile::<10>, tile::<11>, tile::<12>,
];

/// R rows of `x` (stride k) times a k x NR panel `w`, plus `bias`, into `out`
/// (stride `ldo`).
///
/// # Safety
/// The CPU must have AVX-512F; `x` holds R rows of k, `w` k x NR values,
/// `bias` NR; `out` must be valid for writes of R rows of NR at stride `ldo`.
#[target_feature(enable = "avx512f")]
unsafe fn tile<const R: usize>(
    k: usize,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    out: *mut f32,
    ldo: usize,
) {
    assert!(x.len() >= (R - 1) * k + k && w.len() >= k * NR);
    let (xp, wp) = (x.as_ptr(), w.as_ptr());
    let mut acc = [[_mm512_setzero_ps(); 2]; R];
    for kk in 0..k {
        // SAFETY: row kk of the panel, inside `w` (asserted).
        let (b0, b1) = unsafe {
            (
                _mm512_loadu_ps(wp.add(kk * NR)),
                _mm512_loadu_ps(wp.add(kk * NR + W)),
            )
        };
        for (r, ar) in acc.iter_mut().enumerate() {
            // SAFETY: x[r][kk], inside `x` (asserted).
            let a = _mm512_set1_ps(unsafe { *xp.add(r * k + kk) });
            ar[0] = _mm512_fmadd_ps(a, b0, ar[0]);
            ar[1] = _mm512_fmadd_ps(a, b1, ar[1]);
        }
    }
    if let Some(b) = bias {
        assert!(b.len() >= NR);
        // SAFETY: NR values of `b` (asserted).
        let bv = unsafe {
            [
                _mm512_loadu_ps(b.as_ptr()),
                _mm512_loadu_ps(b.as_ptr().add(W)),
            ]
        };
        for ar in acc.iter_mut() {
            ar[0] = _mm512_add_ps(ar[0], bv[0]);
            ar[1] = _mm512_add_ps(ar[1], bv[1]);
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        // SAFETY: row r of the tile in `out` (see above).
        unsafe {
            _mm512_storeu_ps(out.add(r * ldo), ar[0]);
            _mm512_storeu_ps(out.add(r * ldo + W), ar[1]);
        }
    }
}
