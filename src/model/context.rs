//! The context encoder `cnet` (left image only) and `context_zqr_convs`: the
//! initial GRU hidden states and the per-level gate biases that stay fixed over
//! all iterations.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::config::Config;
use crate::model::features::Backbone;
use crate::model::layers::{BatchNorm, Conv2d};
use mcstereo_kernels as kernels;
use mcstereo_kernels::isa::Tier;

/// `nn.InstanceNorm2d`'s default eps.
const IN_EPS: f64 = 1e-5;

/// The norm of a [`ResidualBlock`], as the original's `norm_fn` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormFn {
    /// BatchNorm2d in eval mode (running statistics): every `cnet`.
    Batch,
    /// InstanceNorm2d without affine parameters: the ResNet `fnet`.
    Instance,
}

/// One norm layer of a [`ResidualBlock`] or an encoder stem.
#[derive(Debug, Clone)]
pub enum Norm {
    Batch(BatchNorm),
    Instance,
}

impl Norm {
    /// Loads its statistics from `vb` (instance norm has none).
    pub fn new(kind: NormFn, channels: usize, vb: VarBuilder) -> Result<Self> {
        match kind {
            NormFn::Batch => Ok(Norm::Batch(BatchNorm::new(channels, vb)?)),
            NormFn::Instance => Ok(Norm::Instance),
        }
    }

    /// `norm(x)`, and its ReLU when `relu`.
    pub fn forward(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        match (self, relu) {
            (Norm::Batch(norm), true) => norm.forward_relu(x),
            (Norm::Batch(norm), false) => norm.forward(x),
            (Norm::Instance, true) => kernels::relu(&kernels::instance_norm(x, IN_EPS)?),
            (Norm::Instance, false) => kernels::instance_norm(x, IN_EPS),
        }
    }
}

/// RAFT's ResidualBlock: two 3x3 convs, and a 1x1 projection
/// (`downsample.0`, normalised by `downsample.1`) when the shape changes.
#[derive(Debug, Clone)]
pub struct ResidualBlock {
    conv1: Conv2d,
    norm1: Norm,
    conv2: Conv2d,
    norm2: Norm,
    downsample: Option<(Conv2d, Norm)>,
}

impl ResidualBlock {
    pub fn new(
        (c_in, c_out, stride): (usize, usize, usize),
        norm: NormFn,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        let downsample = if stride == 1 && c_in == c_out {
            None
        } else {
            let ds = vb.pp("downsample");
            Some((
                Conv2d::new((c_in, c_out, 1), stride, 0, true, tier, ds.pp("0"))?,
                Norm::new(norm, c_out, ds.pp("1"))?,
            ))
        };
        Ok(Self {
            conv1: Conv2d::new((c_in, c_out, 3), stride, 1, true, tier, vb.pp("conv1"))?,
            norm1: Norm::new(norm, c_out, vb.pp("norm1"))?,
            conv2: Conv2d::same3x3(c_out, c_out, tier, vb.pp("conv2"))?,
            norm2: Norm::new(norm, c_out, vb.pp("norm2"))?,
            downsample,
        })
    }
}

impl Module for ResidualBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.norm1.forward(&self.conv1.forward(x)?, true)?;
        let y = self.norm2.forward(&self.conv2.forward(&y)?, true)?;
        let shortcut = match &self.downsample {
            Some((conv, norm)) => norm.forward(&conv.forward(x)?, false)?,
            None => x.clone(),
        };
        kernels::add_relu(&shortcut, &y)
    }
}

/// `outputsNN.j`: an optional batch-norm ResidualBlock (`c_in` wide), then a 3x3 conv.
#[derive(Debug, Clone)]
pub struct OutputHead {
    block: Option<ResidualBlock>,
    conv: Conv2d,
}

impl OutputHead {
    pub fn new(
        (c_in, c_out): (usize, usize),
        with_block: bool,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        if with_block {
            Ok(Self {
                block: Some(ResidualBlock::new(
                    (c_in, c_in, 1),
                    NormFn::Batch,
                    tier,
                    vb.pp("0"),
                )?),
                conv: Conv2d::same3x3(c_in, c_out, tier, vb.pp("1"))?,
            })
        } else {
            Ok(Self {
                block: None,
                conv: Conv2d::same3x3(c_in, c_out, tier, vb)?,
            })
        }
    }

    /// The pair `outputsNN.{0,1}` (hidden state, context) of one level.
    pub fn pair(
        dims: (usize, usize),
        with_block: bool,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<[Self; 2]> {
        Ok([
            Self::new(dims, with_block, tier, vb.pp("0"))?,
            Self::new(dims, with_block, tier, vb.pp("1"))?,
        ])
    }

    /// Both heads of a pair on `x`.
    pub fn apply_pair(heads: &[Self; 2], x: &Tensor) -> Result<[Tensor; 2]> {
        Ok([heads[0].forward(x)?, heads[1].forward(x)?])
    }
}

impl Module for OutputHead {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match &self.block {
            Some(block) => self.conv.forward(&block.forward(x)?),
            None => self.conv.forward(x),
        }
    }
}

