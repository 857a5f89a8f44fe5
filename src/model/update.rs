//! `update_block_{0,1,2}`: the motion encoder, the three ConvGRUs and the two
//! heads; and the refinement of the local cost that follows each update.

use std::ops::Range;

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::config::{Config, UpdateBlockConfig};
use crate::model::context::GateContext;
use crate::model::layers::Conv2d;
use mcstereo_kernels as kernels;
use mcstereo_kernels::isa::Tier;

/// ConvGRU with 3x3 gates and per-level context biases `cz, cr, cq`.
#[derive(Debug, Clone)]
pub struct ConvGru {
    /// `convz` and `convr` stacked: both read the same `[h, x]`.
    convzr: Conv2d,
    convq: Conv2d,
    /// gru08's: the gates' convolutions over the input channels that hold
    /// the same values at every iteration (the context), which `convzr` and
    /// `convq` then leave out.
    constant: Option<ConstantInput>,
    /// The element-wise gate passes, on the model's tier.
    math: kernels::Gru,
}

/// `convzr` and `convq` over a GRU's constant input channels alone.
#[derive(Debug, Clone)]
struct ConstantInput {
    zr: Conv2d,
    q: Conv2d,
}

impl ConvGru {
    pub fn new(hidden: usize, input: usize, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let c_in = hidden + input;
        let zr = [vb.pp("convz"), vb.pp("convr")];
        Ok(Self {
            convzr: Conv2d::stacked_same3x3(c_in, hidden, tier, &zr)?,
            convq: Conv2d::same3x3(c_in, hidden, tier, vb.pp("convq"))?,
            constant: None,
            math: kernels::Gru::for_tier(tier),
        })
    }

    /// A GRU whose input channels `constant` (counted in `[h, x]`) never
    /// change: [`ConvGru::forward`] takes `x` without them, and
    /// [`ConvGru::fold_constant`] puts their share of the gates into the gate
    /// biases once.
    pub fn with_constant_input(
        hidden: usize,
        input: usize,
        constant: Range<usize>,
        tier: Tier,
        vb: VarBuilder,
    ) -> Result<Self> {
        let c_in = hidden + input;
        let (zr, q) = ([vb.pp("convz"), vb.pp("convr")], [vb.pp("convq")]);
        let split = |vbs: &[VarBuilder]| {
            Conv2d::stacked_same3x3_split(c_in, hidden, constant.clone(), tier, vbs)
        };
        let ((convzr, zr), (convq, q)) = (split(&zr)?, split(&q)?);
        Ok(Self {
            convzr,
            convq,
            constant: Some(ConstantInput { zr, q }),
            math: kernels::Gru::for_tier(tier),
        })
    }

    /// The gate biases plus the gates' convolutions of the constant input
    /// (`values`, the channels of `constant`): what the gates must add to
    /// the convolutions of the other inputs. `gates` itself for a GRU without
    /// a constant input.
    pub fn fold_constant(&self, gates: &GateContext, values: &Tensor) -> Result<GateContext> {
        let Some(constant) = &self.constant else {
            return Ok(gates.clone());
        };
        let hidden = gates.cz.dim(1)?;
        let zr = constant.zr.forward(values)?;
        let share = |from| zr.narrow(1, from, hidden)?.contiguous();
        Ok(GateContext {
            cz: kernels::add(&gates.cz, &share(0)?)?,
            cr: kernels::add(&gates.cr, &share(hidden)?)?,
            cq: kernels::add(&gates.cq, &constant.q.forward(values)?)?,
        })
    }

    pub fn forward(&self, h: &Tensor, ctx: &GateContext, inputs: &[&Tensor]) -> Result<Tensor> {
        let hidden = h.dim(1)?;
        // The gates read `h` (then `r * h`) and the inputs as one, never concatenated.
        let mut parts: Vec<&Tensor> = std::iter::once(h).chain(inputs.iter().copied()).collect();
        let zr = self.convzr.forward_cat(&parts)?;
        let z_rh = self.math.gates(&zr, &ctx.cz, &ctx.cr, h)?;
        let (z, rh) = (z_rh.narrow(1, 0, hidden)?, z_rh.narrow(1, hidden, hidden)?);
        parts[0] = &rh;
        let q = self.convq.forward_cat(&parts)?;
        self.math.blend(&q, &ctx.cq, &z, h)
    }
}

