//! The input and output transforms in plain Rust: F(2x2, 3x3)'s for the tiers
//! without hand-written ones, F(4x4, 3x3)'s for all but AVX-512 and AVX2
//! (`avx512_f4x4`, `avx2_f4x4`). They are `#[inline(always)]` so that each tier's
//! `#[target_feature]` wrapper compiles them for its own vector width; Rust
//! never contracts a multiply and an add into an FMA, so every compilation
//! gives the same bits as the hand-written AVX-512 transforms (additions and
//! subtractions only, in the same order).

#![allow(clippy::needless_range_loop)]

use super::{
    chunk_runs, panel_slot, prefetch, xi_stride, Geometry, Planes, Run, LANES, PREFETCH_AHEAD,
};
use crate::f43::{self, Arith, Lanes};

/// Lanes per step of the F(4x4, 3x3) transforms: one AVX2 register (a whole
/// chunk of 16 at once spilled and was copied with `memmove`).
const GROUP: usize = 8;

/// See [`super::InputTransform`], for a tier of `panel` tiles per panel; lanes past `tn`
/// are written as zeros.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn input(
    x: &Planes,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
    panel: usize,
) {
    let (h, w) = (geo.h, geo.w);
    let xi_stride = xi_stride(cin, tpad);
    for q in 0..tpad / LANES {
        let tq = q * LANES;
        let slot = panel_slot(tq, panel, tpad, cin);
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        // Lanes past `tn` are never written and stay zero.
        let mut hbuf = [[[0f32; LANES]; 4]; 4];
        for c in 0..cin {
            let xc = x.channel(c);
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
            // The 2x2 pixels of every lane's tile.
            let mut y = [[[0f32; LANES]; 2]; 2];
            for (a, ya) in y.iter_mut().enumerate() {
                for l in 0..LANES {
                    ya[0][l] = s[a][0][l] + s[a][1][l] + s[a][2][l] + bias;
                    ya[1][l] = s[a][1][l] - s[a][2][l] - s[a][3][l] + bias;
                }
            }
            // SAFETY: the caller guarantees `out` covers channel `co` of the image,
            // whose pixels of these tiles `write_tiles` writes.
            unsafe { write_tiles(out.add(co * plane), geo, &runs[..nruns], &y) };
        }
    }
}

/// Writes the `S` x `S` pixels `y[row][col][lane]` of each lane's tile in `runs` to the
/// (h, w) channel plane at `oc`, all but those outside the image.
///
/// # Safety
/// `oc` must be valid for writes at the pixels of these tiles inside the plane.
#[inline(always)]
pub(super) unsafe fn write_tiles<const S: usize>(
    oc: *mut f32,
    geo: &Geometry,
    runs: &[Run],
    y: &[[[f32; LANES]; S]; S],
) {
    let (h, w) = (geo.h, geo.w);
    for run in runs {
        for (a, row) in y.iter().enumerate() {
            let oy = S * run.ty + a;
            if oy >= h {
                continue;
            }
            for l in run.lane..run.lane + run.len {
                let ox = S * (run.tx + l - run.lane);
                for (b, value) in row.iter().enumerate().take(w.saturating_sub(ox)) {
                    // SAFETY: (oy, ox + b) is a pixel of these tiles, inside the image.
                    unsafe { *oc.add(oy * w + ox + b) = value[l] };
                }
            }
        }
    }
}

