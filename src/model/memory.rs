//! How much memory a forward pass needs, estimated before anything is
//! allocated, and the refusal of a size that does not fit this process's
//! budget ([`super::budget`]) or a caller's cap on the pixels.

use std::sync::atomic::{AtomicUsize, Ordering};

use super::budget::{budget, release_free_heap, Budget};
use crate::error::{Error, Result};
use crate::model::config::{Config, FeatureExtractor};
use crate::model::padding::InputPadder;

/// Bytes of peak resident memory per padded input pixel, plus a fixed part for
/// the weights and the runtime: an upper bound that `tests/memory.rs` checks
/// against real runs (docs/reliability.md, "The memory budget").
const BYTES_PER_PIXEL: usize = 1600;
const FIXED_BYTES: usize = 400 << 20;
/// The same for the ResNet encoders (`feature_extractor = "resnet"`), whose
/// stem and `layer1` hold 64-channel maps at full resolution. Peak RSS with
/// f64 features (`mcstereo bench`, 2 threads): 0.75 GB at 256x448, 1.49 GB
/// at 480x640, 2.25 GB at 384x1248, about 3.9 kB a pixel past 0.3 GB; the
/// bound adds a fifth. Not yet checked by `tests/memory.rs`'s ulimit runs.
const RESNET_BYTES_PER_PIXEL: usize = 4800;

/// Bytes per input pixel of one copy of a pair as f32 planes (2 images, 3 channels).
const PAIR_BYTES_PER_PIXEL: usize = 2 * 3 * 4;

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

/// The padded size and peak memory of a forward pass of the released
/// (ConvNeXt) model on an H x W pair.
pub fn estimate(height: usize, width: usize) -> Estimate {
    estimate_per_pixel(height, width, BYTES_PER_PIXEL)
}

/// [`estimate`] for the model of `cfg`.
pub fn estimate_for(cfg: &Config, height: usize, width: usize) -> Estimate {
    let per_pixel = match cfg.feature_extractor {
        FeatureExtractor::ConvNext => BYTES_PER_PIXEL,
        FeatureExtractor::ResNet => RESNET_BYTES_PER_PIXEL,
    };
    estimate_per_pixel(height, width, per_pixel)
}

fn estimate_per_pixel(height: usize, width: usize, per_pixel: usize) -> Estimate {
    let padded = InputPadder::new(height, width).padded();
    let pixels = padded.0.saturating_mul(padded.1);
    Estimate {
        padded,
        pixels,
        peak_bytes: pixels.saturating_mul(per_pixel).saturating_add(FIXED_BYTES),
    }
}

/// Refuses, with [`Error::Memory`], an H x W pair whose padded pixel count
/// exceeds `max_pixels`, or, without a cap, whose estimated peak exceeds the
/// budget of this process now; gives the estimate otherwise.
pub fn check_fits(height: usize, width: usize, max_pixels: Option<usize>) -> Result<Estimate> {
    check_fits_after(estimate(height, width), (height, width), max_pixels, 0)
}

/// [`check_fits`] by a caller that already allocated `allocated` bytes of
/// what the estimate counts (the pair, caches made by earlier runs): they are
/// in the address space the budget is measured after, and must not count
/// twice. `need` is the estimate of the model at hand for the pair (height, width).
pub(crate) fn check_fits_after(
    need: Estimate,
    (height, width): (usize, usize),
    max_pixels: Option<usize>,
    allocated: usize,
) -> Result<Estimate> {
    let allocated = allocated.saturating_add(KEPT_BYTES.load(Ordering::Relaxed));
    let still = Estimate {
        peak_bytes: need.peak_bytes.saturating_sub(allocated),
        ..need
    };
    match max_pixels {
        Some(max) => check_pixels(height, width, &need, max),
        None => check_budget(height, width, &still, budget()).or_else(|refused| {
            // Only when it would refuse: trimming costs the next run page faults.
            match release_free_heap() {
                true => check_budget(height, width, &still, budget()),
                false => Err(refused),
            }
        }),
    }?;
    Ok(need)
}

