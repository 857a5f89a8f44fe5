//! Refusing inputs that would not fit in memory, before allocating anything.

use crate::error::{Error, Result};
use crate::model::padding::InputPadder;

/// Bytes of peak resident memory per padded input pixel, plus a fixed part for
/// the weights and the runtime. Measured with `mcstereo bench` (see README.md).
const BYTES_PER_PIXEL: usize = 1600;
const FIXED_BYTES: usize = 400 << 20;

/// The peak memory a forward pass on an H x W pair needs, estimated.
pub fn estimated_peak_bytes(height: usize, width: usize) -> usize {
    let (h, w) = InputPadder::new(height, width).padded();
    h.saturating_mul(w)
        .saturating_mul(BYTES_PER_PIXEL)
        .saturating_add(FIXED_BYTES)
}

/// Memory the kernel says is available now (Linux), if it says.
pub fn available_bytes() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Refuses a size whose padded pixel count exceeds `max_pixels`, or, without a
/// limit, whose estimated peak exceeds the memory available.
pub fn check(height: usize, width: usize, max_pixels: Option<usize>) -> Result<()> {
    let (h, w) = InputPadder::new(height, width).padded();
    let pixels = h.saturating_mul(w);
    let estimate = estimated_peak_bytes(height, width);
    let gib = |b: usize| b as f64 / (1u64 << 30) as f64;
    match (max_pixels, available_bytes()) {
        (Some(max), _) if pixels > max => Err(Error::input(format!(
            "{width}x{height} pads to {w}x{h} = {pixels} pixels, over --max-pixels {max} (needs about {:.1} GiB)",
            gib(estimate)
        ))),
        (None, Some(available)) if estimate > available => Err(Error::input(format!(
            "{width}x{height} needs about {:.1} GiB but {:.1} GiB is available; downscale the images, or pass --max-pixels {pixels} to try anyway",
            gib(estimate),
            gib(available)
        ))),
        _ => Ok(()),
    }
}