/// F(4x4, 3x3)'s `B^T d B` (see [`f43`]) into `V`, as [`input`] for F(2x2, 3x3): each
/// 16-tile chunk's 6x6 patches gathered lane by lane, then transformed `GROUP` lanes at
/// a time; lanes past `tn` are written as zeros. Channel by channel, each row segment
/// asked for `PREFETCH_AHEAD` channels ahead, as in the AVX2 tier's F(2x2) transform.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn input_4x4(
    x: &Planes,
    geo: &Geometry,
    t0: usize,
    tn: usize,
    tpad: usize,
    cin: usize,
    v: &mut [f32],
    panel: usize,
) {
    let (h, w) = (geo.h, geo.w);
    let xi_stride = xi_stride(cin, tpad);
    let chunks: Vec<_> = (0..tpad / LANES)
        .map(|q| {
            (
                panel_slot(q * LANES, panel, tpad, cin),
                chunk_runs(geo, t0, tn, q * LANES),
            )
        })
        .collect();
    // The 6x6 patch of each lane, [row][column][lane]: one for the chunks whose lanes are
    // all tiles, one for a last chunk with lanes past `tn`, which stay zero. Every other
    // value is written for every channel (zeros outside the image).
    let mut patches = [[[[0f32; LANES]; f43::PATCH]; f43::PATCH]; 2];
    // A row segment that crosses the image's edge, copied with zeros outside: zeroing
    // all of it for every row, as a fresh array, took 1.5 % of an AVX2 frame in `memset`.
    let mut padded: Segment = [0f32; f43::TILE * LANES + 2];
    for c in 0..cin {
        let xc = x.channel(c);
        // The same pixels `PREFETCH_AHEAD` channels on, a row segment at a time.
        let ahead = x.channel(c + PREFETCH_AHEAD);
        for (q, (slot, (runs, nruns))) in chunks.iter().enumerate() {
            let d = &mut patches[usize::from(tn < (q + 1) * LANES)];
            for run in &runs[..*nruns] {
                let ix0 = (f43::TILE * run.tx) as isize - 1;
                let lo = (-ix0).max(0) as usize;
                let hi = ((f43::TILE * run.len + 2) as isize).min(w as isize - ix0) as usize;
                for (r, dr) in d.iter_mut().enumerate() {
                    // Input columns ix0 .. ix0 + 66 of row 4ty - 1 + r, zero outside: the
                    // row itself where they all lie inside, else a zero-padded copy.
                    let iy = (f43::TILE * run.ty + r) as isize - 1;
                    let mut seg = &ZERO_SEGMENT;
                    if iy >= 0 && iy < h as isize {
                        let start = iy as usize * w + (ix0 + lo as isize) as usize;
                        let pixels = start..start + hi - lo;
                        prefetch(ahead.get(pixels.clone()).unwrap_or(&[]));
                        match xc.get(start..start + padded.len()) {
                            Some(inside) if lo == 0 && hi == padded.len() => {
                                seg = inside.try_into().expect("a segment's length");
                            }
                            _ => {
                                padded[..lo].fill(0.0);
                                padded[lo..hi].copy_from_slice(&xc[pixels]);
                                padded[hi..].fill(0.0);
                                seg = &padded;
                            }
                        }
                    }
                    if run.len == LANES {
                        windows(seg, dr);
                    } else {
                        let mut part: Windows = [[0f32; LANES]; f43::PATCH];
                        windows(seg, &mut part);
                        for (dk, pk) in dr.iter_mut().zip(&part) {
                            dk[run.lane..run.lane + run.len].copy_from_slice(&pk[..run.len]);
                        }
                    }
                }
            }
            let off = slot.start + c * slot.width + slot.column;
            for g in (0..LANES).step_by(GROUP) {
                let at = |i: usize, j: usize| Lanes::<GROUP>::load(&d[i][j][g..]);
                f43::patch_transform(at, |xi, value| {
                    value.store(&mut v[off + xi * xi_stride + g..]);
                });
            }
        }
    }
}

