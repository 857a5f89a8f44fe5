//! The AVX2 + FMA tier: 8 f32 lanes, 16 registers.
//!
//! The micro-kernel splits the 8-channel x 16*NV-tile product into blocks of
//! up to 6 channels x 2 vectors (12 accumulators, 2 loads and a broadcast in
//! the 16 registers; 4 x 3 blocks spilled and ran 7 % slower), with the same
//! FMA per product in the same order as the AVX-512 kernel. The transforms are the plain ones of `transforms`, compiled
//! here for AVX2.

use super::{transforms, Geometry, Tier, LANES, MAX_NV, MR};
use crate::kernels::isa::Isa;
use std::arch::x86_64::*;

pub(super) static TIER: Tier = Tier {
    isa: Isa::Avx2,
    kernels: super::kernel_table!(kernel),
    input: input_transform,
    output: output_transform,
};

/// f32 per register.
const W: usize = 8;
/// Rows and registers of one block.
const BR: usize = 6;
const BC: usize = 2;

/// See `super::InputTransform`.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn input_transform(
    x: &[f32],
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
) {
    transforms::input(x, geo, t0, tn, tpad, cin, v)
}

/// See `super::OutputTransform`.
///
/// # Safety
/// The CPU must have AVX2 and FMA; otherwise as `transforms::output`.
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
    // SAFETY: the caller's guarantees are those of `transforms::output`.
    unsafe { transforms::output(m, out, geo, t0, tn, tpad, cout, bias) }
}

/// `c[r][0..8*C] = sum_k u[k*MR + r] * v[k*vs + ..]` for r < R.
type Block = unsafe fn(usize, *const f32, *const f32, usize, *mut f32, usize);

/// `[R - 1][C - 1]`.
const BLOCKS: [[Block; BC]; BR] = [
    [block::<1, 1>, block::<1, 2>],
    [block::<2, 1>, block::<2, 2>],
    [block::<3, 1>, block::<3, 2>],
    [block::<4, 1>, block::<4, 2>],
    [block::<5, 1>, block::<5, 2>],
    [block::<6, 1>, block::<6, 2>],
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
    const { assert!(R <= MR && NV <= MAX_NV) };
    let regs = NV * LANES / W;
    for c0 in (0..regs).step_by(BC) {
        let nc = BC.min(regs - c0);
        for r0 in (0..R).step_by(BR) {
            let nr = BR.min(R - r0);
            // SAFETY: rows r0 .. r0 + nr < R and registers c0 .. c0 + nc of the caller's
            // u, v and c (see super::Kernel); AVX2 and FMA as the caller guarantees.
            unsafe {
                BLOCKS[nr - 1][nc - 1](
                    k,
                    u.add(r0),
                    v.add(c0 * W),
                    NV * LANES,
                    c.add(r0 * ldc + c0 * W),
                    ldc,
                )
            };
        }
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
    // SAFETY: every pointer stays inside the regions the caller guarantees.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); C]; R];
        for kk in 0..k {
            let vp = v.add(kk * vs);
            let mut b = [_mm256_setzero_ps(); C];
            for (j, bj) in b.iter_mut().enumerate() {
                *bj = _mm256_loadu_ps(vp.add(j * W));
            }
            let up = u.add(kk * MR);
            for (r, ar) in acc.iter_mut().enumerate() {
                let a = _mm256_broadcast_ss(&*up.add(r));
                for (j, aj) in ar.iter_mut().enumerate() {
                    *aj = _mm256_fmadd_ps(a, b[j], *aj);
                }
            }
        }
        for (r, ar) in acc.iter().enumerate() {
            for (j, aj) in ar.iter().enumerate() {
                _mm256_storeu_ps(c.add(r * ldc + j * W), *aj);
            }
        }
    }
}