/// `encoder`: features of the looked-up costs and of the hypotheses themselves.
#[derive(Debug, Clone)]
pub struct MotionEncoder {
    convc1: Conv2d,
    convc2: Conv2d,
    convd1: Conv2d,
    convd2: Conv2d,
    conv: Conv2d,
}

impl MotionEncoder {
    pub fn new(corr_channels: usize, peaks: usize, tier: Tier, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            convc1: Conv2d::new((corr_channels, 32, 1), 1, 0, true, tier, vb.pp("convc1"))?,
            convc2: Conv2d::same3x3(32, 64, tier, vb.pp("convc2"))?,
            convd1: Conv2d::new((peaks, 64, 7), 1, 3, true, tier, vb.pp("convd1"))?,
            convd2: Conv2d::same3x3(64, 64, tier, vb.pp("convd2"))?,
            conv: Conv2d::same3x3(128, 128 - peaks, tier, vb.pp("conv"))?,
        })
    }

    /// `relu(conv(cat(c, d)))`: 128 - K channels. The original appends
    /// `disp_topk` and the context; gru08 reads `disp_topk` beside these
    /// features (not copied into one tensor with them first) and holds the
    /// context's share of its gates in the block's gate biases
    /// ([`UpdateBlock::gates`]).
    pub fn forward(&self, disp_topk: &Tensor, corr: &Tensor) -> Result<Tensor> {
        let c = kernels::relu(
            &self
                .convc2
                .forward(&kernels::relu(&self.convc1.forward(corr)?)?)?,
        )?;
        let d = kernels::relu(
            &self
                .convd2
                .forward(&kernels::relu(&self.convd1.forward(disp_topk)?)?)?,
        )?;
        kernels::relu(&self.conv.forward_cat(&[&c, &d])?)
    }
}

/// Conv 3x3, ReLU, conv: `local_cost_head` (3x3 out) and `mask` (1x1 out).
#[derive(Debug, Clone)]
pub struct Head {
    first: Conv2d,
    second: Conv2d,
}

impl Head {
    fn new(first: Conv2d, second: Conv2d) -> Self {
        Self { first, second }
    }
}

impl Module for Head {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.second
            .forward(&kernels::relu(&self.first.forward(x)?)?)
    }
}

/// What one update produces besides the new hidden states.
#[derive(Debug, Clone)]
pub struct UpdateOutput {
    pub delta_cost: Tensor,
    /// The upsampling mask (already times 0.25), when asked for.
    pub mask: Option<Tensor>,
}

/// `BasicMultiUpdateBlock` with 1, 2 or 3 GRU levels. The original builds
/// gru16 and gru32 whatever `n_gru_layers` is; only those it runs are built here.
#[derive(Debug, Clone)]
pub struct UpdateBlock {
    encoder: MotionEncoder,
    gru08: ConvGru,
    gru16: Option<ConvGru>,
    gru32: Option<ConvGru>,
    local_cost_head: Head,
    mask: Head,
}

