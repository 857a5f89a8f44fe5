//! Per-pixel top-k over the channel dimension (the disparity peaks).
//!
//! Ties go to the lower channel index. candle's `arg_sort_last_dim` happens to
//! be stable on the CPU (it uses `sort_by`) but is documented as unstable and is
//! a bitonic sort on CUDA, so the reference does not rely on it.

use super::{cpu_slice, route, rows_per_image_row, Route, Takes};
use candle_core::{bail, CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

fn check_shapes(x: &Tensor, k: usize) -> Result<(usize, usize, usize, usize)> {
    let (b, c, h, w) = x.dims4()?;
    if k == 0 || k > c {
        bail!("topk_channels: k = {k} must be in 1..={c}");
    }
    if b * h * w == 0 {
        bail!("topk_channels: empty input {:?}", x.dims());
    }
    Ok((b, c, h, w))
}

/// Indices (u32, shape (B,k,H,W)) of the `k` largest values over C of `x`
/// (B,C,H,W), largest first, ties broken toward the lower index. NaNs are not
/// supported (torch would rank them first).
pub fn topk_channels(x: &Tensor, k: usize) -> Result<Tensor> {
    check_shapes(x, k)?;
    if route(&[x], Takes::F32) != Route::F32 {
        return topk_channels_reference(x, k);
    }
    x.contiguous()?.apply_op1_no_bwd(&TopkChannels { k })
}

struct TopkChannels {
    k: usize,
}

/// Inserts (`v`, `c`) into the descending list `vals`/`idx` holding `filled`
/// entries (capacity `vals.len()`). Strict comparisons keep an earlier (lower)
/// channel ahead of a later one with the same value.
#[inline]
fn insert(vals: &mut [f32], idx: &mut [u32], filled: usize, v: f32, c: u32) {
    let k = vals.len();
    let mut slot = filled;
    while slot > 0 && v > vals[slot - 1] {
        slot -= 1;
    }
    if slot >= k {
        return;
    }
    let end = filled.min(k - 1);
    vals.copy_within(slot..end, slot + 1);
    idx.copy_within(slot..end, slot + 1);
    vals[slot] = v;
    idx[slot] = c;
}

impl CustomOp1 for TopkChannels {
    fn name(&self) -> &'static str {
        "topk_channels"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let src = cpu_slice::<f32>(s, l, self.name())?;
        let (b, c, h, w) = l.shape().dims4()?;
        let k = self.k;
        let mut out = vec![0u32; b * k * h * w];
        let tasks = rows_per_image_row(&mut out, b, k, h, w);
        tasks.into_par_iter().enumerate().for_each(|(t, mut rows)| {
            let (bi, y) = (t / h, t % h);
            // Running top-k list per pixel, streaming over channels so each
            // channel row is read contiguously.
            let mut vals = vec![0f32; w * k];
            let mut idx = vec![0u32; w * k];
            for ch in 0..c {
                let row = &src[((bi * c + ch) * h + y) * w..][..w];
                let filled = ch.min(k);
                for (x, &v) in row.iter().enumerate() {
                    let span = x * k..(x + 1) * k;
                    insert(
                        &mut vals[span.clone()],
                        &mut idx[span],
                        filled,
                        v,
                        ch as u32,
                    );
                }
            }
            for (slot, out_row) in rows.iter_mut().enumerate() {
                for (x, o) in out_row.iter_mut().enumerate() {
                    *o = idx[x * k + slot];
                }
            }
        });
        Ok((CpuStorage::U32(out), Shape::from((b, k, h, w))))
    }
}

