//! Convex upsampling of the 1/4-resolution disparity to full resolution.

use candle_core::{Result, Tensor};

use mcstereo_kernels as kernels;

/// Each full-resolution pixel is a softmax-weighted mix of the 3x3 neighbourhood
/// of `factor * disp` around its coarse cell; `mask` (B, 9 f^2, h, w) holds the
/// weights' logits. Returns (B, 1, f h, f w).
pub fn upsample_disparity(disp: &Tensor, mask: &Tensor, factor: usize) -> Result<Tensor> {
    kernels::convex_upsample(disp, mask, factor)
}
