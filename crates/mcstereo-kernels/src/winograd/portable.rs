//! The portable tier: plain Rust for the build target's baseline (SSE2 on x86_64).

#![allow(clippy::needless_range_loop)]

use super::{kernel_table, transforms, TierCode, LANES, MR};

/// Tiles per full panel.
const PANEL: usize = 48;

pub(super) static CODE: TierCode = TierCode {
    panel: PANEL,
    kernels: kernel_table!(kernel; 1, 2, 3),
    f2x2: transforms::plain_transforms!(transforms::input, transforms::output, PANEL),
    f4x4: transforms::plain_transforms!(transforms::input_4x4, transforms::output_4x4, PANEL),
};

/// R x NV*16 accumulators; the compiler vectorizes the lane loops. Multiply and add are
/// two roundings here (no FMA in the baseline), unlike the SIMD tiers.
///
/// # Safety
/// See `super::Kernel`.
unsafe fn kernel<const R: usize, const NV: usize>(
    k: usize,
    u: *const f32,
    v: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [[[0f32; LANES]; NV]; R];
    for kk in 0..k {
        // SAFETY: `v` holds k rows of NV * LANES values and `u` k rows of MR (caller).
        let (vr, ur) = unsafe {
            (
                std::slice::from_raw_parts(v.add(kk * NV * LANES), NV * LANES),
                std::slice::from_raw_parts(u.add(kk * MR), R),
            )
        };
        for r in 0..R {
            let a = ur[r];
            for j in 0..NV {
                for l in 0..LANES {
                    acc[r][j][l] += a * vr[j * LANES + l];
                }
            }
        }
    }
    for (r, ar) in acc.iter().enumerate() {
        // SAFETY: `c` holds R rows of NV * LANES values at stride `ldc` (caller).
        let cr = unsafe { std::slice::from_raw_parts_mut(c.add(r * ldc), NV * LANES) };
        for j in 0..NV {
            cr[j * LANES..(j + 1) * LANES].copy_from_slice(&ar[j]);
        }
    }
}
