//! The network, one module per stage of the original: `fnet` ([`features`]),
//! `cnet` ([`context`]) or both from ResNets ([`resnet`], chosen in
//! [`extractor`]), the cost volume and its pyramid ([`correlation`]), the
//! multi-peak lookup ([`lookup`]), the update blocks ([`update`]) and the convex
//! upsampling ([`upsample`]). [`Network`] runs them as the cascade, with
//! every tiered kernel on the SIMD tier chosen when the model is built; the
//! public [`crate::MCStereo`] wraps it.

pub mod budget;
pub mod clock;
pub mod config;
pub mod context;
pub mod correlation;
pub mod extractor;
pub mod features;
pub mod fnet_split;
pub mod layers;
pub mod lookup;
pub mod memory;
pub mod padding;
pub mod resnet;
pub mod update;
pub mod upsample;

use std::sync::Arc;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use self::clock::{lap, Clock};
use self::config::{Config, Precision, Stage};
use self::context::{ContextOutputs, ContextZqrConvs, GateContext};
use self::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use self::extractor::{Cnet, Fnet};
use self::fnet_split::FnetLayer;
use self::update::{refine, UpdateBlock};
use self::upsample::upsample_disparity;
use crate::error::{Error, Result};
use mcstereo_kernels::isa::{Isa, Tier};

/// What the model hands an observer after each iteration (see [`crate::Options::observer`]).
pub struct IterationTrace<'a> {
    pub index: usize,
    pub stage: &'a Stage,
    /// The hypotheses this iteration started from, (B, K, h, w).
    pub disp_topk: &'a Tensor,
    /// This iteration's disparity upsampled to the padded input size, (B, 1, H, W).
    pub disparity_up: &'a Tensor,
}

/// Called after every iteration; returning an error stops the run.
pub type Observer<'o> = dyn FnMut(&IterationTrace) -> Result<()> + 'o;

/// Called with `(i, n)` after iteration `i` of `n`, for `i` = 1..=n, for
/// progress bars and cancellation: returning an error (say
/// [`Error::cancelled`]) stops the run with that error.
pub type Progress<'p> = dyn FnMut(usize, usize) -> Result<()> + 'p;

/// The MC-Stereo network on its device, tier and threads. Field names follow
/// the original module names.
#[derive(Debug, Clone)]
pub(crate) struct Network {
    // The schedule in `config` indexes `update_blocks`, so neither may change
    // after `new` checked them together.
    config: Config,
    fnet: Fnet,
    cnet: Cnet,
    context_zqr_convs: ContextZqrConvs,
    update_blocks: Vec<UpdateBlock>,
    device: Device,
    /// The SIMD tier every tiered kernel of this model runs on.
    tier: Tier,
    /// The model's own thread pool (`Builder::threads`); `None` runs on
    /// the caller's rayon pool.
    pool: Option<Arc<rayon::ThreadPool>>,
}

/// Everything computed once per pair, before the iterations.
struct Prepared {
    /// One hidden state per GRU level, fine to coarse.
    net: Vec<Tensor>,
    gates: Vec<GateContext>,
    /// `net[0]` before the first update: the motion encoder's constant context.
    context: Tensor,
    pyramid: CostPyramid,
    disp_topk: Tensor,
}

/// The largest iteration count accepted: far beyond any useful value, small
/// enough to catch typos.
pub const MAX_ITERS: usize = 1000;

/// Refuses an iteration count of 0 or over [`MAX_ITERS`]: the one check of
/// the library, the command line and the Python binding.
pub fn check_iters(iters: usize) -> Result<()> {
    match iters {
        0 => Err(Error::input(
            "the iteration count must be at least 1, got 0",
        )),
        n if n > MAX_ITERS => Err(Error::input(format!(
            "the iteration count must be at most {MAX_ITERS} (the released models use 32), got {n}"
        ))),
        _ => Ok(()),
    }
}

/// Most threads a model's pool has per logical CPU: more only
/// cost memory and start-up (100000 threads take a minute to create, then
/// fail with "Resource temporarily unavailable").
pub const MAX_THREADS_PER_CPU: usize = 16;

