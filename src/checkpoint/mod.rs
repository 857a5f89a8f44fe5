//! Checkpoints: the released `.pth` files as they are (read by a restricted
//! unpickler), safetensors, the strict check of their tensors against a
//! [`Config`](crate::Config) ([`weights`]), the refusal of NaN and infinite
//! weights, the converter ([`convert`]), and where a model's files are, the
//! hub included ([`pretrained`]).

mod architecture;
pub mod convert;
mod finite;
mod pickle;
pub mod pretrained;
mod pth;
mod schema;
pub mod weights;
