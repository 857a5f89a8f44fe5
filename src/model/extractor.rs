//! The two encoders as `feature_extractor` picks them (the original's
//! `MCStereo.__init__` does the same): ConvNeXt ([`features`], [`context`])
//! or ResNet ([`resnet`]).
//!
//! [`features`]: crate::model::features
//! [`context`]: crate::model::context
//! [`resnet`]: crate::model::resnet

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::config::{Config, FeatureExtractor};
use crate::model::context::{ContextEncoder, ContextOutputs};
use crate::model::features::{FeatureEncoder, LayerDtypes};
use crate::model::fnet_split::FnetLayer;
use crate::model::resnet::{BasicEncoder, MultiBasicEncoder};
use mcstereo_kernels::isa::Tier;

/// `fnet`: 256 channels at 1/4 from an image normalised to -1..1.
#[derive(Debug, Clone)]
pub enum Fnet {
    ConvNext(Box<FeatureEncoder>),
    ResNet(BasicEncoder),
}

impl Fnet {
    /// Each layer in the dtype `dtypes` gives it; the ResNet, whose layers
    /// the split does not name, all in float64 when any of the ConvNeXt
    /// layers is (so `f64` and the default run it in float64, `f32` and
    /// `mixed` in float32).
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder, dtypes: LayerDtypes) -> Result<Self> {
        Ok(match cfg.feature_extractor {
            FeatureExtractor::ConvNext => {
                Fnet::ConvNext(Box::new(FeatureEncoder::new(cfg, tier, vb, dtypes)?))
            }
            FeatureExtractor::ResNet => {
                let mut layers = FnetLayer::all(cfg.backbone_depths).into_iter();
                let any_f64 = layers.any(|l| l != FnetLayer::Volume && dtypes(l) == DType::F64);
                let vb = vb.set_dtype(if any_f64 { DType::F64 } else { DType::F32 });
                Fnet::ResNet(BasicEncoder::new(tier, vb)?)
            }
        })
    }

    /// The dtype of the encoder's output.
    pub fn dtype(&self) -> DType {
        match self {
            Fnet::ConvNext(fnet) => fnet.dtype(),
            Fnet::ResNet(fnet) => fnet.dtype(),
        }
    }
}

impl Module for Fnet {
    fn forward(&self, image: &Tensor) -> Result<Tensor> {
        match self {
            Fnet::ConvNext(fnet) => fnet.forward(image),
            Fnet::ResNet(fnet) => fnet.forward(image),
        }
    }
}

/// `cnet`: the raw outputs of every GRU level from the normalised left image.
#[derive(Debug, Clone)]
pub enum Cnet {
    ConvNext(Box<ContextEncoder>),
    ResNet(MultiBasicEncoder),
}

impl Cnet {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        Ok(match cfg.feature_extractor {
            FeatureExtractor::ConvNext => {
                Cnet::ConvNext(Box::new(ContextEncoder::new(cfg, tier, vb)?))
            }
            FeatureExtractor::ResNet => Cnet::ResNet(MultiBasicEncoder::new(cfg, tier, vb)?),
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<ContextOutputs> {
        match self {
            Cnet::ConvNext(cnet) => cnet.forward(image),
            Cnet::ResNet(cnet) => cnet.forward(image),
        }
    }
}