/// The cap on a thread count: [`MAX_THREADS_PER_CPU`] times the logical CPUs.
pub fn max_threads() -> usize {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    MAX_THREADS_PER_CPU * cpus
}

/// Refuses a thread count of 0 or over [`max_threads`], giving the cap.
pub fn check_threads(threads: usize) -> Result<()> {
    let cap = max_threads();
    if threads == 0 {
        return Err(Error::input(format!(
            "threads must be between 1 and {cap}, got 0"
        )));
    }
    if threads > cap {
        return Err(Error::input(format!(
            "{threads} threads is over the cap of {cap} ({MAX_THREADS_PER_CPU} per logical CPU, {} CPUs)",
            cap / MAX_THREADS_PER_CPU
        )));
    }
    Ok(())
}

/// A pool of `threads` threads named after the crate; refuses 0 and more
/// than [`max_threads`] before starting any.
fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    check_threads(threads)?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("mcstereo-{i}"))
        .build()
        .map_err(|e| Error::input(format!("cannot start {threads} threads: {e}")))
}

impl Network {
    /// Builds the network from a VarBuilder whose paths spell the checkpoint
    /// keys (without `module.`), after checking that `cfg` describes a model
    /// this code can run (the schedule indexes the blocks). Every tiered
    /// kernel of the model runs on `tier` ([`Tier::detect`] gives the default
    /// one).
    pub(crate) fn new(cfg: &Config, tier: Tier, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let device = vb.device().clone();
        let dtypes = |layer| layer_dtype(&device, cfg.feature_precision, layer);
        // Built concurrently: loading is mostly copying weights, layer by
        // layer, with serial stretches in each (the Winograd filters are
        // transformed on their first call).
        let update_blocks = || -> candle_core::Result<Vec<UpdateBlock>> {
            let blocks = cfg.update_blocks.par_iter().enumerate();
            blocks
                .map(|(i, &block)| {
                    UpdateBlock::new(cfg, block, tier, vb.pp(format!("update_block_{i}")))
                })
                .collect()
        };
        let encoders = || {
            rayon::join(
                || Fnet::new(cfg, tier, vb.pp("fnet"), &dtypes),
                || Cnet::new(cfg, tier, vb.pp("cnet")),
            )
        };
        let ((fnet, cnet), update_blocks) = rayon::join(encoders, update_blocks);
        Ok(Self {
            config: cfg.clone(),
            fnet: fnet?,
            cnet: cnet?,
            context_zqr_convs: ContextZqrConvs::new(cfg, tier, vb.pp("context_zqr_convs"))?,
            update_blocks: update_blocks?,
            device: vb.device().clone(),
            tier,
            pool: None,
        })
    }

    /// [`Network::new`] on a pool of `threads` threads of its own, which
    /// both builds the network and runs it.
    pub(crate) fn new_on_threads(
        cfg: &Config,
        tier: Tier,
        vb: VarBuilder,
        threads: usize,
    ) -> Result<Self> {
        let pool = thread_pool(threads)?;
        let mut net = pool.install(|| Self::new(cfg, tier, vb))?;
        net.pool = Some(Arc::new(pool));
        Ok(net)
    }

    /// This network on a pool of `threads` threads of its own, sharing its weights.
    pub(crate) fn with_threads(mut self, threads: usize) -> Result<Self> {
        self.pool = Some(Arc::new(thread_pool(threads)?));
        Ok(self)
    }

    pub(crate) fn isa(&self) -> Isa {
        self.tier.isa()
    }

    /// The token the kernels take for [`Network::isa`].
    pub(crate) fn tier(&self) -> Tier {
        self.tier
    }

    pub(crate) fn config(&self) -> &Config {
        &self.config
    }

    pub(crate) fn device(&self) -> &Device {
        &self.device
    }

    pub(crate) fn feature_dtype(&self) -> DType {
        self.fnet.dtype()
    }

    pub(crate) fn threads(&self) -> usize {
        match &self.pool {
            Some(pool) => pool.current_num_threads(),
            None => rayon::current_num_threads(),
        }
    }