/// Candle-ops version of [`topk_channels`]: k rounds of "first index holding the
/// max among channels not yet taken". Built from max/eq/min only, so the tie
/// rule does not depend on how a backend's argmax breaks ties.
pub fn topk_channels_reference(x: &Tensor, k: usize) -> Result<Tensor> {
    let (_, c, _, _) = check_shapes(x, k)?;
    let dev = x.device();
    let shape = x.shape();
    let chan = Tensor::arange(0u32, c as u32, dev)?
        .reshape((1, c, 1, 1))?
        .broadcast_as(shape)?
        .contiguous()?;
    let no_chan = Tensor::full(c as u32, shape, dev)?;
    let neg_inf = Tensor::full(f32::NEG_INFINITY, shape, dev)?.to_dtype(x.dtype())?;
    // `taken` keeps -inf inputs selectable after the chosen ones are set to -inf.
    let mut taken = Tensor::zeros(shape, DType::U8, dev)?;
    let mut vals = x.clone();
    let mut picks = Vec::with_capacity(k);
    for _ in 0..k {
        let max = vals.max_keepdim(1)?;
        let candidates = vals.broadcast_eq(&max)?.mul(&taken.eq(0.0)?)?;
        let pick = candidates.where_cond(&chan, &no_chan)?.min_keepdim(1)?;
        let hit = chan.broadcast_eq(&pick)?;
        taken = (taken + &hit)?;
        vals = hit.where_cond(&neg_inf, &vals)?;
        picks.push(pick);
    }
    Tensor::cat(&picks, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn both(x: &Tensor, k: usize) -> Result<(Vec<u32>, Vec<u32>)> {
        let got = topk_channels(x, k)?.flatten_all()?.to_vec1()?;
        let want = topk_channels_reference(x, k)?.flatten_all()?.to_vec1()?;
        Ok((got, want))
    }

    #[test]
    fn matches_reference_on_random_inputs() -> Result<()> {
        for &(b, c, h, w, k) in &[
            (1, 1, 1, 1, 1),
            (2, 48, 5, 7, 4),
            (2, 9, 3, 11, 9),
            (1, 24, 4, 3, 2),
        ] {
            let x = Tensor::randn(0f32, 1., (b, c, h, w), &Device::Cpu)?;
            let out = topk_channels(&x, k)?;
            assert_eq!(out.dims(), &[b, k, h, w]);
            assert_eq!(out.dtype(), DType::U32);
            let (got, want) = both(&x, k)?;
            assert_eq!(got, want, "shape {:?} k {k}", (b, c, h, w));
        }
        Ok(())
    }

    #[test]
    fn matches_reference_with_many_ties() -> Result<()> {
        // Values from {0,1,2} make ties at every rank.
        let x = Tensor::rand(0f32, 3., (2, 10, 3, 5), &Device::Cpu)?.floor()?;
        let (got, want) = both(&x, 6)?;
        assert_eq!(got, want);
        let t = x.transpose(2, 3)?.contiguous()?.transpose(2, 3)?;
        assert_eq!(topk_channels(&t, 6)?.flatten_all()?.to_vec1::<u32>()?, want);
        Ok(())
    }

    #[test]
    fn ties_go_to_lower_index() -> Result<()> {
        let zeros = Tensor::zeros((1, 5, 1, 1), DType::F32, &Device::Cpu)?;
        let (got, want) = both(&zeros, 3)?;
        assert_eq!(got, vec![0, 1, 2]);
        assert_eq!(want, vec![0, 1, 2]);
        let x = Tensor::new(&[1f32, 3., 3., f32::NEG_INFINITY, 1., 3.], &Device::Cpu)?
            .reshape((1, 6, 1, 1))?;
        let (got, want) = both(&x, 6)?;
        assert_eq!(got, vec![1, 2, 5, 0, 4, 3]);
        assert_eq!(want, got);
        Ok(())
    }

    #[test]
    fn hand_checked_two_pixels() -> Result<()> {
        // Pixel 0 sees channels [0.5, -1, 2, 0.7], pixel 1 sees [3, 2, 1, 0].
        let x = Tensor::new(&[0.5f32, 3., -1., 2., 2., 1., 0.7, 0.], &Device::Cpu)?
            .reshape((1, 4, 1, 2))?;
        let (got, want) = both(&x, 2)?;
        // Layout (k, w): first peaks [2, 0], second peaks [3, 1].
        assert_eq!(got, vec![2, 0, 3, 1]);
        assert_eq!(want, got);
        Ok(())
    }

    #[test]
    fn rejects_bad_k() -> Result<()> {
        let x = Tensor::zeros((1, 3, 2, 2), DType::F32, &Device::Cpu)?;
        assert!(topk_channels(&x, 0).is_err());
        assert!(topk_channels(&x, 4).is_err());
        assert!(topk_channels(&x.flatten_all()?, 1).is_err());
        Ok(())
    }
}
