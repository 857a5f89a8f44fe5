//! `--max-pixels`: refusing a pair that would not fit in memory, before any
//! pixel is decoded.

use anyhow::{bail, Result};
use mcstereo::model::memory::{available_bytes, estimate};

/// Refuses a size whose padded pixel count exceeds `--max-pixels`, or,
/// without the flag, whose estimated peak exceeds the memory available now.
pub fn check_fits(height: usize, width: usize, max_pixels: Option<usize>) -> Result<()> {
    let need = estimate(height, width);
    let (h, w) = need.padded;
    let gib = |b: usize| b as f64 / (1u64 << 30) as f64;
    match (max_pixels, available_bytes()) {
        (Some(max), _) if need.pixels > max => bail!(
            "{width}x{height} pads to {w}x{h} = {} pixels, over --max-pixels {max} (needs about {:.1} GiB)",
            need.pixels,
            gib(need.peak_bytes)
        ),
        (None, Some(available)) if need.peak_bytes > available => bail!(
            "{width}x{height} needs about {:.1} GiB but {:.1} GiB is available; downscale the images, or pass --max-pixels {} to try anyway",
            gib(need.peak_bytes),
            gib(available),
            need.pixels
        ),
        _ => Ok(()),
    }
}
