//! The NEON tier (aarch64): 4 f32 lanes, 32 registers.
//!
//! The micro-kernel splits the 8-channel x 16*NV-tile product into blocks of
//! up to 8 channels x 3 registers (24 accumulators, 3 loads, the broadcast
//! operand), with one fused multiply-add per product in the same order as the
//! AVX-512 kernel, so the results are the same bits. NEON is part of the
//! aarch64 baseline, so the plain transforms of `transforms` already compile
//! to it.

use super::{transforms, TierCode, LANES, MR};
use std::arch::aarch64::*;

pub(super) static CODE: TierCode = TierCode {
    panel: PANEL,
    kernels: super::kernel_table!(kernel; 1, 2, 3),
    f2x2: transforms::plain_transforms!(transforms::input, transforms::output, PANEL),
    f4x4: transforms::plain_transforms!(transforms::input_4x4, transforms::output_4x4, PANEL),
};

/// f32 per register.
const W: usize = 4;
/// Tiles per full panel: 12 registers, in blocks of `BC`.
const PANEL: usize = 48;
/// Registers of one block.
const BC: usize = 3;

/// `c[r][0..4*C] = sum_k u[k*MR + r] * v[k*vs + ..]` for r < R.
type Block = unsafe fn(usize, *const f32, *const f32, usize, *mut f32, usize);

/// `[C - 1]`, for all R rows at once.
fn blocks<const R: usize>() -> [Block; BC] {
    [block::<R, 1>, block::<R, 2>, block::<R, 3>]
}

/// See `super::Kernel`.
///
/// # Safety
/// Sizes as `super::Kernel`.
unsafe fn kernel<const R: usize, const NV: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    const { assert!(R <= MR && NV * LANES <= PANEL) };
    let regs = NV * LANES / W;
    let table = blocks::<R>();
    for c0 in (0..regs).step_by(BC) {
        let nc = BC.min(regs - c0);
        // SAFETY: registers c0 .. c0 + nc of the caller's v and c (see super::Kernel).
        unsafe { table[nc - 1](k, u, v.add(c0 * W), NV * LANES, c.add(c0 * W), ldc) };
    }
}

/// One register block: R rows of `u` (stride MR per k) times C registers of `v`
/// (stride `vs` per k).
///
/// # Safety
/// `u` holds k x MR values, `v` k rows of `vs` values of which the first 4*C
/// are read, `c` R rows of 4*C at stride `ldc`.
// NEON is the aarch64 baseline; the attribute makes its value intrinsics safe here.
#[target_feature(enable = "neon")]
unsafe fn block<const R: usize, const C: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    vs: usize,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [[vdupq_n_f32(0.0); C]; R];
    for kk in 0..k {
        // SAFETY: row `kk` of `v` and of `u`, inside them (see above).
        let (vp, up) = unsafe { (v.add(kk * vs), u.add(kk * MR)) };
        let mut b = [vdupq_n_f32(0.0); C];
        for (j, bj) in b.iter_mut().enumerate() {
            // SAFETY: the first 4 * C values of the row are read.
            *bj = unsafe { vld1q_f32(vp.add(j * W)) };
        }
        for (r, ar) in acc.iter_mut().enumerate() {
            // SAFETY: the row of `u` holds MR >= R values.
            let a = unsafe { *up.add(r) };
            for (j, aj) in ar.iter_mut().enumerate() {
                *aj = vfmaq_n_f32(*aj, b[j], a);
            }
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        for (j, aj) in ar.iter().enumerate() {
            // SAFETY: `c` holds R rows of 4 * C values at stride `ldc`.
            unsafe { vst1q_f32(c.add(r * ldc + j * W), *aj) };
        }
    }
}
