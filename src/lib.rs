//! MC-Stereo (Feng et al., 3DV 2024, "Multi-Peak Lookup and Cascade Search Range
//! for Stereo Matching") on Candle. Loads the released PyTorch checkpoints as they
//! are and computes what the original computes.
//!
//! ```
//! use candle_core::Device;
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

#![deny(unsafe_op_in_unsafe_fn)]

// Layers, from the bottom: `kernels` (CPU custom ops) ← `model` (the network and
// its Config) ← `checkpoint` (reading and checking weights) ← `io`, `eval`,
// `verify` (files, metrics, stage-by-stage checks) ← the `mcstereo` binary.
pub mod bounded_read;
mod builder;
pub mod checkpoint;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod kernels;
pub mod message;
pub mod model;
pub mod predict;
mod stereo;
// Fixture paths, NaN-safe comparisons, a seeded RNG and CRC32 for `mcstereo
// verify`, the tests and the fuzz targets: shared, but not part of the API.
#[doc(hidden)]
pub mod testing;
pub mod verify;

pub use builder::Builder;
pub use error::{Error, ErrorKind, Result};
pub use model::config::{Config, Precision, Stage, UpdateBlockConfig};
pub use model::{check_iters, IterationTrace, Observer, Output, Progress, MAX_ITERS};
pub use stereo::{MCStereo, Options, View};
