//! `x · w (+ bias) (then GELU)` for the ConvNeXt MLPs in f32, with the weights
//! packed once when the model is built.
//!
//! `gemm` packs both operands again on every call, and its output went
//! through a second pass for the bias and the GELU. Here the weights are kept
//! in panels of [`NR`] columns, each (row tile, panel) product is summed in
//! registers straight from the row-major `x`, and a block's bias and GELU run
//! while its rows are still in cache.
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
#[cfg(all(test, target_arch = "x86_64"))]
mod tests;

use std::sync::Arc;

use candle_core::{bail, Result, Tensor};

use crate::isa::{Isa, Tier};
#[cfg(target_arch = "x86_64")]
use crate::{gelu_fn, with_cpu_slice_list, written};
use crate::{route, with_cpu_slices, Route, Takes};

/// Columns per weight panel: two AVX2 registers.
const NR: usize = 16;
/// The longest sum gemm does in one pass (see the module comment).
const MAX_K: usize = 512;
/// Rows per block: each weight panel is read from L1 by the block's row
/// tiles in turn, and the block's bias and GELU run while it is in cache.
#[cfg(target_arch = "x86_64")]
const BLOCK_ROWS: usize = 48;

/// A linear layer's weight, `(k, n)` (input by output channels).
#[derive(Debug, Clone)]
pub struct Dense {
    weight_t: Tensor,
    /// `panels[(p * k + kk) * NR + j] = weight_t[kk][p * NR + j]`, where this tier has a
    /// kernel (`weight_t` stays for the shapes that take gemm); shared by clones, as the
    /// tensors are.
    panels: Option<Arc<[f32]>>,
    tier: Tier,
}

impl Dense {
    /// `weight_t` is `(k, n)`, as `x · weight_t` multiplies.
    pub fn new(weight_t: Tensor, tier: Tier) -> Result<Self> {
        let (k, n) = weight_t.dims2()?;
        let packs = cfg!(target_arch = "x86_64")
            && tier.isa() == Isa::Avx2
            && route(&[&weight_t], Takes::F32) == Route::F32
            && k <= MAX_K
            && n.is_multiple_of(NR);
        let panels = if packs {
            Some(with_cpu_slices(
                [&weight_t],
                "Dense",
                |[w]: [&[f32]; 1]| Arc::from(pack(w, k, n)),
            )?)
        } else {
            None
        };
        Ok(Self {
            weight_t,
            panels,
            tier,
        })
    }

    /// `x · w` for `x` of `(m, k)`, then `+ bias` and GELU (erf) where asked.
    pub fn forward(&self, x: &Tensor, bias: Option<&Tensor>, gelu: bool) -> Result<Tensor> {
        if gelu && bias.is_none() {
            bail!("Dense: GELU comes after a bias");
        }
        let (m, k) = x.dims2()?;
        let packed = self.panels.as_ref().filter(|_| {
            k == self.weight_t.dim(0).unwrap_or(0)
                && one_pass_in_gemm(m, k, self.weight_t.dim(1).unwrap_or(0))
                && x.is_contiguous()
                && route(&[x], Takes::F32) == Route::F32
                && bias.is_none_or(|b| route(&[b], Takes::F32) == Route::F32)
        });
        match packed {
            #[cfg(target_arch = "x86_64")]
            Some(panels) => self.packed(x, panels, bias, gelu, m),
            _ => self.by_gemm(x, bias, gelu),
        }
    }

    fn by_gemm(&self, x: &Tensor, bias: Option<&Tensor>, gelu: bool) -> Result<Tensor> {
        let y = crate::matmul(x, &self.weight_t)?;
        match bias {
            Some(b) => crate::bias_add(y, b, gelu, self.tier),
            None => Ok(y),
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn packed(
        &self,
        x: &Tensor,
        panels: &[f32],
        bias: Option<&Tensor>,
        gelu: bool,
        m: usize,
    ) -> Result<Tensor> {
        let (k, n) = self.weight_t.dims2()?;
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
                let r0 = at / n;
                let rows = out.len() / n;
                let xs = &x[r0 * k..(r0 + rows) * k];
                let out = out.as_mut_ptr().cast::<f32>();
                // SAFETY: the tier is AVX2 (`new` packed only then), which this CPU runs;
                // `xs` holds `rows` rows of k, `panels` n / NR panels of k x NR, `out`
                // room for rows x n.
                unsafe { avx2::block(xs, rows, k, panels, n, bias, out) };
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

/// Whether gemm sums an (m, k) x (k, n) product as one pass over `k` per output, with the
/// general kernels (see the module comment).
fn one_pass_in_gemm(m: usize, k: usize, n: usize) -> bool {
    (3..=MAX_K).contains(&k) && m >= 2 && n >= 2 && m * n > 256
}

/// `w` (k x n, row-major) in panels of NR columns, each k x NR.
fn pack(w: &[f32], k: usize, n: usize) -> Vec<f32> {
    let mut panels = Vec::with_capacity(k * n);
    for p in 0..n / NR {
        for row in w.chunks_exact(n).take(k) {
            panels.extend_from_slice(&row[p * NR..(p + 1) * NR]);
        }
    }
    panels
}
