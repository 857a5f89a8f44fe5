//! `x · w (+ bias) (then GELU)` for the ConvNeXt MLPs in f32, with the weights
//! packed once when the model is built.
//!
//! `gemm` packs both operands again on every call, and its output went
//! through a second pass for the bias and the GELU. Here the weights are kept
//! in panels of two registers' width, each (row tile, panel) product is summed
//! in registers straight from the row-major `x`, and a block's bias and GELU
//! run while its rows are still in cache. AVX-512 and AVX2 have a micro-kernel
//! each.
//!
//! The bits are gemm's (the tests compare them): gemm sums each output over
//! `k` in order with one FMA per product, from zero, in blocks of at least
//! 512 (`gemm_common::cache::kernel_params`), so for `k <= 512` its sum is
//! this one pass. It sums otherwise only for the shapes it sends to its
//! matrix-vector and small-matrix paths (`k <= 2`, a single row or column,
//! at most 256 outputs). Those shapes, larger `k`, column counts that are
//! not whole panels and the other tiers take gemm ([`crate::matmul`]) and
//! [`crate::bias_add`].

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(all(test, target_arch = "x86_64"))]
mod tests;

use std::sync::Arc;

use candle_core::{bail, Result, Tensor};

use crate::isa::Tier;
use crate::{gelu_fn, route, with_cpu_slice_list, with_cpu_slices, written, Route, Takes};

/// The longest sum gemm does in one pass (see the module comment).
const MAX_K: usize = 512;
/// Rows per block (a multiple of every tier's tile rows): each weight panel is
/// read from L1 by the block's row tiles in turn, and the block's bias and
/// GELU run while it is in cache.
const BLOCK_ROWS: usize = 48;

/// `tile(k, x, w, bias, out, ldo)`: R rows of `x` (stride k) times a k x nr weight panel
/// `w`, plus `bias` (nr values, if any), into R rows of nr of `out` at stride `ldo`; R is
/// the tile's place in [`Code::tiles`] plus one.
/// Safety: the CPU runs the tile's tier; `x` holds R rows of k, `w` k x nr values; `out`
/// takes writes of R rows of nr at stride `ldo`.
type Tile = unsafe fn(usize, &[f32], &[f32], Option<&[f32]>, *mut f32, usize);

/// One tier's micro-kernels and their panel width.
struct Code {
    /// Columns per weight panel.
    nr: usize,
    /// The tiles of 1, 2, .. rows, up to the tier's tile height.
    tiles: &'static [Tile],
}

impl std::fmt::Debug for Code {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Code {{ nr: {}, rows: {} }}", self.nr, self.tiles.len())
    }
}

/// The micro-kernel of `tier`, where it has one.
fn code(tier: Tier) -> Option<&'static Code> {
    crate::isa::dispatch!(tier => {
        avx512: Some(&avx512::CODE),
        avx2: Some(&avx2::CODE),
        neon: None,
        simd128: None,
        portable: None,
    })
}

/// A linear layer's weight, `(k, n)` (input by output channels).
#[derive(Debug, Clone)]
pub struct Dense {
    weight_t: Tensor,
    /// The weight in the tier's panels (`pack`), where the tier has a kernel; `weight_t`
    /// stays for the shapes that take gemm. Shared by clones, as the tensors are.
    packed: Option<(&'static Code, Arc<[f32]>)>,
    tier: Tier,
}

impl Dense {
    /// `weight_t` is `(k, n)`, as `x · weight_t` multiplies.
    pub fn new(weight_t: Tensor, tier: Tier) -> Result<Self> {
        let (k, n) = weight_t.dims2()?;
        let code = code(tier).filter(|c| {
            route(&[&weight_t], Takes::F32) == Route::F32 && k <= MAX_K && n.is_multiple_of(c.nr)
        });
        let packed = match code {
            Some(c) => Some((
                c,
                with_cpu_slices([&weight_t], "Dense", |[w]: [&[f32]; 1]| {
                    Arc::from(pack(w, k, n, c.nr))
                })?,
            )),
            None => None,
        };
        Ok(Self {
            weight_t,
            packed,
            tier,
        })
    }

    /// `x · w` for `x` of `(m, k)`, then `+ bias` and GELU (erf) where asked.
    pub fn forward(&self, x: &Tensor, bias: Option<&Tensor>, gelu: bool) -> Result<Tensor> {
        if gelu && bias.is_none() {
            bail!("Dense: GELU comes after a bias");
        }
        let (m, k) = x.dims2()?;
        let n = self.weight_t.dim(1)?;
        let packed = self.packed.as_ref().filter(|_| {
            k == self.weight_t.dim(0).unwrap_or(0)
                && one_pass_in_gemm(m, k, n)
                && x.is_contiguous()
                && route(&[x], Takes::F32) == Route::F32
                && bias.is_none_or(|b| route(&[b], Takes::F32) == Route::F32)
        });
        match packed {
            Some((code, panels)) => self.by_panels(code, panels, x, bias, gelu),
            None => self.by_gemm(x, bias, gelu),
        }
    }

