//! Checkpoints: the released `.pth` files as they are ([`pth`], read by the
//! restricted unpickler [`pickle`]), safetensors, the
//! strict check of their tensors against a [`Config`](crate::Config)
//! ([`weights`], [`schema`]), the converter ([`convert`]) and `from_pretrained` with the hub
//! ([`pretrained`]).

pub mod convert;
pub mod pickle;
pub mod pretrained;
pub mod pth;
pub mod schema;
pub mod weights;
