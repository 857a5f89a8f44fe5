//! Checkpoints: the released `.pth` files as they are ([`pth`], read by the
//! restricted unpickler [`pickle`]), safetensors, the strict check of their
//! tensors against a [`Config`](crate::Config) ([`weights`], [`schema`]), the
//! refusal of NaN and infinite weights ([`finite`]), the converter
//! ([`convert`]), where a model's files are, the hub included
//! ([`pretrained`]), and loading with options ([`builder`]).

pub mod builder;
pub mod convert;
pub mod finite;
pub mod pickle;
pub mod pretrained;
pub mod pth;
pub mod schema;
pub mod weights;
