//! The encoders of the original's `--feature_extractor resnet`, RAFT-Stereo's
//! (`core/extractor.py`): [`BasicEncoder`] with instance norm as `fnet` and
//! [`MultiBasicEncoder`] with batch norm as `cnet`. With `n_downsample` = 2
//! their 7x7 stem and `layer1` run at full resolution, `layer2` and `layer3`
//! halve it twice, to 1/4.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::config::Config;
use crate::model::context::{ContextOutputs, Norm, NormFn, OutputHead, ResidualBlock};
use crate::model::layers::Conv2d;
use mcstereo_kernels::isa::Tier;

/// Widths the original fixes: the stem's and those of `layer1..layer3`
/// (`layer4` and `layer5` of `cnet` keep the last).
pub const STEM_WIDTH: usize = 64;
pub const LAYER_WIDTHS: [usize; 3] = [64, 96, 128];
/// `fnet`'s output channels (`BasicEncoder(output_dim=256)`).
pub const FEATURE_WIDTH: usize = 256;
/// The stem's kernel; it pads by 3.
pub const STEM_KERNEL: usize = 7;

/// The stride of `layer{i+1}` with `n_downsample` = 2 (the only value the
/// config allows): `layer1` keeps the resolution, every later layer halves it.
pub fn layer_stride(i: usize) -> usize {
    if i == 0 {
        1
    } else {
        2
    }
}

/// `conv1` (7x7, stride 1 with `n_downsample` = 2), `norm1`, ReLU.
#[derive(Debug, Clone)]
struct Stem {
    conv1: Conv2d,
    norm1: Norm,
}

impl Stem {
    fn new(norm: NormFn, tier: Tier, vb: &VarBuilder) -> Result<Self> {
        let shape = (3, STEM_WIDTH, STEM_KERNEL);
        Ok(Self {
            conv1: Conv2d::new(shape, 1, STEM_KERNEL / 2, true, tier, vb.pp("conv1"))?,
            norm1: Norm::new(norm, STEM_WIDTH, vb.pp("norm1"))?,
        })
    }
}

impl Module for Stem {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm1.forward(&self.conv1.forward(x)?, true)
    }
}

/// `_make_layer`: two ResidualBlocks, the first with the stride and the
/// change of width.
#[derive(Debug, Clone)]
struct Layer([ResidualBlock; 2]);

impl Layer {
    fn new(
        (c_in, dim, stride): (usize, usize, usize),
        norm: NormFn,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self([
            ResidualBlock::new((c_in, dim, stride), norm, tier, vb.pp("0"))?,
            ResidualBlock::new((dim, dim, 1), norm, tier, vb.pp("1"))?,
        ]))
    }

    /// `layer1`..`layer3` of either encoder.
    fn first_three(norm: NormFn, tier: Tier, vb: &VarBuilder) -> Result<Vec<Self>> {
        let inputs = [STEM_WIDTH, LAYER_WIDTHS[0], LAYER_WIDTHS[1]];
        (0..3)
            .map(|i| {
                let shape = (inputs[i], LAYER_WIDTHS[i], layer_stride(i));
                Layer::new(shape, norm, tier, vb.pp(format!("layer{}", i + 1)))
            })
            .collect()
    }
}

impl Module for Layer {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.0[1].forward(&self.0[0].forward(x)?)
    }
}

/// `fnet` = `BasicEncoder(output_dim=256, norm_fn='instance')`: stem,
/// `layer1..layer3`, then the 1x1 `conv2` to 256 channels at 1/4.
#[derive(Debug, Clone)]
pub struct BasicEncoder {
    stem: Stem,
    layers: Vec<Layer>,
    conv2: Conv2d,
    dtype: DType,
}

impl BasicEncoder {
    pub fn new(tier: Tier, vb: VarBuilder) -> Result<Self> {
        let norm = NormFn::Instance;
        let shape = (LAYER_WIDTHS[2], FEATURE_WIDTH, 1);
        Ok(Self {
            stem: Stem::new(norm, tier, &vb)?,
            layers: Layer::first_three(norm, tier, &vb)?,
            conv2: Conv2d::new(shape, 1, 0, true, tier, vb.pp("conv2"))?,
            dtype: vb.dtype(),
        })
    }

    /// The dtype the encoder computes in (its weights').
    pub fn dtype(&self) -> DType {
        self.dtype
    }
}

impl Module for BasicEncoder {
    /// The original runs both images as one batch; instance norm keeps each
    /// image's statistics apart, so one at a time gives the same.
    fn forward(&self, image: &Tensor) -> Result<Tensor> {
        let mut x = self.stem.forward(image)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        self.conv2.forward(&x)
    }
}

/// `cnet` = `MultiBasicEncoder(norm_fn='batch')`: stem, `layer1..layer3`
/// to 1/4 with the heads `outputs08` (RAFT's names: at 1/4 here), then
/// `layer4` and `outputs16` at 1/8, `layer5` and `outputs32` at 1/16, as
/// far as `n_gru_layers` reaches (the original returns early too).
#[derive(Debug, Clone)]
pub struct MultiBasicEncoder {
    stem: Stem,
    layers: Vec<Layer>,
    /// Per GRU level: the layer that reaches it (none for the first, which
    /// `layers` reaches) and its heads.
    levels: Vec<(Option<Layer>, [OutputHead; 2])>,
}

impl MultiBasicEncoder {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let norm = NormFn::Batch;
        let width = LAYER_WIDTHS[2];
        let level = |l: usize| -> Result<(Option<Layer>, [OutputHead; 2])> {
            let reach = match l {
                0 => None,
                _ => Some(Layer::new(
                    (width, width, 2),
                    norm,
                    tier,
                    vb.pp(format!("layer{}", l + 3)),
                )?),
            };
            let name = ["outputs08", "outputs16", "outputs32"][l];
            let dims = (width, cfg.hidden_dims[l]);
            Ok((reach, OutputHead::pair(dims, l < 2, tier, vb.pp(name))?))
        };
        Ok(Self {
            stem: Stem::new(norm, tier, &vb)?,
            layers: Layer::first_three(norm, tier, &vb)?,
            levels: (0..cfg.n_gru_layers).map(level).collect::<Result<_>>()?,
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<ContextOutputs> {
        let mut x = self.stem.forward(image)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        let mut outputs = Vec::with_capacity(self.levels.len());
        for (reach, heads) in &self.levels {
            if let Some(layer) = reach {
                x = layer.forward(&x)?;
            }
            outputs.push(OutputHead::apply_pair(heads, &x)?);
        }
        Ok(outputs)
    }
}
