//! The ConvNeXt backbone (first two stages of timm's `convnext_base`) and the
//! feature encoder `fnet`, which turns each image into 256 channels at 1/4.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::config::Config;
use crate::model::fnet_split::FnetLayer;
use crate::model::layers::{ChannelLayerNorm, Conv2d, Linear};
use mcstereo_kernels as kernels;
use mcstereo_kernels::isa::Tier;

const LN_EPS: f64 = 1e-6;
const IN_EPS: f64 = 1e-5;
const LEAKY_SLOPE: f64 = 0.01;

/// The dtype each layer computes in; its weights load in it, and it casts
/// its input to it.
pub type LayerDtypes<'a> = &'a dyn Fn(FnetLayer) -> DType;

/// timm `ConvNeXtBlock`: depthwise 7x7, LayerNorm, MLP (x4, exact GELU), layer scale, residual.
#[derive(Debug, Clone)]
pub struct ConvNextBlock {
    conv_dw_weight: Tensor,
    conv_dw_bias: Tensor,
    norm: ChannelLayerNorm,
    fc1: Linear,
    fc2: Linear,
    gamma: Tensor,
    /// The tier of the depthwise convolution.
    tier: Tier,
}

impl ConvNextBlock {
    pub fn new(dim: usize, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let dw = vb.pp("conv_dw");
        Ok(Self {
            conv_dw_weight: dw.get((dim, 1, 7, 7), "weight")?,
            conv_dw_bias: dw.get(dim, "bias")?,
            norm: ChannelLayerNorm::channels_last(dim, LN_EPS, vb.pp("norm"))?,
            fc1: Linear::new(dim, 4 * dim, tier, vb.pp("mlp.fc1"))?,
            fc2: Linear::new(4 * dim, dim, tier, vb.pp("mlp.fc2"))?,
            gamma: vb.get(dim, "gamma")?,
            tier,
        })
    }
}

/// Pixels per pass of a block's MLP (the last pass takes up to a quarter
/// more). Its hidden layer is 4x as wide as the block: over a whole 512x768
/// image (24576 pixels at 1/4) that was 96 MiB in f64, the largest tensor of
/// the encoders. Every pixel's MLP is independent of the others', so the
/// passes give the same result as one.
const MLP_PIXELS_PER_PASS: usize = 4096;

impl ConvNextBlock {
    /// The block with its norm and MLP run in passes of `max_pixels` pixels,
    /// each pass's output written over its own input rows. A last pass of
    /// less than a quarter of that joins the one before: a pass of a single
    /// row would take gemm's matrix-vector path, whose sums differ in the last
    /// bit on aarch64.
    fn forward_in_passes(&self, x: &Tensor, max_pixels: usize) -> Result<Tensor> {
        let x = &x.to_dtype(self.gamma.dtype())?;
        let y = kernels::depthwise_conv2d(x, &self.conv_dw_weight, &self.conv_dw_bias, self.tier)?;
        let (b, c, h, w) = y.dims4()?;
        let rows = kernels::channels_last(&y)?.reshape((b * h * w, c))?;
        let mlp = |r: &Tensor| {
            self.fc2
                .gemm(&self.fc1.forward_gelu(&self.norm.forward(r)?)?)
        };
        let (n, max) = (rows.dim(0)?, max_pixels.max(1));
        let rows = if n <= max {
            mlp(&rows)?
        } else {
            let mut start = 0;
            while start < n {
                let rest = n - start;
                let len = if rest < max + max / 4 { rest } else { max };
                rows.slice_set(&mlp(&rows.narrow(0, start, len)?)?, 0, start)?;
                start += len;
            }
            rows
        };
        kernels::layer_scale_residual(&rows, self.fc2.bias(), &self.gamma, x)
    }
}

impl Module for ConvNextBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_in_passes(x, MLP_PIXELS_PER_PASS)
    }
}

/// timm `ConvNeXtStage`: an optional (LayerNorm, 2x2 stride-2 conv) downsample, then blocks.
#[derive(Debug, Clone)]
pub struct ConvNextStage {
    /// Its norm, its conv and the dtype both compute in.
    downsample: Option<(ChannelLayerNorm, Conv2d, DType)>,
    blocks: Vec<ConvNextBlock>,
}