    fn by_gemm(&self, x: &Tensor, bias: Option<&Tensor>, gelu: bool) -> Result<Tensor> {
        let y = crate::matmul(x, &self.weight_t)?;
        match bias {
            Some(b) => crate::bias_add(y, b, gelu, self.tier),
            None => Ok(y),
        }
    }

    fn by_panels(
        &self,
        code: &Code,
        panels: &[f32],
        x: &Tensor,
        bias: Option<&Tensor>,
        gelu: bool,
    ) -> Result<Tensor> {
        let (m, k) = x.dims2()?;
        let n = self.weight_t.dim(1)?;
        if let Some(b) = bias {
            let values = b.dims1()?;
            if values != n {
                bail!("Dense: bias of {values} values for {n} outputs");
            }
        }
        let gelu = gelu.then(|| gelu_fn::<f32>(self.tier));
        let inputs: Vec<&Tensor> = std::iter::once(x).chain(bias).collect();
        let y = with_cpu_slice_list(&inputs, "Dense", |slices: &[&[f32]]| {
            let (x, bias) = (slices[0], slices.get(1).copied());
            let fill = |at: usize, out: &mut [std::mem::MaybeUninit<f32>]| {
                let (r0, rows) = (at / n, out.len() / n);
                let out = out.as_mut_ptr().cast::<f32>();
                let xs = &x[r0 * k..(r0 + rows) * k];
                // SAFETY: `code` is this tier's (see `code`), which this CPU runs; `panels`
                // are `pack`'s of the (k, n) weight, `bias` n values (checked), `out` room
                // for rows x n.
                unsafe { block(code, xs, k, panels, bias, out) };
                if let Some(gelu) = gelu {
                    // SAFETY: `block` wrote all rows x n values of `out`; the GELU is
                    // the tier's, which this CPU runs.
                    unsafe { gelu(std::slice::from_raw_parts_mut(out, rows * n)) };
                }
            };
            // SAFETY: each chunk is whole rows, and `block` writes every value of them.
            unsafe { written(m * n, BLOCK_ROWS * n, fill) }
        })?;
        Tensor::from_vec(y, (m, n), &candle_core::Device::Cpu)
    }
}

/// `out = xs · w (+ bias)` for the rows of `xs` (k each): each weight panel in turn, times
/// each tile of rows.
///
/// # Safety
/// `code` is the micro-kernels of a tier this CPU runs; `panels` holds the panels of
/// [`pack`] (k x n in all), `bias` (if any) n values, and `out` must be valid for writes of
/// `xs.len() / k * n` values.
unsafe fn block(
    code: &Code,
    xs: &[f32],
    k: usize,
    panels: &[f32],
    bias: Option<&[f32]>,
    out: *mut f32,
) {
    let (nr, height) = (code.nr, code.tiles.len());
    let (rows, n) = (xs.len() / k, panels.len() / k);
    for p in 0..n / nr {
        let w = &panels[p * k * nr..(p + 1) * k * nr];
        let b = bias.map(|b| &b[p * nr..(p + 1) * nr]);
        for r0 in (0..rows).step_by(height) {
            // SAFETY: rows r0 .. r0 + R of `out`, columns p * nr .. + nr (see above).
            let o = unsafe { out.add(r0 * n + p * nr) };
            // SAFETY: `xs` from row r0 holds R rows of k, `w` k x nr; the tier is the CPU's.
            unsafe { code.tiles[(rows - r0).min(height) - 1](k, &xs[r0 * k..], w, b, o, n) };
        }
    }
}

/// Whether gemm sums an (m, k) x (k, n) product as one pass over `k` per output, with the
/// general kernels (see the module comment).
fn one_pass_in_gemm(m: usize, k: usize, n: usize) -> bool {
    (3..=MAX_K).contains(&k) && m >= 2 && n >= 2 && m * n > 256
}

/// `w` (k x n, row-major) in panels of `nr` columns, each k x nr:
/// `panels[(p * k + kk) * nr + j] = w[kk][p * nr + j]`.
fn pack(w: &[f32], k: usize, n: usize, nr: usize) -> Vec<f32> {
    let mut panels = Vec::with_capacity(k * n);
    for p in 0..n / nr {
        for row in w.chunks_exact(n).take(k) {
            panels.extend_from_slice(&row[p * nr..(p + 1) * nr]);
        }
    }
    panels
}
