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

/// RAFT's ResidualBlock with batch norm: two 3x3 convs, and a 1x1 projection
/// (`downsample.0`, normalised by `downsample.1`) when the shape changes.
#[derive(Debug, Clone)]
pub struct ResidualBlock {
    conv1: Conv2d,
    norm1: BatchNorm,
    conv2: Conv2d,
    norm2: BatchNorm,
    downsample: Option<(Conv2d, BatchNorm)>,
}

impl ResidualBlock {
    pub fn new(
        c_in: usize,
        c_out: usize,
        stride: usize,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        let downsample = if stride == 1 && c_in == c_out {
            None
        } else {
            let ds = vb.pp("downsample");
            Some((
                Conv2d::new((c_in, c_out, 1), stride, 0, true, tier, ds.pp("0"))?,
                BatchNorm::new(c_out, ds.pp("1"))?,
            ))
        };
        Ok(Self {
            conv1: Conv2d::new((c_in, c_out, 3), stride, 1, true, tier, vb.pp("conv1"))?,
            norm1: BatchNorm::new(c_out, vb.pp("norm1"))?,
            conv2: Conv2d::same3x3(c_out, c_out, tier, vb.pp("conv2"))?,
            norm2: BatchNorm::new(c_out, vb.pp("norm2"))?,
            downsample,
        })
    }
}

impl Module for ResidualBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.norm1.forward_relu(&self.conv1.forward(x)?)?;
        let y = self.norm2.forward_relu(&self.conv2.forward(&y)?)?;
        let shortcut = match &self.downsample {
            Some((conv, norm)) => norm.forward(&conv.forward(x)?)?,
            None => x.clone(),
        };
        kernels::add_relu(&shortcut, &y)
    }
}

/// `outputsNN.j`: an optional ResidualBlock followed by a 3x3 conv.
#[derive(Debug, Clone)]
struct OutputHead {
    block: Option<ResidualBlock>,
    conv: Conv2d,
}

impl OutputHead {
    fn new(dim: usize, with_block: bool, tier: Tier, vb: VarBuilder) -> Result<Self> {
        if with_block {
            Ok(Self {
                block: Some(ResidualBlock::new(dim, dim, 1, tier, vb.pp("0"))?),
                conv: Conv2d::same3x3(dim, dim, tier, vb.pp("1"))?,
            })
        } else {
            Ok(Self {
                block: None,
                conv: Conv2d::same3x3(dim, dim, tier, vb)?,
            })
        }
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

/// Raw `cnet` outputs: `[level][j]`, level 0/1/2 = 1/4, 1/8, 1/16; j 0 = hidden, 1 = input.
pub type ContextOutputs = [[Tensor; 2]; 3];

/// `cnet`: its own ConvNeXt backbone, then heads at 1/4, 1/8 and 1/16.
#[derive(Debug, Clone)]
pub struct ContextEncoder {
    backbone: Backbone,
    conv1: Conv2d,
    layer: [ResidualBlock; 2],
    outputs04: [OutputHead; 2],
    outputs08: [OutputHead; 2],
    outputs16: [OutputHead; 2],
}

impl ContextEncoder {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let [_, d1] = cfg.backbone_dims;
        let [h0, h1, h2] = cfg.hidden_dims;
        let heads = |name: &str, dim: usize, with_block: bool| -> Result<[OutputHead; 2]> {
            let vb = vb.pp(name);
            Ok([
                OutputHead::new(dim, with_block, tier, vb.pp("0"))?,
                OutputHead::new(dim, with_block, tier, vb.pp("1"))?,
            ])
        };
        Ok(Self {
            backbone: Backbone::new(cfg, tier, vb.pp("backbone"))?,
            conv1: Conv2d::same3x3(d1, h1, tier, vb.pp("conv1"))?,
            layer: [
                ResidualBlock::new(d1, h2, 2, tier, vb.pp("layer.0"))?,
                ResidualBlock::new(h2, h2, 1, tier, vb.pp("layer.1"))?,
            ],
            outputs04: heads("outputs04", h0, true)?,
            outputs08: heads("outputs08", h1, true)?,
            outputs16: heads("outputs16", h2, false)?,
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<ContextOutputs> {
        let (x4, t1) = self.backbone.forward(image)?;
        let x8 = self.conv1.forward(&t1)?;
        let x16 = self.layer[1].forward(&self.layer[0].forward(&t1)?)?;
        let apply = |heads: &[OutputHead; 2], x: &Tensor| -> Result<[Tensor; 2]> {
            Ok([heads[0].forward(x)?, heads[1].forward(x)?])
        };
        Ok([
            apply(&self.outputs04, &x4)?,
            apply(&self.outputs08, &x8)?,
            apply(&self.outputs16, &x16)?,
        ])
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
        let convs = cfg
            .hidden_dims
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