impl UpdateBlock {
    pub fn new(cfg: &Config, block: UpdateBlockConfig, tier: Tier, vb: VarBuilder) -> Result<Self> {
        let [h0, h1, h2] = cfg.hidden_dims;
        let levels = cfg.n_gru_layers;
        let window = (2 * block.radius + 1) * block.peaks;
        let corr_channels = cfg.corr_levels * window;
        // Encoder features and hypotheses (128), then the context (h0).
        let motion = 128 + h0;
        // gru08 reads [h, encoder features and hypotheses, context, coarse]:
        // the context's channels hold the same values at every iteration.
        let context = h0 + 128..h0 + motion;
        let [gru08_in, gru16_in, _] = gru_inputs(cfg);
        let mask_channels = 9 * cfg.factor() * cfg.factor();
        let cost = vb.pp("local_cost_head");
        let mask = vb.pp("mask");
        let gru = |hidden, input, name| ConvGru::new(hidden, input, tier, vb.pp(name));
        Ok(Self {
            encoder: MotionEncoder::new(corr_channels, block.peaks, tier, vb.pp("encoder"))?,
            gru08: ConvGru::with_constant_input(h0, gru08_in, context, tier, vb.pp("gru08"))?,
            gru16: (levels >= 2)
                .then(|| gru(h1, gru16_in, "gru16"))
                .transpose()?,
            gru32: (levels >= 3).then(|| gru(h2, h1, "gru32")).transpose()?,
            local_cost_head: Head::new(
                Conv2d::same3x3(h0, 256, tier, cost.pp("conv1"))?,
                Conv2d::same3x3(256, window, tier, cost.pp("conv2"))?,
            ),
            mask: Head::new(
                Conv2d::same3x3(h0, 256, tier, mask.pp("0"))?,
                Conv2d::new((256, mask_channels, 1), 1, 0, true, tier, mask.pp("2"))?,
            ),
        })
    }

    /// This block's gate biases per level: `levels` with, at 1/4, gru08's
    /// gates of the constant `context` added (made once per run, where the
    /// original convolves the context again at every iteration).
    pub fn gates(&self, levels: &[GateContext], context: &Tensor) -> Result<Vec<GateContext>> {
        let Some((first, coarser)) = levels.split_first() else {
            candle_core::bail!("the update block needs the gate biases of 3 levels, got none");
        };
        let first = self.gru08.fold_constant(first, context)?;
        Ok(std::iter::once(first)
            .chain(coarser.iter().cloned())
            .collect())
    }

    /// Updates `net` (1/4, 1/8, 1/16, as many as the block has GRU levels)
    /// coarse to fine, then predicts the cost change and, if `want_mask`, the
    /// upsampling mask. `gates` come from [`UpdateBlock::gates`] of this block.
    pub fn forward(
        &self,
        net: &mut [Tensor],
        gates: &[GateContext],
        corr: &Tensor,
        disp_topk: &Tensor,
        want_mask: bool,
    ) -> Result<UpdateOutput> {
        let levels = 1 + usize::from(self.gru16.is_some()) + usize::from(self.gru32.is_some());
        let (given, gate_levels) = (net.len(), gates.len());
        let matching = given == levels && gate_levels == levels;
        let Some((net08, coarser)) = net.split_first_mut().filter(|_| matching) else {
            candle_core::bail!(
                "the update block has {levels} GRU levels, given {given} hidden states and {gate_levels} gate biases"
            );
        };
        let fine = &*net08;
        // The motion encoder does not read the hidden states: it runs beside the
        // coarse GRUs, filling each other's serial stretches.
        let (motion, coarse) = rayon::join(
            || self.encoder.forward(disp_topk, corr),
            || self.coarse_levels(coarser, fine, gates),
        );
        let (motion, coarse) = (motion?, coarse?);
        let inputs: Vec<&Tensor> = [&motion, disp_topk]
            .into_iter()
            .chain(coarse.as_ref())
            .collect();
        *net08 = self.gru08.forward(net08, &gates[0], &inputs)?;
        let h = &*net08;
        let (delta_cost, mask) = rayon::join(
            || self.local_cost_head.forward(h),
            || want_mask.then(|| self.mask.forward(h)?.affine(0.25, 0.0)),
        );
        let (delta_cost, mask) = (delta_cost?, mask.transpose()?);
        Ok(UpdateOutput { delta_cost, mask })
    }
}