/// F(4x4, 3x3)'s `A^T M A` plus the bias, as [`output`] for F(2x2, 3x3).
///
/// # Safety
/// `out` must be valid for writes at the pixels of tiles `t0 .. t0 + tn` of a
/// (cout, h, w) image; `m` holds `36 * xi_stride(cout, tpad)` values.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) unsafe fn output_4x4(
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
    // The 4x4 pixels of every lane's tile, all of them written for every channel: a
    // fresh array per channel took 0.9 % of an AVX2 frame in `memset`.
    let mut y: TilePixels = [[[0f32; LANES]; f43::TILE]; f43::TILE];
    for q in 0..tn.div_ceil(LANES) {
        let tq = q * LANES;
        let (runs, nruns) = chunk_runs(geo, t0, tn, tq);
        for co in 0..cout {
            let bias = Lanes::<GROUP>::splat(bias.map_or(0.0, |b| b[co]));
            let base = co * tpad + tq;
            for g in (0..LANES).step_by(GROUP) {
                let at = |i: usize, j: usize| {
                    Lanes::<GROUP>::load(&m[base + (i * f43::PATCH + j) * xi_stride + g..])
                };
                f43::tile_transform(at, |a, b, value| (value + bias).store(&mut y[a][b][g..]));
            }
            // SAFETY: the caller guarantees `out` covers channel `co` of the image,
            // whose pixels of these tiles `write_tiles` writes.
            unsafe { write_tiles(out.add(co * plane), geo, &runs[..nruns], &y) };
        }
    }
}

/// The 4x4 pixels `[row][col][lane]` of each lane's F(4x4) tile.
type TilePixels = [[[f32; LANES]; f43::TILE]; f43::TILE];

/// The [`super::Transforms`] of the plain `$input` and `$output` of this module for a
/// tier with `$panel` tiles per panel, compiled for the target features `$features`
/// (none: the build target's baseline) so that their lane loops use the tier's vectors.
macro_rules! plain_transforms {
    ($input:path, $output:path, $panel:expr $(; $features:literal)?) => {{
        /// See `super::InputTransform`.
        ///
        /// # Safety
        /// The CPU must have the tier's features; sizes are bounds-checked.
        $(#[target_feature(enable = $features)])?
        unsafe fn input(
            x: &super::Planes,
            geo: &super::Geometry,
            t0: usize,
            tn: usize,
            tpad: usize,
            cin: usize,
            v: &mut [f32],
        ) {
            $input(x, geo, t0, tn, tpad, cin, v, $panel)
        }

        /// See `super::OutputTransform`.
        ///
        /// # Safety
        /// The CPU must have the tier's features; otherwise as `$output`.
        #[allow(clippy::too_many_arguments)]
        $(#[target_feature(enable = $features)])?
        unsafe fn output(
            m: &[f32],
            out: *mut f32,
            geo: &super::Geometry,
            t0: usize,
            tn: usize,
            tpad: usize,
            cout: usize,
            bias: Option<&[f32]>,
        ) {
            // SAFETY: the caller's guarantees are those of `$output`.
            unsafe { $output(m, out, geo, t0, tn, tpad, cout, bias) }
        }

        super::Transforms { input, output }
    }};
}
pub(super) use plain_transforms;

/// The input columns `4 tx - 1 ..` of one row under the `LANES` tiles of a chunk
/// (zero outside the image).
type Segment = [f32; f43::TILE * LANES + 2];
/// The segment of a row above or below the image.
static ZERO_SEGMENT: Segment = [0f32; f43::TILE * LANES + 2];
/// A segment's 6-pixel windows by column and tile: `[k][l] = seg[4l + k]`.
type Windows = [[f32; LANES]; f43::PATCH];

/// The [`Windows`] of `seg`.
#[inline(always)]
fn windows(seg: &Segment, out: &mut Windows) {
    for l in 0..LANES {
        for k in 0..f43::TILE {
            out[k][l] = seg[f43::TILE * l + k];
        }
    }
    shifted_windows(seg, out);
}

/// Columns 4 and 5 of the windows from columns 0 and 1: they are those of the next tile.
#[inline(always)]
fn shifted_windows(seg: &Segment, out: &mut Windows) {
    for k in 0..2 {
        for l in 0..LANES - 1 {
            out[f43::TILE + k][l] = out[k][l + 1];
        }
        out[f43::TILE + k][LANES - 1] = seg[f43::TILE * LANES + k];
    }
}