impl ConvNextStage {
    /// Stage `stage` of `depth` blocks, from `c_in` channels to `dim`.
    fn new(
        (c_in, dim, depth): (usize, usize, usize),
        stage: usize,
        tier: Tier,
        vb: VarBuilder,
        dtypes: LayerDtypes,
    ) -> Result<Self> {
        let downsample = if c_in == dim {
            None
        } else {
            let dtype = dtypes(FnetLayer::Downsample);
            let ds = vb.pp("downsample").set_dtype(dtype);
            // Stage 0's output is channels-last in memory, which sends timm to its
            // unbiased-variance fallback here.
            let norm = ChannelLayerNorm::new(c_in, LN_EPS, true, ds.pp("0"))?;
            let conv = Conv2d::new((c_in, dim, 2), 2, 0, true, tier, ds.pp("1"))?;
            Some((norm, conv, dtype))
        };
        let block = |index| {
            let dtype = dtypes(FnetLayer::Block { stage, index });
            let vb = vb.pp(format!("blocks.{index}")).set_dtype(dtype);
            ConvNextBlock::new(dim, tier, vb)
        };
        let blocks = (0..depth).map(block).collect::<Result<_>>()?;
        Ok(Self { downsample, blocks })
    }
}

impl Module for ConvNextStage {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = match &self.downsample {
            Some((norm, conv, dtype)) => conv.forward(&norm.forward(&x.to_dtype(*dtype)?)?)?,
            None => x.clone(),
        };
        for block in &self.blocks {
            x = block.forward(&x)?;
        }
        Ok(x)
    }
}

/// The two ConvNeXt stages both encoders share in structure (not in weights).
#[derive(Debug, Clone)]
pub struct Backbone {
    /// The dtype of both stem layers.
    stem_dtype: DType,
    stem_0: Conv2d,
    stem_1: ChannelLayerNorm,
    stages: [ConvNextStage; 2],
}

impl Backbone {
    /// Every layer in the dtype of `vb`.
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let dtype = vb.dtype();
        Self::with_dtypes(cfg, tier, vb, &|_| dtype)
    }

    /// Each layer in the dtype `dtypes` gives it.
    pub fn with_dtypes(
        cfg: &Config,
        tier: Tier,
        vb: VarBuilder,
        dtypes: LayerDtypes,
    ) -> Result<Self> {
        let [d0, d1] = cfg.backbone_dims;
        let [n0, n1] = cfg.backbone_depths;
        let stem_dtype = dtypes(FnetLayer::Stem);
        let stem = vb.clone().set_dtype(stem_dtype);
        Ok(Self {
            stem_dtype,
            stem_0: Conv2d::new((3, d0, 4), 4, 0, true, tier, stem.pp("stem_0"))?,
            stem_1: ChannelLayerNorm::new(d0, LN_EPS, false, stem.pp("stem_1"))?,
            stages: [
                ConvNextStage::new((d0, d0, n0), 0, tier, vb.pp("stages_0"), dtypes)?,
                ConvNextStage::new((d0, d1, n1), 1, tier, vb.pp("stages_1"), dtypes)?,
            ],
        })
    }

    /// Returns the stage outputs at 1/4 and 1/8 resolution.
    pub fn forward(&self, image: &Tensor) -> Result<(Tensor, Tensor)> {
        let image = image.to_dtype(self.stem_dtype)?;
        let x = self.stem_1.forward(&self.stem_0.forward(&image)?)?;
        let x4 = self.stages[0].forward(&x)?;
        let x8 = self.stages[1].forward(&x4)?;
        Ok((x4, x8))
    }
}

/// Conv, InstanceNorm (no affine), LeakyReLU(0.01): fnet's `deconv8_4` and `conv1`.
fn norm_act(x: &Tensor) -> Result<Tensor> {
    kernels::leaky_relu(kernels::instance_norm(x, IN_EPS)?, LEAKY_SLOPE)
}

/// `fnet`: backbone, 1/8 features deconvolved to 1/4, fused with the 1/4 features.
#[derive(Debug, Clone)]
pub struct FeatureEncoder {
    backbone: Backbone,
    deconv8_4: kernels::ConvTranspose4x4S2,
    conv1: Conv2d,
    /// The dtype of `conv1`, the encoder's output.
    conv1_dtype: DType,
}

