//! `--max-pixels`: refusing a pair that would not fit in memory, before any
//! pixel is decoded.

use anyhow::{anyhow, Result};
use mcstereo::memory::{self, estimate};

/// Refuses a size whose padded pixel count exceeds `--max-pixels`, or,
/// without the flag, whose estimated peak exceeds this process's memory
/// budget (the library's [`memory::check_fits`], with the way out in the message).
pub fn check_fits(height: usize, width: usize, max_pixels: Option<usize>) -> Result<()> {
    memory::check_fits(height, width, max_pixels).map_err(|e| match max_pixels {
        Some(_) => anyhow!("{e}: raise --max-pixels to try anyway"),
        None => anyhow!(
            "{e}; downscale the images, or pass --max-pixels {} to try anyway",
            estimate(height, width).pixels
        ),
    })?;
    Ok(())
}
