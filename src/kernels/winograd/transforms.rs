//! The input and output transforms in plain Rust, for the tiers without
//! hand-written ones. They are `#[inline(always)]` so that each tier's
//! `#[target_feature]` wrapper compiles them for its own vector width; Rust
//! never contracts a multiply and an add into an FMA, so every compilation
//! gives the same bits as the hand-written AVX-512 transforms (additions and
//! subtractions only, in the same order).

#![allow(clippy::needless_range_loop)]

use super::{chunk_runs, panel_slot, xi_stride, Geometry, LANES};

/// See [`super::InputTransform`], for a tier of `panel` tiles per panel; lanes past `tn`
/// are written as zeros.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn input(
    x: &[f32],
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
    panel: usize,
) {
    let (h, w) = (geo.h, geo.w);
    let plane = h * w;
    let xi_stride = xi_stride(cin, tpad);
    for q in 0..tpad / LANES {
        let tq = q * LANES;
        let slot = panel_slot(tq, panel, tpad, cin);
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        // Lanes past `tn` are never written and stay zero.
        let mut hbuf = [[[0f32; LANES]; 4]; 4];
        for c in 0..cin {
            let xc = &x[c * plane..(c + 1) * plane];
            for run in &runs[..nruns] {
                let (l0, n) = (run.lane, run.len);
                let ix0 = 2 * run.tx as isize - 1;
                for (r, hr) in hbuf.iter_mut().enumerate() {
                    // Input columns ix0 .. ix0 + 2n + 2 of row 2ty - 1 + r, zero outside.
                    let mut seg = [0f32; 2 * LANES + 2];
                    let iy = 2 * run.ty as isize - 1 + r as isize;
                    if iy >= 0 && iy < h as isize {
                        let row = &xc[iy as usize * w..(iy as usize + 1) * w];
                        let lo = (-ix0).max(0) as usize;
                        let hi = (2 * n as isize + 2).min(w as isize - ix0) as usize;
                        for i in lo..hi {
                            seg[i] = row[(ix0 + i as isize) as usize];
                        }
                    }
                    for l in 0..n {
                        let (a, b, cc, e) =
                            (seg[2 * l], seg[2 * l + 1], seg[2 * l + 2], seg[2 * l + 3]);
                        hr[0][l0 + l] = a - cc;
                        hr[1][l0 + l] = b + cc;
                        hr[2][l0 + l] = cc - b;
                        hr[3][l0 + l] = b - e;
                    }
                }
            }
            // Column transform, write the 16 transformed values of each lane.
            let off = slot.start + c * slot.width + slot.column;
            for j in 0..4 {
                let (h0, h1, h2, h3) = (&hbuf[0][j], &hbuf[1][j], &hbuf[2][j], &hbuf[3][j]);
                let d0 = &mut v[off + j * xi_stride..][..LANES];
                for l in 0..LANES {
                    d0[l] = h0[l] - h2[l];
                }
                let d1 = &mut v[off + (4 + j) * xi_stride..][..LANES];
                for l in 0..LANES {
                    d1[l] = h1[l] + h2[l];
                }
                let d2 = &mut v[off + (8 + j) * xi_stride..][..LANES];
                for l in 0..LANES {
                    d2[l] = h2[l] - h1[l];
                }
                let d3 = &mut v[off + (12 + j) * xi_stride..][..LANES];
                for l in 0..LANES {
                    d3[l] = h1[l] - h3[l];
                }
            }
        }
    }
}

/// See [`super::OutputTransform`].
///
/// # Safety
/// `out` must be valid for writes at the pixels of tiles `t0 .. t0 + tn` of a
/// (cout, h, w) image; `m` holds `16 * xi_stride(cout, tpad)` values.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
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
    let (h, w) = (geo.h, geo.w);
    let plane = h * w;
    let xi_stride = xi_stride(cout, tpad);
    for q in 0..tn.div_ceil(LANES) {
        let tq = q * LANES;
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        for co in 0..cout {
            let bias = bias.map_or(0.0, |b| b[co]);
            let base = co * tpad + tq;
            let mut s = [[[0f32; LANES]; 4]; 2];
            for j in 0..4 {
                let m0 = &m[base + j * xi_stride..][..LANES];
                let m1 = &m[base + (4 + j) * xi_stride..][..LANES];
                let m2 = &m[base + (8 + j) * xi_stride..][..LANES];
                let m3 = &m[base + (12 + j) * xi_stride..][..LANES];
                for l in 0..LANES {
                    s[0][j][l] = m0[l] + m1[l] + m2[l];
                    s[1][j][l] = m1[l] - m2[l] - m3[l];
                }
            }
            let mut y = [[0f32; LANES]; 4];
            for a in 0..2 {
                for l in 0..LANES {
                    y[2 * a][l] = s[a][0][l] + s[a][1][l] + s[a][2][l] + bias;
                    y[2 * a + 1][l] = s[a][1][l] - s[a][2][l] - s[a][3][l] + bias;
                }
            }
            // SAFETY: the caller guarantees `out` covers channel `co` of the image.
            let oc = unsafe { out.add(co * plane) };
            for run in &runs[..nruns] {
                for a in 0..2 {
                    let oy = 2 * run.ty + a;
                    if oy >= h {
                        continue;
                    }
                    for l in run.lane..run.lane + run.len {
                        let ox = 2 * (run.tx + l - run.lane);
                        // SAFETY: (oy, ox) and (oy, ox + 1) when it exists are pixels of
                        // these tiles, inside the image.
                        unsafe {
                            let p = oc.add(oy * w + ox);
                            *p = y[2 * a][l];
                            if ox + 1 < w {
                                *p.add(1) = y[2 * a + 1][l];
                            }
                        }
                    }
                }
            }
        }
    }
}