impl FeatureEncoder {
    pub fn new(cfg: &Config, tier: Tier, vb: VarBuilder, dtypes: LayerDtypes) -> Result<Self> {
        let [d0, d1] = cfg.backbone_dims;
        let deconv = vb.pp("deconv8_4.0").set_dtype(dtypes(FnetLayer::Deconv8_4));
        let conv1_dtype = dtypes(FnetLayer::Conv1);
        let conv1 = vb.pp("conv1.0").set_dtype(conv1_dtype);
        Ok(Self {
            backbone: Backbone::with_dtypes(cfg, tier, vb.pp("backbone"), dtypes)?,
            deconv8_4: kernels::ConvTranspose4x4S2::new(deconv.get((d1, d0, 4, 4), "weight")?)?,
            conv1: Conv2d::new((2 * d0, d1, 3), 1, 1, false, tier, conv1)?,
            conv1_dtype,
        })
    }

    /// The dtype of the encoder's output.
    pub fn dtype(&self) -> DType {
        self.conv1_dtype
    }
}

impl Module for FeatureEncoder {
    /// `image` is normalised to -1..1; the result has 256 channels at 1/4.
    /// Each input is dropped as soon as it is used: at 512x768 in f64 the 1/4
    /// tensors of this tail are 24-48 MiB each.
    fn forward(&self, image: &Tensor) -> Result<Tensor> {
        let fused = {
            let (x4, x8) = self.backbone.forward(image)?;
            let x8 = x8.to_dtype(self.deconv8_4.weight().dtype())?;
            let up = norm_act(&self.deconv8_4.forward(&x8)?)?;
            drop(x8);
            let (x4, up) = (x4.to_dtype(self.dtype())?, up.to_dtype(self.dtype())?);
            self.conv1.forward_cat(&[&x4, &up])?
        };
        norm_act(&fused)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::{DType, Device, Tensor};
    use candle_nn::VarBuilder;

    use super::ConvNextBlock;
    use mcstereo_kernels::isa::Tier;

    /// A block of random f64 weights with timm's parameter names.
    fn random_block(dim: usize) -> ConvNextBlock {
        let dev = Device::Cpu;
        let shapes: [(&str, Vec<usize>); 9] = [
            ("conv_dw.weight", vec![dim, 1, 7, 7]),
            ("conv_dw.bias", vec![dim]),
            ("norm.weight", vec![dim]),
            ("norm.bias", vec![dim]),
            ("mlp.fc1.weight", vec![4 * dim, dim]),
            ("mlp.fc1.bias", vec![4 * dim]),
            ("mlp.fc2.weight", vec![dim, 4 * dim]),
            ("mlp.fc2.bias", vec![dim]),
            ("gamma", vec![dim]),
        ];
        let tensors: HashMap<String, Tensor> = shapes
            .into_iter()
            .map(|(name, shape)| {
                let t = Tensor::randn(0f64, 0.3, shape, &dev).unwrap();
                (name.to_owned(), t)
            })
            .collect();
        let vb = VarBuilder::from_tensors(tensors, DType::F64, &dev);
        ConvNextBlock::new(dim, Tier::available()[0], vb).unwrap()
    }

    /// Large images run the MLP in passes of a few thousand pixels; that must
    /// not change a single bit of the block's output (the parity cases are too
    /// small to take more than one pass). 90 pixels in passes of 7, 13 and 45
    /// cut the image mid-row and mid-image (7 and 13 leave a shorter last
    /// pass); 89 takes one pass of 90, not 89 and 1. The stage-0 width with the
    /// real pass size (6144 pixels: 4096 + 2048) checks the GEMM shapes a large
    /// image gives.
    #[test]
    fn mlp_in_passes_gives_the_same_bits() {
        let cases = [
            (16, (2, 5, 9), vec![7, 13, 45, 89]),
            (128, (1, 64, 96), vec![super::MLP_PIXELS_PER_PASS, 1000]),
        ];
        for (dim, (b, h, w), pass_sizes) in cases {
            let block = random_block(dim);
            let x = Tensor::randn(0f64, 1.0, (b, dim, h, w), &Device::Cpu).unwrap();
            let bits = |pixels: usize| -> Vec<f64> {
                let y = block.forward_in_passes(&x, pixels).unwrap();
                y.flatten_all().unwrap().to_vec1().unwrap()
            };
            let whole = bits(usize::MAX);
            for pixels in pass_sizes {
                assert!(whole == bits(pixels), "dim {dim}: {pixels} pixels per pass");
            }
        }
    }
}
