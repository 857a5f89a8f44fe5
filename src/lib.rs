//! MC-Stereo (Feng et al., 3DV 2024, "Multi-Peak Lookup and Cascade Search Range
//! for Stereo Matching") on Candle. Loads the released PyTorch checkpoints as they
//! are and computes what the original computes.
//!
//! ```
//! # fn main() -> mcstereo::Result<()> {
//! use candle_core::Device;
//! use mcstereo::io::{load_image, FloatMap, MapKind, Size};
//! use mcstereo::MCStereo;
//!
//! # use mcstereo::testing::{fixture, parity_dir};
//! # let checkpoint = fixture(parity_dir(), "case-a/checkpoint.pth")?;
//! # let checkpoint = checkpoint.to_str().unwrap();
//! # let left_png = fixture(parity_dir(), "case-b/left.png")?;
//! # let right_png = fixture(parity_dir(), "case-b/right.png")?;
//! let device = Device::Cpu;
//! // A released .pth, a .safetensors, or a folder written by `mcstereo convert`.
//! let model = MCStereo::from_pretrained(checkpoint, &device)?;
//! let left = load_image(&left_png)?.to_tensor(&device)?;
//! let right = load_image(&right_png)?.to_tensor(&device)?;
//! // Any size: padded to a multiple of 32 inside, cropped back.
//! let disparity = model.disparity(&left, &right, 4)?; // (1, H, W), pixels
//! let map = FloatMap::from_tensor(MapKind::Disparity, &disparity)?;
//! assert_eq!(map.size, Size::new(96, 160));
//! # Ok(())
//! # }
//! ```

#![deny(unsafe_op_in_unsafe_fn)]

// Layers, from the bottom: `kernels` (CPU custom ops) ← `model` (the network and
// its Config) ← `checkpoint` (reading and checking weights) ← `io`, `eval`,
// `verify` (files, metrics, stage-by-stage checks) ← the `mcstereo` binary.
pub mod bounded_read;
pub mod checkpoint;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod kernels;
pub mod model;
pub mod predict;
pub mod testing;
pub mod verify;

pub use error::{Error, Result};
pub use model::config::{Config, Precision, Stage, UpdateBlockConfig};
pub use model::MCStereo;