    /// Runs `f` on the network's pool, or in place without one.
    fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(f),
            None => f(),
        }
    }

    /// Encoders, volume, pyramid and initial hypotheses for images in 0..255,
    /// (B, 3, H, W) with H and W multiples of 32, timing its stages on
    /// `clock`. The encoders run one after the other, each on all threads:
    /// side by side they would hold their activations at once, and the peak
    /// memory comes in the encoders (docs/performance.md, "Memory", has the
    /// peak and time of both orders).
    fn prepare(
        &self,
        left: &Tensor,
        right: &Tensor,
        mut clock: Option<&mut Clock>,
    ) -> Result<Prepared> {
        // Inputs from another device are moved to the model's.
        let normalise = |x: &Tensor| x.to_device(&self.device)?.affine(2.0 / 255.0, -1.0);
        let (left, right) = (normalise(left)?, normalise(right)?);
        lap(&mut clock, "other")?;
        let (net, gates) = self.context_zqr_convs.split(&self.cnet.forward(&left)?)?;
        lap(&mut clock, "cnet")?;
        let features = |x: &Tensor| self.fnet.forward(&x.to_dtype(self.fnet.dtype())?);
        let (fmap_left, fmap_right) = (features(&left)?, features(&right)?);
        lap(&mut clock, "fnet")?;
        let depth = self.config.volume_depth();
        let sums = layer_dtype(
            &self.device,
            self.config.feature_precision,
            FnetLayer::Volume,
        );
        let (fmap_left, fmap_right) = (fmap_left.to_dtype(sums)?, fmap_right.to_dtype(sums)?);
        let volume = correlation_volume(&fmap_left, &fmap_right, depth, self.tier)?
            .to_dtype(left.dtype())?;
        let disp_topk = initial_hypotheses(&volume, self.config.peaks)?;
        let pyramid = CostPyramid::new(&volume, self.config.corr_levels)?;
        lap(&mut clock, "volume")?;
        if net.len() != self.config.n_gru_layers {
            return Err(Error::bug("the context encoder must give every GRU level"));
        }
        Ok(Prepared {
            context: net[0].clone(),
            net,
            gates,
            pyramid,
            disp_topk,
        })
    }

    /// Runs `iters` iterations on images whose sides are multiples of 32 and
    /// returns the last one's upsampled outputs, (B, 1, H, W), with
    /// `confidence` also its confidence (see [`update::Refined::confidence`])
    /// upsampled with the same convex mask as the disparity. With an
    /// observer, every iteration is upsampled and reported; without one, only
    /// the last (the mask head runs only where its output is used).
    pub(crate) fn run(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        confidence: bool,
        hooks: Hooks,
    ) -> Result<Output> {
        check_iters(iters)?;
        let Hooks {
            mut observer,
            mut progress,
            mut clock,
        } = hooks;
        let Prepared {
            mut net,
            gates,
            context,
            pyramid,
            mut disp_topk,
        } = self.install(|| self.prepare(left, right, clock.as_deref_mut()))?;
        let mut block_gates = BlockGates::new(&gates, &context);
        let mut last = None;
        for index in 0..iters {
            let is_last = index + 1 == iters;
            let want = Want {
                mask: observer.is_some() || is_last,
                confidence: confidence && is_last,
            };
            let (next, output) = self.install(|| {
                let step = Step {
                    index,
                    gates: &mut block_gates,
                    pyramid: &pyramid,
                    disp_topk: &disp_topk,
                    want,
                };
                self.step(step, &mut net, clock.as_deref_mut(), &mut Unprobed)
            })?;
            if let Some(output) = output {
                if let Some(observer) = observer.as_mut() {
                    observer(&IterationTrace {
                        index,
                        stage: self.config.stage(index),
                        disp_topk: &disp_topk,
                        disparity_up: &output.disparity,
                    })?;
                }
                last = Some(output);
            }
            disp_topk = next;
            if let Some(progress) = progress.as_mut() {
                progress(index + 1, iters)?;
            }
        }
        last.ok_or_else(|| Error::bug("the last iteration gave no output"))
    }

    /// One iteration: lookup, update, refinement; returns the next hypotheses
    /// and, when `want.mask`, the outputs upsampled to the input size. Runs on
    /// the caller's thread (the loop above installs it on the pool); `probe`
    /// sees each intermediate and gives what the iteration goes on with.
    pub(crate) fn step(
        &self,
        step: Step,
        net: &mut [Tensor],
        mut clock: Option<&mut Clock>,
        probe: &mut dyn Probe,
    ) -> Result<(Tensor, Option<Output>)> {
        let Step {
            index,
            gates,
            pyramid,
            disp_topk,
            want,
        } = step;
        let stage = self.config.stage(index);
        let block = &self.update_blocks[stage.update_block];
        let lookup = pyramid.lookup(disp_topk, stage.radius)?;
        let corr = probe.correlation(lookup.corr)?;
        lap(&mut clock, "lookup")?;
        let gates = gates.of(stage.update_block, block)?;
        let out = block.forward(net, gates, &corr, disp_topk, want.mask)?;
        probe.hidden(net)?;
        let delta_cost = probe.delta_cost(out.delta_cost)?;
        lap(&mut clock, &format!("update_block_{}", stage.update_block))?;
        let refined = refine(
            &lookup.local_cost,
            &delta_cost,
            disp_topk,
            stage.radius,
            stage.peaks_kept,
        )?;
        lap(&mut clock, "refine")?;
        let Some(mask) = out.mask else {
            return Ok((refined.disp_topk, None));
        };
        let mask = probe.mask(mask)?;
        let factor = self.config.factor();
        let confidence = match want.confidence {
            true => Some(upsample_confidence(&refined.confidence()?, &mask, factor)?),
            false => None,
        };
        let output = Output {
            disparity: upsample_disparity(&refined.disparity, &mask, factor)?,
            confidence,
        };
        lap(&mut clock, "upsample")?;
        Ok((refined.disp_topk, Some(output)))
    }

    /// The feature encoder alone on an image in 0..255; the result has the
    /// input's dtype.
    pub(crate) fn features(&self, image: &Tensor) -> Result<Tensor> {
        self.install(|| {
            let x = image
                .to_device(&self.device)?
                .affine(2.0 / 255.0, -1.0)?
                .to_dtype(self.fnet.dtype())?;
            Ok(self.fnet.forward(&x)?.to_dtype(image.dtype())?)
        })
    }

    /// The context encoder's outputs for an image normalised to -1..1.
    pub(crate) fn context(&self, image: &Tensor) -> Result<ContextOutputs> {
        Ok(self.install(|| self.cnet.forward(image))?)
    }

    /// The gate biases of every GRU level, from the context encoder's outputs.
    pub(crate) fn gates(&self, cnet: &ContextOutputs) -> Result<Vec<GateContext>> {
        Ok(self.context_zqr_convs.split(cnet)?.1)
    }
}

