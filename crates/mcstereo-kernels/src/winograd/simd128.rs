//! The SIMD128 tier (wasm32): 4 f32 lanes.
//!
//! WebAssembly's SIMD128 has no fused multiply-add (relaxed SIMD's may or may
//! not fuse, engine by engine), so the micro-kernel multiplies and adds, two
//! roundings per product, in the order of the portable kernel: the two give
//! the same bits, and a browser the same Winograd outputs as a native run on
//! the portable tier. Engines map the 128-bit values onto 16 SSE/NEON-sized
//! registers, so a block is up to 8 channels x 1 register (8 accumulators,
//! one load, one broadcast). The plain transforms of `transforms` are
//! compiled with SIMD128 on.

use super::{transforms, TierCode, LANES, MR};
use core::arch::wasm32::*;

pub(super) static CODE: TierCode = TierCode {
    panel: PANEL,
    kernels: super::kernel_table!(kernel; 1, 2, 3),
    f2x2: transforms::plain_transforms!(transforms::input, transforms::output, PANEL; "simd128"),
    f4x4: transforms::plain_transforms!(transforms::input_4x4, transforms::output_4x4, PANEL; "simd128"),
};

/// f32 per register.
const W: usize = 4;
/// Tiles per full panel: 12 registers, as the portable tier's.
const PANEL: usize = 48;

/// See `super::Kernel`.
///
/// # Safety
/// Sizes as `super::Kernel`; the engine runs SIMD128 (it loaded the module).
unsafe fn kernel<const R: usize, const NV: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    const { assert!(R <= MR && NV * LANES <= PANEL) };
    for reg in 0..NV * LANES / W {
        // SAFETY: register `reg` of the caller's v and c rows (see super::Kernel).
        unsafe { column::<R>(k, u, v.add(reg * W), NV * LANES, c.add(reg * W), ldc) };
    }
}

/// R rows of `u` (stride MR per k) times one register of `v` (stride `vs` per k).
///
/// # Safety
/// `u` holds k x MR values, `v` k rows of `vs` values of which the first 4
/// are read, `c` R rows of 4 at stride `ldc`.
#[target_feature(enable = "simd128")]
unsafe fn column<const R: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    vs: usize,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [f32x4_splat(0.0); R];
    for kk in 0..k {
        // SAFETY: row `kk` of `v` (4 values read) and of `u`, inside them (see above).
        let (b, up) = unsafe { (v128_load(v.add(kk * vs).cast()), u.add(kk * MR)) };
        for (r, ar) in acc.iter_mut().enumerate() {
            // SAFETY: the row of `u` holds MR >= R values.
            let a = f32x4_splat(unsafe { *up.add(r) });
            *ar = f32x4_add(*ar, f32x4_mul(a, b));
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        // SAFETY: `c` holds R rows of 4 values at stride `ldc`.
        unsafe { v128_store(c.add(r * ldc).cast(), *ar) };
    }
}
