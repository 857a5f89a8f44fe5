//! Stereo accuracy metrics ([`metrics`]) and discovery of the evaluation
//! datasets ([`datasets`]); the ground-truth files are read by `crate::io`.
//!
//! A pixel is scored when the ground truth is finite and > 0, the optional
//! validity mask (e.g. Middlebury's non-occluded mask) is true, and the
//! prediction is finite. Valid ground truth with a non-finite prediction is
//! not scored but counted in [`ErrorCounts::non_finite_predictions`], so a
//! broken model cannot hide behind NaNs.
//!
//! Dataset averages are kept two ways: the mean of per-image metrics and the
//! metrics of all scored pixels pooled. The original `evaluate_stereo.py`
//! mixes both; its numbers map onto [`DatasetSummary`] like this:
//!
//! | dataset    | original "EPE"       | original "D1"                          | pixels scored |
//! |------------|----------------------|----------------------------------------|---------------|
//! | KITTI 2015 | `per_image_mean.epe` | `per_pixel.bad3` (pooled; no 5 % rule) | gt > 0        |
//! | ETH3D      | `per_image_mean.epe` | `per_image_mean.bad1`                  | gt < 512      |
//! | Middlebury | `per_image_mean.epe` | `per_image_mean.bad2`                  | gt < 1000     |
//! | Things     | `per_image_mean.epe` | `per_pixel.bad1`                       | gt < 192      |
//!
//! The upper bounds are available through [`max_disparity_mask`]; the
//! original's Middlebury run ignores the non-occlusion mask (its test
//! `valid >= -0.5` holds everywhere), so pass no mask to match it. The
//! original would also score ground truth <= 0 there; these datasets mark
//! unknown pixels with inf, not 0, so the `> 0` rule changes nothing.
//! `d1_all` is the KITTI benchmark's D1 (> 3 px and > 5 %), which the
//! original script does not report.

pub mod datasets;
pub mod metrics;
pub mod sparsification;

pub use datasets::{eth3d_pairs, kitti2015_pairs, middlebury_pairs, EvalPair};
pub use metrics::{
    bad_name, error_counts, max_disparity_mask, over_name, DatasetMetrics, DatasetSummary,
    ErrorCounts, Metrics, PerThreshold, THRESHOLDS,
};
