//! Multi-peak lookup: a window of the cost pyramid around each hypothesis.

use candle_core::{Result, Tensor};

use crate::model::correlation::CostPyramid;
use mcstereo_kernels as kernels;

/// What the update block and the cost refinement read at one iteration.
#[derive(Debug, Clone)]
pub struct Lookup {
    /// For each peak: [level-0 window, level-1 window], (B, 2 (2r+1) K, H, W).
    pub corr: Tensor,
    /// The level-0 windows only, peak-major, (B, (2r+1) K, H, W).
    pub local_cost: Tensor,
}

impl CostPyramid {
    /// The multi-peak lookup: samples `2r + 1` costs around each hypothesis
    /// of `disp_topk` (B, K, H, W) at both pyramid levels, with linear
    /// interpolation and zeros outside the volume.
    pub fn lookup(&self, disp_topk: &Tensor, radius: usize) -> Result<Lookup> {
        let [level0, level1] = self.levels.as_slice() else {
            candle_core::bail!(
                "the lookup needs a 2-level pyramid, got {}",
                self.levels.len()
            )
        };
        let corr = kernels::window_gather(level0, level1, disp_topk, radius)?;
        let (b, _, h, w) = corr.dims4()?;
        let (k, window) = (disp_topk.dim(1)?, 2 * radius + 1);
        let local_cost = corr
            .reshape((b, k, 2, window, h, w))?
            .narrow(2, 0, 1)?
            .reshape((b, k * window, h, w))?;
        Ok(Lookup { corr, local_cost })
    }
}