/// Bytes of `copies` copies of an H x W pair as f32 planes.
pub(crate) fn pair_bytes(height: usize, width: usize, copies: usize) -> usize {
    height
        .saturating_mul(width)
        .saturating_mul(PAIR_BYTES_PER_PIXEL)
        .saturating_mul(copies)
}

/// Bytes that runs of this process left allocated for later ones (the
/// filters transformed on first use): part of the estimate's fixed part,
/// already in use for every later check. One count for the process, so that
/// a check made before the model is at hand (the CLI's, on the headers) has
/// it too; a second model's first run is credited with the first's, which
/// the estimate's margin covers (docs/reliability.md, "memory budget").
static KEPT_BYTES: AtomicUsize = AtomicUsize::new(0);

/// Records that a run left `bytes` more allocated than it found.
pub(crate) fn record_kept(bytes: usize) {
    KEPT_BYTES.fetch_max(bytes.min(FIXED_BYTES), Ordering::Relaxed);
}

fn check_pixels(height: usize, width: usize, need: &Estimate, max: usize) -> Result<()> {
    if need.pixels <= max {
        return Ok(());
    }
    let (h, w) = need.padded;
    Err(Error::Memory(format!(
        "{width}x{height} pads to {w}x{h} = {} pixels, over the cap of {max} pixels (needs about {})",
        need.pixels,
        gib(need.peak_bytes)
    )))
}

fn check_budget(
    height: usize,
    width: usize,
    need: &Estimate,
    budget: Option<Budget>,
) -> Result<()> {
    match budget {
        Some(Budget { bytes, limit }) if need.peak_bytes > bytes => Err(Error::Memory(format!(
            "{width}x{height} needs about {}; {limit} allows {}",
            gib(need.peak_bytes),
            gib(bytes)
        ))),
        _ => Ok(()),
    }
}

/// Bytes in GiB to two decimals: fine enough to tell a limit from the estimate.
fn gib(bytes: usize) -> String {
    format!("{:.2} GiB", bytes as f64 / (1u64 << 30) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::budget::Limit;

    const GIB: usize = 1 << 30;

    #[test]
    fn refusal_names_the_binding_limit_and_both_sizes() {
        let need = estimate(2000, 3000);
        let budget = Budget {
            bytes: 4 * GIB,
            limit: Limit::Cgroup,
        };
        let e = check_budget(2000, 3000, &need, Some(budget)).unwrap_err();
        assert!(matches!(e, Error::Memory(_)));
        let text = e.to_string();
        assert!(text.starts_with("3000x2000 needs about 9."), "{text}");
        assert!(text.ends_with("; the cgroup allows 4.00 GiB"), "{text}");
    }

    #[test]
    fn a_budget_above_the_estimate_passes() {
        let need = estimate(2000, 3000);
        let budget = Budget {
            bytes: need.peak_bytes,
            limit: Limit::AddressSpace,
        };
        assert!(check_budget(2000, 3000, &need, Some(budget)).is_ok());
        assert!(check_budget(2000, 3000, &need, None).is_ok());
    }

    #[test]
    fn a_pixel_cap_replaces_the_budget() {
        assert!(check_fits(100_000, 100_000, Some(usize::MAX)).is_ok());
        let e = check_fits(500, 700, Some(500 * 700)).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "700x500 pads to 704x512 = 360448 pixels, over the cap of 350000 pixels (needs about {})",
                gib(estimate(500, 700).peak_bytes)
            )
        );
    }

    #[test]
    fn a_huge_pair_is_refused_by_this_process_budget() {
        let e = check_fits(1 << 20, 1 << 20, None).unwrap_err();
        assert!(e.to_string().contains(" allows "), "{e}");
    }
}
