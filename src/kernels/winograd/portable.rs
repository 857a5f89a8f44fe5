//! The portable tier: plain Rust for the build target's baseline (SSE2 on x86_64).

#![allow(clippy::needless_range_loop)]

use super::{kernel_table, transforms, Geometry, Tier, LANES, MR};
use crate::kernels::isa::Isa;

/// Tiles per full panel.
const PANEL: usize = 48;

pub(super) static TIER: Tier = Tier {
    isa: Isa::Portable,
    panel: PANEL,
    kernels: kernel_table!(kernel; 1, 2, 3),
    f2x2: super::Transforms {
        input: input_transform,
        output: output_transform,
    },
    f4x4: super::transforms::f4x4_transforms!(PANEL),
};

/// See `super::InputTransform`.
///
/// # Safety
/// None beyond the sizes the slices carry (bounds-checked); `unsafe` for the table's type.
unsafe fn input_transform(
    x: &[f32],
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
) {
    transforms::input(x, geo, t0, tn, tpad, cin, v, PANEL)
}

/// See `super::OutputTransform`.
///
/// # Safety
/// As `transforms::output`.
#[allow(clippy::too_many_arguments)]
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
