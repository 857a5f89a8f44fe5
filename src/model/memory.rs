//! How much memory a forward pass needs, estimated before anything is
//! allocated, and how much the system has: the caller decides what to refuse.

use crate::model::padding::InputPadder;

/// Bytes of peak resident memory per padded input pixel, plus a fixed part for
/// the weights and the runtime. Measured with `mcstereo bench` (see docs/performance.md, "Memory").
const BYTES_PER_PIXEL: usize = 1600;
const FIXED_BYTES: usize = 400 << 20;

/// What a forward pass on one H x W pair needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Estimate {
    /// The size the pair is padded to, (height, width).
    pub padded: (usize, usize),
    /// Pixels of the padded size.
    pub pixels: usize,
    /// Peak resident bytes, estimated.
    pub peak_bytes: usize,
}

/// The padded size and peak memory of a forward pass on an H x W pair.
pub fn estimate(height: usize, width: usize) -> Estimate {
    let padded = InputPadder::new(height, width).padded();
    let pixels = padded.0.saturating_mul(padded.1);
    Estimate {
        padded,
        pixels,
        peak_bytes: pixels
            .saturating_mul(BYTES_PER_PIXEL)
            .saturating_add(FIXED_BYTES),
    }
}

/// Memory the kernel says is available now (Linux), if it says.
pub fn available_bytes() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
