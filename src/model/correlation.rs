//! The 1-D correlation volume, its disparity-axis pyramid, and the initial
//! hypotheses taken from it.

use candle_core::{Result, Tensor, D};

use mcstereo_kernels as kernels;

pub use mcstereo_kernels::correlation_volume;

/// The volume and its pyramid along the disparity axis, stored per pixel
/// (B, H, W, depth_l) so that one pixel's costs are contiguous for the lookup.
#[derive(Debug, Clone)]
pub struct CostPyramid {
    pub levels: Vec<Tensor>,
}

impl CostPyramid {
    /// Level l + 1 averages neighbouring pairs of level l (avg_pool over [1, 2]).
    pub fn new(volume: &Tensor, num_levels: usize) -> Result<Self> {
        let mut level = kernels::channels_last(volume)?;
        let mut levels = Vec::with_capacity(num_levels);
        for _ in 1..num_levels {
            let (b, h, w, d) = level.dims4()?;
            let next = level
                .narrow(3, 0, d / 2 * 2)?
                .reshape((b, h, w, d / 2, 2))?
                .mean(D::Minus1)?;
            levels.push(level);
            level = next;
        }
        levels.push(level);
        Ok(Self { levels })
    }
}

/// The K indices of the largest `softmax_d(volume)`, largest first, ties to the
/// lower index, as float disparities (B, K, H, W).
pub fn initial_hypotheses(volume: &Tensor, peaks: usize) -> Result<Tensor> {
    let prob = kernels::softmax_channels(volume)?;
    kernels::topk_channels(&prob, peaks)?.to_dtype(volume.dtype())
}