impl UpdateBlock {
    /// gru32 (on the old 1/8 state), then gru16 (on the 1/4 state `fine` and
    /// the new 1/16 one), as far as the block has levels; gives the new 1/8
    /// state resized to `fine`, what gru08 reads, or nothing with one level.
    fn coarse_levels(
        &self,
        coarser: &mut [Tensor],
        fine: &Tensor,
        gates: &[GateContext],
    ) -> Result<Option<Tensor>> {
        let (Some(gru16), Some((net16, rest))) = (&self.gru16, coarser.split_first_mut()) else {
            return Ok(None);
        };
        let mut inputs = vec![pool2x(fine)?];
        if let (Some(gru32), Some(net32)) = (&self.gru32, rest.first_mut()) {
            *net32 = gru32.forward(net32, &gates[2], &[&pool2x(net16)?])?;
            inputs.push(interp(net32, net16)?);
        }
        let inputs: Vec<&Tensor> = inputs.iter().collect();
        *net16 = gru16.forward(net16, &gates[1], &inputs)?;
        Ok(Some(interp(net16, fine)?))
    }
}

/// The input channels (beyond the hidden state) of gru08, gru16 and gru32
/// with `cfg.n_gru_layers` levels, as the original sizes them: gru08 reads
/// the motion features (128 + the context, h0) and the 1/8 state when there
/// is one; gru16 the pooled 1/4 state and the 1/16 state when there is one;
/// gru32 the pooled 1/8 state. The original builds all three whatever the
/// number of levels, so a checkpoint holds all three.
pub fn gru_inputs(cfg: &Config) -> [usize; 3] {
    let [h0, h1, h2] = cfg.hidden_dims;
    let levels = cfg.n_gru_layers;
    let motion = 128 + h0;
    [
        motion + if levels > 1 { h1 } else { 0 },
        h0 + if levels > 2 { h2 } else { 0 },
        h1,
    ]
}

/// `avg_pool2d(k=3, s=2, p=1)`, zero padding counted in the average.
pub fn pool2x(x: &Tensor) -> Result<Tensor> {
    kernels::avg_pool3x3_s2(x)
}

/// Bilinear resize of `x` to the spatial size of `like`, align_corners = True.
pub fn interp(x: &Tensor, like: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = like.dims4()?;
    kernels::bilinear_align_corners(x, h, w)
}

/// The outcome of one iteration's cost refinement.
#[derive(Debug, Clone)]
pub struct Refined {
    /// Expected disparity under the refined cost, (B, 1, H, W) at 1/4 scale.
    pub disparity: Tensor,
    /// The `keep` most likely samples, largest probability first, (B, keep, H, W).
    pub disp_topk: Tensor,
    /// Softmax of the refined cost over every window sample, (B, K (2r+1), H, W).
    pub prob: Tensor,
    /// The disparity of each window sample, same shape as `prob`.
    pub samples: Tensor,
}

/// Half-width, in 1/4-scale pixels (one sample step), of the band around the
/// expected disparity whose probability mass is the confidence.
pub const CONFIDENCE_BAND: f64 = 1.0;

impl Refined {
    /// The probability mass the refined cost puts within [`CONFIDENCE_BAND`] of
    /// the expected disparity: `sum_j p_j [|s_j - d| <= 1]`, (B, 1, H, W) in
    /// [0, 1]. Near 1 where the distribution is one sharp peak at the answer;
    /// low where it is flat or split between distant peaks, i.e. where the
    /// model's own evidence does not single out one disparity.
    pub fn confidence(&self) -> Result<Tensor> {
        let near = self
            .samples
            .broadcast_sub(&self.disparity)?
            .abs()?
            .le(CONFIDENCE_BAND)?
            .to_dtype(self.prob.dtype())?;
        (&self.prob * near)?.sum_keepdim(1)
    }
}

/// `local_cost + delta`, softmax over all windows, then the expected disparity and
/// the best `keep` samples. Sample `j` of peak `k` sits at `disp_topk[k] - r + j`.
pub fn refine(
    local_cost: &Tensor,
    delta: &Tensor,
    disp_topk: &Tensor,
    radius: usize,
    keep: usize,
) -> Result<Refined> {
    let prob = kernels::softmax_channels(&kernels::add(local_cost, delta)?)?;
    let samples = window_samples(disp_topk, radius)?;
    let disparity = kernels::expectation(&prob, &samples)?;
    let index = kernels::topk_channels(&prob, keep)?;
    let disp_topk = samples.contiguous()?.gather(&index, 1)?;
    Ok(Refined {
        disparity,
        disp_topk,
        prob,
        samples,
    })
}

