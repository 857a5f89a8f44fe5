//! MC-Stereo (Feng et al., 3DV 2024, "Multi-Peak Lookup and Cascade Search Range
//! for Stereo Matching") on Candle. Loads the released PyTorch checkpoints as they
//! are and computes what the original computes.
//!
//! ```
//! use mcstereo::candle::Device;
//! use mcstereo::io::{load_image, write_map, FloatMap, MapKind};
//! use mcstereo::MCStereo;
//!
//! fn main() -> mcstereo::Result<()> {
//!     let (weights, left, right, out) = ("sceneflow.pth", "im0.png", "im1.png", "disparity.pfm");
//! #   use mcstereo::testing::{fixture, parity_dir};
//! #   let weights = fixture(parity_dir(), "case-a/checkpoint.pth")?;
//! #   let weights = weights.to_str().expect("the fixture path is UTF-8");
//! #   let left = fixture(parity_dir(), "case-b/left.png")?;
//! #   let right = fixture(parity_dir(), "case-b/right.png")?;
//! #   let out = std::env::temp_dir().join(format!("mcstereo-doctest-{}.pfm", std::process::id()));
//! #   let out = out.as_path();
//!     let device = Device::Cpu;
//!     // A released .pth, a .safetensors, or a folder written by `mcstereo convert`.
//!     let model = MCStereo::builder().device(&device).threads(2).load(weights)?;
//!     let left = load_image(left)?.to_tensor(&device)?; // (1, 3, H, W), 0..255
//!     let right = load_image(right)?.to_tensor(&device)?;
//!     // Any size: padded to a multiple of 32 inside, cropped back.
//!     let disparity = model.disparity(&left, &right, 32)?; // (1, H, W), pixels
//!     let map = FloatMap::from_tensor(MapKind::Disparity, &disparity)?;
//!     write_map(out, &map)?; // .npy, .pfm or KITTI .png, from the extension
//! #   assert_eq!(map.size, mcstereo::io::Size::new(96, 160));
//! #   assert_eq!(mcstereo::io::read_disparity(out)?.data, map.data);
//! #   std::fs::remove_file(out).expect("the doctest's output exists");
//!     Ok(())
//! }
//! ```

// The unsafe code is in the kernels crate; here only the mmap of a checkpoint
// and the CLI's malloc settings, each allowed where it is.
#![deny(unsafe_code)]

// Layers, from the bottom: the leaves (`error`, `message`, `bounded_read`,
// `atomic`, `testing`) ← the `mcstereo-kernels` crate (CPU
// custom ops) ← `model` (the network and
// its Config) ← `checkpoint` (reading and checking weights) ← `builder` and
// `stereo` (`MCStereo`) ← `io`, `geometry`, `eval`, `predict`, `verify` ← the
// `mcstereo` binary. tests/layers.rs fails on a `crate::` use that runs back up.
mod atomic;
mod bounded_read;
mod builder;
pub mod checkpoint;
mod error;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod message;
mod model;
pub mod predict;
mod stereo;
// Fixture paths, NaN-safe comparisons, a seeded RNG and CRC32 for `mcstereo
// verify`, the tests and the fuzz targets, and the internals the tests reach
// (kernel tiers, the memory estimate): shared, but not part of the API.
#[doc(hidden)]
pub mod testing;
pub mod verify;

/// The tensor library the API speaks: `mcstereo::candle::{Device, Tensor}`.
pub use candle_core as candle;
/// Candle's `VarBuilder`, for [`Builder::build`].
pub use candle_nn;
/// The matrices of [`geometry::Rig`] and [`geometry::Rectification`]:
/// `mcstereo::nalgebra::{Matrix3, Matrix3x4, Vector3}`.
pub use nalgebra;

pub use builder::Builder;
pub use error::{Error, ErrorKind, Result};
/// The SIMD tier a caller asks for ([`Builder::isa`], [`MCStereo::isa`]).
pub use mcstereo_kernels::isa::{matmul_isa, Isa};
pub use model::clock::StageTimes;
pub use model::config::{Config, FeatureExtractor, Precision, Stage, UpdateBlockConfig};
pub use model::fnet_split::{FnetLayer, FnetSplit};
pub use model::{
    check_iters, check_threads, max_threads, IterationTrace, Observer, Output, Progress, MAX_ITERS,
    MAX_THREADS_PER_CPU,
};
pub use stereo::{MCStereo, Options, View};

/// The ranges a [`Config`] is checked against.
pub mod limits {
    pub use crate::model::config::{
        DEPTH_RANGE, FIRST_ITERATION_RANGE, MAX_DISP_RANGE, PEAKS_RANGE, RADIUS_RANGE,
        SCHEDULE_ROWS_RANGE, UPDATE_BLOCKS_RANGE, WIDTH_RANGE,
    };
}

/// The memory a pair needs, checked before anything of its size is
/// allocated (every run checks it; a caller can check it before reading).
pub mod memory {
    pub use crate::model::memory::{check_fits, estimate, Estimate};
}
