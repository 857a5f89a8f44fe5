//! Building blocks shared by the encoders and the update blocks. Those that
//! run a tiered kernel get the model's tier in their constructor and keep it.

use std::ops::Range;
use std::sync::Arc;

use candle_core::{Module, Result, Tensor, D};
use candle_nn::VarBuilder;

use mcstereo_kernels::isa::Tier;
use mcstereo_kernels::{self as kernels, route, Route, Takes};
use mcstereo_kernels::{Conv3x3, Tile};

/// The output tile of the f32 Winograd convolutions. F(4x4, 3x3) does 36
/// products per 16 outputs against F(2x2)'s 16 per 4, for about 5x F(2x2)'s
/// rounding error; every parity case keeps its picks with it
/// (docs/journal/2026-12-22-winograd-f4x4.md, "Accuracy").
const WINOGRAD_TILE: Tile = Tile::F4x4;

/// A 2-D convolution with square kernel, as `nn.Conv2d(in, out, k, stride, padding)`.
#[derive(Debug, Clone)]
pub struct Conv2d {
    out_channels: usize,
    kernel: ConvKernel,
}

#[derive(Debug, Clone)]
enum ConvKernel {
    /// 3x3 stride-1 "same" convolutions in f32 on the CPU, most of the
    /// network's work, with weights transformed on their first call (the
    /// raw ones are let go then).
    Winograd(Arc<Conv3x3>),
    /// The same convolutions in f64 (`fnet`'s `conv1`), by the larger
    /// tiles that f64's error budget allows.
    WinogradF64(Arc<kernels::Conv3x3F64>),
    /// Every other convolution.
    Im2col {
        conv: kernels::Im2colConv,
        bias: Option<Tensor>,
    },
}

impl Conv2d {
    /// Loads `weight` (out, in, k, k) and, when `bias`, `bias` (out) from `vb`;
    /// a Winograd convolution runs on `tier`.
    pub fn new(
        (c_in, c_out, k): (usize, usize, usize),
        stride: usize,
        padding: usize,
        bias: bool,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get((c_out, c_in, k, k), "weight")?;
        let bias = if bias {
            Some(vb.get(c_out, "bias")?)
        } else {
            None
        };
        Self::from_parts(weight, bias, stride, padding, tier)
    }

    fn from_parts(
        weight: Tensor,
        bias: Option<Tensor>,
        stride: usize,
        padding: usize,
        tier: Tier,
    ) -> Result<Self> {
        let (out_channels, _, k, _) = weight.dims4()?;
        let same3x3 = k == 3 && stride == 1 && padding == 1;
        let kernel = match route(&[&weight], Takes::F32OrF64) {
            Route::F32 if same3x3 => ConvKernel::Winograd(Arc::new(Conv3x3::new(
                &weight,
                bias.as_ref(),
                tier,
                WINOGRAD_TILE,
            )?)),
            Route::F64 if same3x3 => {
                let conv = kernels::Conv3x3F64::new(&weight, bias.as_ref(), tier)?;
                ConvKernel::WinogradF64(Arc::new(conv))
            }
            _ => ConvKernel::Im2col {
                conv: kernels::Im2colConv::new(weight, stride, padding)?,
                bias,
            },
        };
        Ok(Self {
            out_channels,
            kernel,
        })
    }

    /// The "same" 3x3 convolution with bias that most of the network uses.
    pub fn same3x3(c_in: usize, c_out: usize, tier: Tier, vb: VarBuilder) -> Result<Self> {
        Self::new((c_in, c_out, 3), 1, 1, true, tier, vb)
    }

    /// One "same" 3x3 convolution computing the outputs of several that share
    /// an input (one `vb` each, `c_out` channels each), stacked along the output
    /// channels in the given order.
    pub fn stacked_same3x3(
        c_in: usize,
        c_out: usize,
        tier: Tier,
        vbs: &[VarBuilder],
    ) -> Result<Self> {
        let (weight, bias) = stacked_parts(c_in, c_out, vbs)?;
        Self::from_parts(weight, Some(bias), 1, 1, tier)
    }