/// Raw `cnet` outputs: `[level][j]`, level 0/1/2 = 1/4, 1/8, 1/16, one per
/// GRU level; j 0 = hidden, 1 = input.
pub type ContextOutputs = Vec<[Tensor; 2]>;

/// The 1/8 path of the ConvNeXt `cnet`: `conv1` and its heads.
#[derive(Debug, Clone)]
struct Level8 {
    conv1: Conv2d,
    outputs08: [OutputHead; 2],
}

/// The 1/16 path of the ConvNeXt `cnet`: `layer` and its heads.
#[derive(Debug, Clone)]
struct Level16 {
    layer: [ResidualBlock; 2],
    outputs16: [OutputHead; 2],
}

/// `cnet`: its own ConvNeXt backbone, then heads at 1/4, 1/8 and 1/16. The
/// original computes all three levels; only the first `n_gru_layers` are
/// read, so only those are built and run.
#[derive(Debug, Clone)]
pub struct ContextEncoder {
    backbone: Backbone,
    outputs04: [OutputHead; 2],
    level8: Option<Level8>,
    level16: Option<Level16>,
}

impl ContextEncoder {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let [_, d1] = cfg.backbone_dims;
        let [h0, h1, h2] = cfg.hidden_dims;
        let level8 = || -> Result<Level8> {
            Ok(Level8 {
                conv1: Conv2d::same3x3(d1, h1, tier, vb.pp("conv1"))?,
                outputs08: OutputHead::pair((h1, h1), true, tier, vb.pp("outputs08"))?,
            })
        };
        let level16 = || -> Result<Level16> {
            let block = |dims, name| ResidualBlock::new(dims, NormFn::Batch, tier, vb.pp(name));
            Ok(Level16 {
                layer: [
                    block((d1, h2, 2), "layer.0")?,
                    block((h2, h2, 1), "layer.1")?,
                ],
                outputs16: OutputHead::pair((h2, h2), false, tier, vb.pp("outputs16"))?,
            })
        };
        Ok(Self {
            backbone: Backbone::new(cfg, tier, vb.pp("backbone"))?,
            outputs04: OutputHead::pair((h0, h0), true, tier, vb.pp("outputs04"))?,
            level8: (cfg.n_gru_layers >= 2).then(level8).transpose()?,
            level16: (cfg.n_gru_layers >= 3).then(level16).transpose()?,
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<ContextOutputs> {
        let (x4, t1) = self.backbone.forward(image)?;
        let mut levels = vec![OutputHead::apply_pair(&self.outputs04, &x4)?];
        if let Some(l8) = &self.level8 {
            levels.push(OutputHead::apply_pair(
                &l8.outputs08,
                &l8.conv1.forward(&t1)?,
            )?);
        }
        if let Some(l16) = &self.level16 {
            let x16 = l16.layer[1].forward(&l16.layer[0].forward(&t1)?)?;
            levels.push(OutputHead::apply_pair(&l16.outputs16, &x16)?);
        }
        Ok(levels)
    }
}

/// The gate biases `cz, cr, cq` of one GRU level.
#[derive(Debug, Clone)]
pub struct GateContext {
    pub cz: Tensor,
    pub cr: Tensor,
    pub cq: Tensor,
}

/// `context_zqr_convs.{l}`: relu(input) -> 3x3 conv -> split into (cz, cr, cq).
#[derive(Debug, Clone)]
pub struct ContextZqrConvs {
    convs: Vec<Conv2d>,
}

impl ContextZqrConvs {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let convs = cfg.hidden_dims[..cfg.n_gru_layers]
            .iter()
            .enumerate()
            .map(|(l, &h)| Conv2d::same3x3(h, 3 * h, tier, vb.pp(l.to_string())))
            .collect::<Result<_>>()?;
        Ok(Self { convs })
    }

    /// Initial hidden states `tanh(out[l][0])` and gate biases from `out[l][1]`.
    pub fn split(&self, outputs: &ContextOutputs) -> Result<(Vec<Tensor>, Vec<GateContext>)> {
        let mut net = Vec::with_capacity(3);
        let mut gates = Vec::with_capacity(3);
        for (conv, [hidden, input]) in self.convs.iter().zip(outputs.iter()) {
            net.push(kernels::tanh(hidden)?);
            let zqr = conv.forward(&kernels::relu(input)?)?;
            let h = conv.out_channels() / 3;
            gates.push(GateContext {
                cz: zqr.narrow(1, 0, h)?.contiguous()?,
                cr: zqr.narrow(1, h, h)?.contiguous()?,
                cq: zqr.narrow(1, 2 * h, h)?.contiguous()?,
            });
        }
        Ok((net, gates))
    }
}
