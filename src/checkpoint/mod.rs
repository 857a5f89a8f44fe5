//! Checkpoints: the released `.pth` files as they are ([`pth`], read by the
//! restricted unpickler [`pickle`]), safetensors, the strict check of their
//! tensors against a [`Config`](crate::Config) ([`weights`], [`schema`]), the
//! refusal of NaN and infinite weights ([`finite`]), the converter
//! ([`convert`]), and where a model's files are, the hub included
//! ([`pretrained`]).

pub mod convert;
pub mod finite;
pub mod pickle;
pub mod pretrained;
pub mod pth;
pub mod schema;
pub mod weights;