    /// [`Conv2d::stacked_same3x3`] cut in two along the input channels: the
    /// convolution over every input channel outside `apart`, with the bias,
    /// and the one over the channels of `apart` alone, without. Their sum is
    /// the whole convolution; a caller whose `apart` channels never change
    /// computes the second once.
    pub fn stacked_same3x3_split(
        c_in: usize,
        c_out: usize,
        apart: Range<usize>,
        tier: Tier,
        vbs: &[VarBuilder],
    ) -> Result<(Self, Self)> {
        let (weight, bias) = stacked_parts(c_in, c_out, vbs)?;
        let before = weight.narrow(1, 0, apart.start)?;
        let after = weight.narrow(1, apart.end, c_in - apart.end)?;
        let rest = Tensor::cat(&[&before, &after], 1)?;
        let apart = weight.narrow(1, apart.start, apart.len())?.contiguous()?;
        Ok((
            Self::from_parts(rest, Some(bias), 1, 1, tier)?,
            Self::from_parts(apart, None, 1, 1, tier)?,
        ))
    }

    pub fn out_channels(&self) -> usize {
        self.out_channels
    }
}

/// The weights (n c_out, c_in, 3, 3) and biases (n c_out) of the `n` "same"
/// 3x3 convolutions of `vbs`, stacked along the output channels.
fn stacked_parts(c_in: usize, c_out: usize, vbs: &[VarBuilder]) -> Result<(Tensor, Tensor)> {
    let weights = vbs
        .iter()
        .map(|vb| vb.get((c_out, c_in, 3, 3), "weight"))
        .collect::<Result<Vec<_>>>()?;
    let biases = vbs
        .iter()
        .map(|vb| vb.get(c_out, "bias"))
        .collect::<Result<Vec<_>>>()?;
    Ok((Tensor::cat(&weights, 0)?, Tensor::cat(&biases, 0)?))
}

impl Conv2d {
    /// The convolution of the channel concatenation of `parts`: the f32 Winograd
    /// convolutions read the parts in place, the others convolve their copy.
    pub fn forward_cat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        match &self.kernel {
            ConvKernel::Winograd(conv) => conv.forward_cat(parts),
            _ => self.forward(&kernels::cat_channels(parts)?),
        }
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match &self.kernel {
            ConvKernel::Winograd(conv) => conv.forward(x),
            ConvKernel::WinogradF64(conv) => conv.forward(x),
            ConvKernel::Im2col { conv, bias } => {
                let y = conv.forward(x)?;
                match bias {
                    Some(b) => kernels::channel_bias(&y, b),
                    None => Ok(y),
                }
            }
        }
    }
}

/// LayerNorm over the channels, which sit in dim 1 (NCHW, timm's `LayerNorm2d`)
/// or in the last dim (NHWC, inside the ConvNeXt blocks). `unbiased` divides the
/// variance by C - 1, as timm 0.5.4's fallback path does for non-contiguous
/// inputs: stage 0's output is channels-last in memory, so the original's
/// `stages_1.downsample.0` takes that path (see `ConvNextStage::new`).
#[derive(Debug, Clone)]
pub struct ChannelLayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
    unbiased: bool,
    channels_last: bool,
}

impl ChannelLayerNorm {
    pub fn new(channels: usize, eps: f64, unbiased: bool, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get(channels, "weight")?;
        let bias = vb.get(channels, "bias")?;
        Ok(Self {
            weight,
            bias,
            eps,
            unbiased,
            channels_last: false,
        })
    }

    /// The same norm for NHWC inputs (biased variance, as `nn.LayerNorm`).
    pub fn channels_last(channels: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get(channels, "weight")?;
        let bias = vb.get(channels, "bias")?;
        Ok(Self {
            weight,
            bias,
            eps,
            unbiased: false,
            channels_last: true,
        })
    }
}

impl Module for ChannelLayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (w, b) = (&self.weight, &self.bias);
        kernels::layer_norm(x, w, b, self.eps, self.unbiased, self.channels_last)
    }
}

/// BatchNorm2d in eval mode: running statistics, eps 1e-5.
#[derive(Debug, Clone)]
pub struct BatchNorm {
    scale: Tensor,
    shift: Tensor,
}

impl BatchNorm {
    pub fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let mean = vb.get(channels, "running_mean")?;
        let var = vb.get(channels, "running_var")?;
        let weight = vb.get(channels, "weight")?;
        let bias = vb.get(channels, "bias")?;
        // Same arithmetic as torch: (x - mean) / sqrt(var + eps) * weight + bias.
        let inv_std = (var + 1e-5)?.sqrt()?.recip()?;
        let scale = (inv_std * weight)?.reshape((1, channels, 1, 1))?;
        let shift = bias.reshape((1, channels, 1, 1))?;
        let mean = mean.reshape((1, channels, 1, 1))?;
        let shift = (shift - mean.broadcast_mul(&scale)?)?;
        Ok(Self { scale, shift })
    }
}

