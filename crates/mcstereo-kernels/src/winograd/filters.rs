//! The filter transforms `U = G g G^T` and the store that makes them on a
//! convolution's first call.

use std::sync::{Mutex, OnceLock, PoisonError};

use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::{f43, Tile, MR};
use crate::with_cpu_slices;

/// A convolution's filters: the raw weights until the first call transforms
/// them, then the transformed ones alone. A model loads faster this way, and
/// a schedule that never reaches an update block never holds that block's
/// transformed filters (with F(4x4), 4x the raw ones: 77 MB for
/// `update_block_2`, which 16 iterations or fewer never run).
pub(super) struct Filters {
    /// (Cout, Cin, 3, 3) f32 on the CPU, until `transformed` is set.
    raw: Mutex<Option<Tensor>>,
    /// `[positions][cout_panels][cin][MR]` (rows past `cout` are zero).
    transformed: OnceLock<Vec<f32>>,
    tile: Tile,
}

impl Filters {
    /// `weight` must be (Cout, Cin, 3, 3) f32 on the CPU (the caller checks).
    pub(super) fn new(weight: &Tensor, tile: Tile) -> Self {
        Self {
            raw: Mutex::new(Some(weight.clone())),
            transformed: OnceLock::new(),
            tile,
        }
    }

    /// Whether a call has transformed the filters yet.
    pub(super) fn is_transformed(&self) -> bool {
        self.transformed.get().is_some()
    }

    /// The transformed filters, made now on the first call. No lock is held
    /// while transforming: the transform runs on the pool, whose threads may
    /// take up another first call of the same convolution while they wait
    /// (two callers sharing one model, or clones of it), and a held lock
    /// would deadlock them. Two such calls transform twice; the first to
    /// finish is kept.
    pub(super) fn transformed(&self) -> Result<&[f32]> {
        if let Some(u) = self.transformed.get() {
            return Ok(u);
        }
        let raw = self.lock_raw().clone();
        if let Some(weight) = raw {
            let u = transform(&weight, self.tile)?;
            // Losing the race leaves the winner's (identical) filters.
            let _ = self.transformed.set(u);
            *self.lock_raw() = None;
        }
        // Set by this call or, when `raw` was already gone, by the call that
        // set it before letting them go.
        match self.transformed.get() {
            Some(u) => Ok(u),
            None => candle_core::bail!("Conv3x3: filters lost before they were transformed"),
        }
    }

    fn lock_raw(&self) -> std::sync::MutexGuard<'_, Option<Tensor>> {
        // Nothing panics while holding the lock, and the data is a plain tensor.
        self.raw.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// `weight` (Cout, Cin, 3, 3) transformed for `tile`, in `U`'s layout.
fn transform(weight: &Tensor, tile: Tile) -> Result<Vec<f32>> {
    let (cout, cin, _, _) = weight.dims4()?;
    with_cpu_slices([weight], "Conv3x3", |[g]| match tile {
        Tile::F2x2 => transformed_filters(g, cout, cin, transform_filter),
        Tile::F4x4 => transformed_filters(g, cout, cin, transform_filter_4x4),
    })
}

/// `G g G^T` of one 3x3 filter (row-major), with Winograd's
/// `G = [1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1]`, in f64 and rounded once
/// to f32, so that the weights carry no error of their own into the
/// products. The terms with a zero coefficient are left out: adding a zero
/// changes nothing but the sign of an exact zero.
fn transform_filter(g: &[f32]) -> [f32; 16] {
    // `G v` for a column or row `v` of three values.
    let apply = |v: [f64; 3]| {
        let half = v.map(|x| 0.5 * x);
        [
            v[0],
            half[0] + half[1] + half[2],
            half[0] - half[1] + half[2],
            v[2],
        ]
    };
    let at = |i: usize| g[i] as f64;
    // G g: one column of g at a time.
    let cols: [[f64; 4]; 3] = std::array::from_fn(|j| apply([at(j), at(3 + j), at(6 + j)]));
    // (G g) G^T: one row of G g at a time.
    let mut u = [0f32; 16];
    for i in 0..4 {
        let row = apply([cols[0][i], cols[1][i], cols[2][i]]);
        for j in 0..4 {
            u[i * 4 + j] = row[j] as f32;
        }
    }
    u
}

/// `G g G^T` of one 3x3 filter (row-major) for F(4x4, 3x3), rounded once to
/// f32. `G` is `G' / 24` with the integer `G'` below: `G' g G'^T` in f64 and
/// one multiply by 1/576, because a division per value (`f43::filter_transform`)
/// costs far more than a multiply, on every filter of a model's load.
fn transform_filter_4x4(g: &[f32]) -> [f32; f43::POSITIONS] {
    // G' v for a column or row `v` of three values.
    let apply = |[a, b, c]: [f64; 3]| {
        let (even, odd) = (a + c, b);
        [
            6.0 * a,
            -4.0 * (even + odd),
            -4.0 * (even - odd),
            a + 2.0 * b + 4.0 * c,
            a - 2.0 * b + 4.0 * c,
            24.0 * c,
        ]
    };
    let at = |i: usize| g[i] as f64;
    let cols: [[f64; f43::PATCH]; 3] =
        std::array::from_fn(|j| apply([at(j), at(3 + j), at(6 + j)]));
    let mut u = [0f32; f43::POSITIONS];
    for i in 0..f43::PATCH {
        let row = apply([cols[0][i], cols[1][i], cols[2][i]]);
        for j in 0..f43::PATCH {
            u[i * f43::PATCH + j] = (row[j] * (1.0 / 576.0)) as f32;
        }
    }
    u
}

/// The filters `g` (Cout, Cin, 3, 3) transformed by `transform` into `U`'s layout
/// `[P][cout_panels][cin][MR]`, zero past `cout`. This was most of a model's
/// load time before it moved to the first call (its 3x3 convolutions hold 80
/// % of the weights), so the panels are shared among the pool's threads, each
/// writing its own P runs of `U`.
fn transformed_filters<const P: usize>(
    g: &[f32],
    cout: usize,
    cin: usize,
    transform: fn(&[f32]) -> [f32; P],
) -> Vec<f32> {
    let panels = cout.div_ceil(MR);
    let panel_len = cin * MR;
    let mut u = vec![0f32; P * panels * panel_len];
    let mut runs: Vec<Vec<&mut [f32]>> = (0..panels).map(|_| Vec::with_capacity(P)).collect();
    for plane in u.chunks_mut(panels * panel_len) {
        for (panel, run) in runs.iter_mut().zip(plane.chunks_mut(panel_len)) {
            panel.push(run);
        }
    }
    runs.into_par_iter().enumerate().for_each(|(cp, mut run)| {
        for r in 0..MR.min(cout - cp * MR) {
            let co = cp * MR + r;
            for ci in 0..cin {
                let k = (co * cin + ci) * 9;
                for (xi, v) in transform(&g[k..k + 9]).into_iter().enumerate() {
                    run[xi][ci * MR + r] = v;
                }
            }
        }
    });
    u
}