/// What an iteration goes on with at each intermediate: the run's own values
/// in a run; a dump's in `verify`, which compares each stage on the
/// original's inputs.
pub(crate) trait Probe {
    /// The correlation features the lookup gave.
    fn correlation(&mut self, corr: Tensor) -> Result<Tensor> {
        Ok(corr)
    }
    /// The GRU hidden states after the update.
    fn hidden(&mut self, _net: &[Tensor]) -> Result<()> {
        Ok(())
    }
    /// The update block's cost change.
    fn delta_cost(&mut self, delta: Tensor) -> Result<Tensor> {
        Ok(delta)
    }
    /// The convex upsampling mask.
    fn mask(&mut self, mask: Tensor) -> Result<Tensor> {
        Ok(mask)
    }
}

/// A run's probe: every value goes on as computed.
struct Unprobed;

impl Probe for Unprobed {}

/// The callbacks of one run.
#[derive(Default)]
pub(crate) struct Hooks<'a, 'o, 'p> {
    pub(crate) observer: Option<&'a mut Observer<'o>>,
    pub(crate) progress: Option<&'a mut Progress<'p>>,
    pub(crate) clock: Option<&'a mut Clock>,
}

/// The gate biases of the update block in use ([`UpdateBlock::gates`]), made
/// when its stage begins; one block's at a time, as the stages run in turn.
pub(crate) struct BlockGates<'a> {
    levels: &'a [GateContext],
    context: &'a Tensor,
    made: Option<(usize, Vec<GateContext>)>,
}