impl BatchNorm {
    /// `relu(norm(x))`, in one pass.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        kernels::channel_affine(x, &self.scale, &self.shift, true)
    }
}

impl Module for BatchNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        kernels::channel_affine(x, &self.scale, &self.shift, false)
    }
}

/// `nn.Linear` applied to the last dimension of a tensor of any rank, as one GEMM.
#[derive(Debug, Clone)]
pub struct Linear {
    /// The weight, transposed to (in, out), and packed for the tier.
    dense: kernels::Dense,
    bias: Tensor,
}

impl Linear {
    pub fn new(c_in: usize, c_out: usize, tier: Tier, vb: VarBuilder) -> Result<Self> {
        // The transpose as a (1, out, in, 1) image made channels-last: candle
        // copies a transposed matrix one element at a time, which was a tenth
        // of the load time.
        let weight = vb.get((c_out, c_in), "weight")?;
        let weight_t = kernels::channels_last(&weight.reshape((1, c_out, c_in, 1))?)?
            .reshape((c_in, c_out))?;
        let bias = vb.get(c_out, "bias")?;
        Ok(Self {
            dense: kernels::Dense::new(weight_t, tier)?,
            bias,
        })
    }
}

impl Linear {
    /// The GEMM alone: `x` flattened to rows (rows, in) times the weight, (rows, out).
    pub fn gemm(&self, x: &Tensor) -> Result<Tensor> {
        self.dense.forward(&rows(x)?, None, false)
    }

    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// `gelu_erf(linear(x))` with the bias and the activation in one pass.
    pub fn forward_gelu(&self, x: &Tensor) -> Result<Tensor> {
        self.with_bias(x, true)
    }

    fn with_bias(&self, x: &Tensor, gelu: bool) -> Result<Tensor> {
        let mut dims = x.dims().to_vec();
        let y = self.dense.forward(&rows(x)?, Some(&self.bias), gelu)?;
        *dims.last_mut().expect("rank >= 1") = self.bias.dim(0)?;
        y.reshape(dims)
    }
}

/// `x` flattened to rows of its last dimension.
fn rows(x: &Tensor) -> Result<Tensor> {
    let c_in = x.dim(D::Minus1)?;
    x.reshape((x.elem_count() / c_in.max(1), c_in))
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.with_bias(x, false)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::{DType, Device, Module, Tensor};
    use candle_nn::VarBuilder;

    use super::ChannelLayerNorm;

    /// One pixel with channels (1, 2, 6): mean 3, squared deviations 4 + 1 + 9 = 14,
    /// so the variance is 14 / 3 biased and 14 / 2 = 7 unbiased (timm 0.5.4's
    /// `stages_1.downsample.0`). Scale (1, 2, 1), shift (0, 0, 0.5), eps 0.
    #[test]
    fn unbiased_layer_norm_by_hand() {
        let dev = Device::Cpu;
        let params = HashMap::from([
            (
                "weight".to_owned(),
                Tensor::new(&[1f32, 2.0, 1.0], &dev).unwrap(),
            ),
            (
                "bias".to_owned(),
                Tensor::new(&[0f32, 0.0, 0.5], &dev).unwrap(),
            ),
        ]);
        let vb = VarBuilder::from_tensors(params, DType::F32, &dev);
        let x = Tensor::new(&[1f32, 2.0, 6.0], &dev)
            .unwrap()
            .reshape((1, 3, 1, 1))
            .unwrap();
        let out = |unbiased: bool| -> Vec<f32> {
            let norm = ChannelLayerNorm::new(3, 0.0, unbiased, vb.clone()).unwrap();
            norm.forward(&x)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let sd = 7f32.sqrt();
        let expected = [-2.0 / sd, -2.0 / sd, 3.0 / sd + 0.5];
        for (got, want) in out(true).iter().zip(expected) {
            assert!((got - want).abs() < 1e-6, "unbiased: {got} vs {want}");
        }
        let sd = (14f32 / 3.0).sqrt();
        let expected = [-2.0 / sd, -2.0 / sd, 3.0 / sd + 0.5];
        for (got, want) in out(false).iter().zip(expected) {
            assert!((got - want).abs() < 1e-6, "biased: {got} vs {want}");
        }
    }
}