/// The disparity of every window position, (B, K (2r+1), H, W), peak-major.
fn window_samples(disp_topk: &Tensor, radius: usize) -> Result<Tensor> {
    let (b, k, h, w) = disp_topk.dims4()?;
    let window = 2 * radius + 1;
    let offsets: Vec<f32> = (0..window).map(|j| j as f32 - radius as f32).collect();
    let offsets =
        Tensor::from_vec(offsets, window, disp_topk.device())?.to_dtype(disp_topk.dtype())?;
    kernels::plane_offsets(disp_topk, &offsets)?.reshape((b, k * window, h, w))
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::{DType, Device, Tensor};

    use super::*;
    use crate::testing::{max_abs_diff, Rng};

    /// gru08 with its constant input folded into the gate biases computes
    /// the GRU of the whole input: the split weights take the right channels.
    #[test]
    fn a_folded_constant_input_gives_the_whole_gru() {
        let dev = Device::Cpu;
        let (hidden, input, shape) = (8, 24, (1, 8, 5, 7));
        let mut rng = Rng::new(7);
        let mut random = |dims: &[usize], scale: f32| {
            let n = dims.iter().product();
            Tensor::from_vec(rng.uniform_vec(n, scale), dims, &dev).unwrap()
        };
        let mut params = HashMap::new();
        for conv in ["convz", "convr", "convq"] {
            let weight = random(&[hidden, hidden + input, 3, 3], 0.2);
            params.insert(format!("{conv}.weight"), weight);
            params.insert(format!("{conv}.bias"), random(&[hidden], 0.5));
        }
        let vb = VarBuilder::from_tensors(params, DType::F32, &dev);
        let dims = [shape.0, shape.1, shape.2, shape.3];
        let [h, a, constant, b] = [(); 4].map(|_| random(&dims, 1.0));
        let gates = GateContext {
            cz: random(&dims, 1.0),
            cr: random(&dims, 1.0),
            cq: random(&dims, 1.0),
        };
        let tier = Tier::PORTABLE;
        let whole = ConvGru::new(hidden, input, tier, vb.clone()).unwrap();
        let expected = whole.forward(&h, &gates, &[&a, &constant, &b]).unwrap();
        // [h, a, constant, b]: the constant input is channels 16..24.
        let split = ConvGru::with_constant_input(hidden, input, 16..24, tier, vb).unwrap();
        let folded = split.fold_constant(&gates, &constant).unwrap();
        let got = split.forward(&h, &folded, &[&a, &b]).unwrap();
        assert_eq!(got.dims(), expected.dims());
        let diff = max_abs_diff(&got, &expected).unwrap();
        assert!(diff < 1e-5, "max abs diff {diff}");
    }

    #[test]
    fn confidence_is_the_mass_near_the_expected_disparity() {
        // One peak at 10 with radius 2: samples 8..=12. Pixel 0 is peaked
        // (expected 10, mass on 9, 10, 11 = 0.2 + 0.4 + 0.2); pixel 1 splits
        // between 8 and 12 (expected 10, nothing within one step of it).
        let dev = Device::Cpu;
        let prob = [
            [0.1f32, 0.5],
            [0.2, 0.0],
            [0.4, 0.0],
            [0.2, 0.0],
            [0.1, 0.5],
        ];
        let prob = Tensor::new(&prob, &dev)
            .unwrap()
            .reshape((1, 5, 1, 2))
            .unwrap();
        let disp_topk = Tensor::new(&[10f32, 10.0], &dev)
            .unwrap()
            .reshape((1, 1, 1, 2))
            .unwrap();
        let samples = window_samples(&disp_topk, 2).unwrap();
        let disparity = (&prob * &samples).unwrap().sum_keepdim(1).unwrap();
        let refined = Refined {
            disparity,
            disp_topk,
            prob,
            samples,
        };
        let c = refined
            .confidence()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!((c[0] - 0.8).abs() < 1e-6 && c[1] == 0.0, "{c:?}");
    }
}