impl<'a> BlockGates<'a> {
    pub(crate) fn new(levels: &'a [GateContext], context: &'a Tensor) -> Self {
        Self {
            levels,
            context,
            made: None,
        }
    }

    /// The gate biases of `block`, the update block of index `index`.
    fn of(&mut self, index: usize, block: &UpdateBlock) -> Result<&[GateContext]> {
        if self.made.as_ref().is_none_or(|(made, _)| *made != index) {
            self.made = Some((index, block.gates(self.levels, self.context)?));
        }
        Ok(self.made.as_ref().map_or(&[], |(_, gates)| gates))
    }
}

/// What one iteration reads.
pub(crate) struct Step<'a, 'g> {
    pub(crate) index: usize,
    pub(crate) gates: &'a mut BlockGates<'g>,
    pub(crate) pyramid: &'a CostPyramid,
    pub(crate) disp_topk: &'a Tensor,
    pub(crate) want: Want,
}

/// What an iteration computes beyond the next hypotheses.
#[derive(Clone, Copy)]
pub(crate) struct Want {
    /// The mask head, and with it the upsampled disparity.
    pub(crate) mask: bool,
    /// The upsampled confidence (needs `mask`).
    pub(crate) confidence: bool,
}

/// What a run gives: the disparity in pixels and, on request, the confidence
/// in [0, 1] from the same forward pass, both (B, H, W) at the input size.
#[derive(Debug, Clone)]
pub struct Output {
    pub disparity: Tensor,
    pub confidence: Option<Tensor>,
}

/// Convex upsampling of a map that, unlike a disparity, does not scale with
/// the resolution: the kernel multiplies by `factor`, so divide first (exact,
/// the factor is a power of two). The mix of 9 values in [0, 1] stays in
/// [0, 1] up to rounding, which the clamp removes. On the outer ring of
/// coarse cells the zero padding pulls the confidence down, as it pulls the
/// disparity there down.
fn upsample_confidence(conf: &Tensor, mask: &Tensor, factor: usize) -> candle_core::Result<Tensor> {
    upsample_disparity(&(conf / factor as f64)?, mask, factor)?.clamp(0f32, 1f32)
}

/// The dtype of one layer of `fnet` or of the volume. The initial top-k
/// and every later pick compare costs that can differ by less than 1e-7:
/// float32 features send a few of those picks the other way from the
/// original's, and the flip spreads (0.5 % of case-a's pixels off by up to 1.8
/// px). Float64 features agree with the original's float32 ones better than
/// our own float32 ones do (relative L2 6.4e-7 against 2.3e-6), and `conv1`
/// alone in float64 (the default) brings them to 6.1e-7 and keeps every pick
/// of the parity cases. `Precision::Mixed` keeps only the volume's sums in
/// float64, and a split the layers it names (docs/parity.md, "Precision
/// split, layer by layer"). Other devices keep float32, where float64 is
/// slow or missing.
fn layer_dtype(device: &Device, precision: Precision, layer: FnetLayer) -> DType {
    if device.is_cpu() && precision.split().is_f64(layer) {
        DType::F64
    } else {
        DType::F32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_outside_1_to_the_cap_are_refused_with_the_cap() {
        let cap = max_threads();
        assert!(cap >= MAX_THREADS_PER_CPU);
        for bad in [0, cap + 1, 100_000] {
            let e = check_threads(bad).unwrap_err().to_string();
            assert!(e.contains(&cap.to_string()), "{bad}: {e}");
        }
        check_threads(1).unwrap();
        check_threads(cap).unwrap();
    }
}
