//! The network, one module per stage of the original: `fnet` ([`features`]),
//! `cnet` ([`context`]), the cost volume and its pyramid ([`correlation`]), the
//! multi-peak lookup ([`lookup`]), the update blocks ([`update`]) and the convex
//! upsampling ([`upsample`]). [`MCStereo`] runs them as the cascade, with
//! every tiered kernel on the SIMD tier chosen when the model is built.

pub mod budget;
pub mod clock;
pub mod config;
pub mod context;
pub mod correlation;
pub mod features;
pub mod layers;
pub mod lookup;
pub mod memory;
pub mod padding;
pub mod update;
pub mod upsample;

use std::sync::Arc;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use self::clock::{lap, Clock, StageTimes};
use self::config::{Config, Precision, Stage};
use self::context::{ContextEncoder, ContextZqrConvs, GateContext};
use self::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use self::features::FeatureEncoder;
use self::padding::InputPadder;
use self::update::{refine, UpdateBlock};
use self::upsample::upsample_disparity;
use crate::error::{Error, Result};
use crate::kernels::isa::{Isa, IsaError};

/// What the model hands an observer after each iteration (see `MCStereo::run`).
pub struct IterationTrace<'a> {
    pub index: usize,
    pub stage: &'a Stage,
    /// The hypotheses this iteration started from, (B, K, h, w).
    pub disp_topk: &'a Tensor,
    /// This iteration's disparity upsampled to the input size, (B, 1, H, W).
    pub disparity_up: &'a Tensor,
}

/// Called after every iteration; returning an error stops the run.
pub type Observer<'o> = dyn FnMut(&IterationTrace) -> Result<()> + 'o;

/// Called with `(iteration, iterations)` before every iteration, for progress
/// bars and cancellation: returning an error stops the run with that error.
pub type Progress<'p> = dyn FnMut(usize, usize) -> Result<()> + 'p;

/// The MC-Stereo network. Field names follow the original module names.
#[derive(Debug, Clone)]
pub struct MCStereo {
    // Crate-private: the schedule in `config` indexes `update_blocks`, so
    // neither may change after `new` checked them together.
    pub(crate) config: Config,
    pub(crate) fnet: FeatureEncoder,
    pub(crate) cnet: ContextEncoder,
    pub(crate) context_zqr_convs: ContextZqrConvs,
    pub(crate) update_blocks: Vec<UpdateBlock>,
    device: Device,
    /// The SIMD tier every tiered kernel of this model runs on.
    isa: Isa,
    /// The model's own thread pool (`Builder::threads`); `None` runs on
    /// the caller's rayon pool.
    pool: Option<Arc<rayon::ThreadPool>>,
    /// The cap on padded pixels that replaces the memory budget
    /// ([`MCStereo::with_max_pixels`]).
    max_pixels: Option<usize>,
}

/// Everything computed once per pair, before the iterations.
pub struct Prepared {
    pub net: [Tensor; 3],
    pub gates: Vec<GateContext>,
    /// `net[0]` before the first update: the motion encoder's constant context.
    pub context: Tensor,
    pub pyramid: CostPyramid,
    pub disp_topk: Tensor,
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

impl MCStereo {
    /// Builds the model from a VarBuilder whose paths spell the checkpoint keys
    /// (without `module.`), after checking that `cfg` describes a model this
    /// code can run (the schedule indexes the blocks) and that this CPU runs
    /// `isa`, the tier every tiered kernel of the model then uses
    /// ([`crate::kernels::isa::resolve`] gives the default one).
    pub fn new(cfg: &Config, isa: Isa, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        isa.check()?;
        let (feature_dtype, _) = precision_dtypes(vb.device(), cfg.feature_precision);
        let feature_vb = vb.pp("fnet").set_dtype(feature_dtype);
        // Built concurrently: loading is mostly copying weights, layer by
        // layer, with serial stretches in each (the Winograd filters are
        // transformed on their first call).
        let update_blocks = || -> candle_core::Result<Vec<UpdateBlock>> {
            let blocks = cfg.update_blocks.par_iter().enumerate();
            blocks
                .map(|(i, &block)| {
                    UpdateBlock::new(cfg, block, isa, vb.pp(format!("update_block_{i}")))
                })
                .collect()
        };
        let encoders = || {
            rayon::join(
                || FeatureEncoder::new(cfg, isa, feature_vb),
                || ContextEncoder::new(cfg, isa, vb.pp("cnet")),
            )
        };
        let ((fnet, cnet), update_blocks) = rayon::join(encoders, update_blocks);
        Ok(Self {
            config: cfg.clone(),
            fnet: fnet?,
            cnet: cnet?,
            context_zqr_convs: ContextZqrConvs::new(cfg, isa, vb.pp("context_zqr_convs"))?,
            update_blocks: update_blocks?,
            device: vb.device().clone(),
            isa,
            pool: None,
            max_pixels: None,
        })
    }

    /// The SIMD tier this model's kernels run on.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// This model on a pool of `threads` threads of its own (see
    /// [`crate::checkpoint::builder::Builder::threads`]), sharing its weights:
    /// for running one set of weights at several thread counts, as
    /// `mcstereo bench --threads 1,2` does. Refuses 0 and more than
    /// [`max_threads`] before starting any.
    pub fn with_threads(mut self, threads: usize) -> Result<Self> {
        self.pool = Some(Arc::new(thread_pool(threads)?));
        Ok(self)
    }

    /// This model with `max_pixels` as the cap on a pair's padded pixels
    /// instead of the memory budget of the process (see
    /// [`memory::check_fits`]); `None` goes back to the budget.
    pub fn with_max_pixels(mut self, max_pixels: Option<usize>) -> Self {
        self.max_pixels = max_pixels;
        self
    }

    /// Refuses, with [`Error::Memory`], an H x W pair too large for this
    /// model's cap ([`MCStereo::with_max_pixels`]) or for the memory of the
    /// process, before anything of its size is allocated: every run checks it,
    /// and a caller about to build a large pair can check it first.
    pub fn check_fits(&self, height: usize, width: usize) -> Result<()> {
        self.check_fits_holding(height, width, 0)
    }

    /// [`MCStereo::check_fits`] by a caller already holding `held` copies of
    /// the pair as f32 planes.
    pub(crate) fn check_fits_holding(
        &self,
        height: usize,
        width: usize,
        held: usize,
    ) -> Result<()> {
        let allocated = memory::pair_bytes(height, width, held);
        memory::check_fits_after(height, width, self.max_pixels, allocated).map(drop)
    }

    /// [`MCStereo::new`] on a pool of `threads` threads of its own, which
    /// both builds the model and runs it.
    pub(crate) fn new_on_threads(
        cfg: &Config,
        isa: Isa,
        vb: VarBuilder,
        threads: usize,
    ) -> Result<Self> {
        let pool = thread_pool(threads)?;
        let mut model = pool.install(|| Self::new(cfg, isa, vb))?;
        model.pool = Some(Arc::new(pool));
        Ok(model)
    }

    /// The architecture and schedule the model was built with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The device the weights are on and the model runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The dtype the feature encoder runs in (see [`Precision`]).
    pub fn feature_dtype(&self) -> DType {
        self.fnet.dtype()
    }

    /// The number of threads the model runs on.
    pub fn threads(&self) -> usize {
        match &self.pool {
            Some(pool) => pool.current_num_threads(),
            None => rayon::current_num_threads(),
        }
    }

    /// Runs `f` on the model's pool, or in place without one.
    fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(f),
            None => f(),
        }
    }

    /// Encoders, volume, pyramid and initial hypotheses for images in 0..255,
    /// (B, 3, H, W) with H and W multiples of 32.
    pub fn prepare(&self, left: &Tensor, right: &Tensor) -> Result<Prepared> {
        self.install(|| self.prepare_here(left, right, None))
    }

    /// [`MCStereo::prepare`], timing its stages on `clock`. The encoders run
    /// one after the other, each on all threads: side by side they would hold
    /// their activations at once, and the peak memory comes in the encoders
    /// (docs/performance.md, "Memory", has the peak and time of both orders).
    fn prepare_here(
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
        let (_, sums) = precision_dtypes(&self.device, self.config.feature_precision);
        let (fmap_left, fmap_right) = (fmap_left.to_dtype(sums)?, fmap_right.to_dtype(sums)?);
        let volume =
            correlation_volume(&fmap_left, &fmap_right, depth, self.isa)?.to_dtype(left.dtype())?;
        let disp_topk = initial_hypotheses(&volume, self.config.peaks)?;
        let pyramid = CostPyramid::new(&volume, self.config.corr_levels)?;
        lap(&mut clock, "volume")?;
        let net: [Tensor; 3] = net
            .try_into()
            .map_err(|_| Error::input("the context encoder must give 3 GRU levels"))?;
        Ok(Prepared {
            context: net[0].clone(),
            net,
            gates,
            pyramid,
            disp_topk,
        })
    }

    /// Runs `iters` iterations and returns the upsampled disparity (B, 1, H, W).
    /// With an observer, every iteration is upsampled and reported; without one,
    /// only the last (the mask head runs only where its output is used).
    pub fn run(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        observer: Option<&mut Observer>,
    ) -> Result<Tensor> {
        Ok(self
            .run_outputs(
                left,
                right,
                iters,
                Hooks {
                    observer,
                    ..Hooks::default()
                },
                false,
            )?
            .disparity)
    }

    /// [`MCStereo::run`], and with `confidence` also the last iteration's
    /// confidence (see [`update::Refined::confidence`]) upsampled with the same
    /// convex mask as the disparity.
    fn run_outputs(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        hooks: Hooks,
        confidence: bool,
    ) -> Result<Output> {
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
        } = self.install(|| self.prepare_here(left, right, clock.as_deref_mut()))?;
        let mut block_gates = BlockGates::new(&gates, &context);
        let mut last = None;
        for index in 0..iters {
            if let Some(progress) = progress.as_mut() {
                progress(index, iters)?;
            }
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
                self.iterate(step, &mut net, clock.as_deref_mut())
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
        }
        last.ok_or_else(|| Error::input("the iteration count must be at least 1, got 0"))
    }

    /// One iteration: lookup, update, refinement; returns the next hypotheses
    /// and, when `want.mask`, the outputs upsampled to the input size. Runs on
    /// the model's pool; the observer is called outside (it need not be `Send`).
    fn iterate(
        &self,
        step: Step,
        net: &mut [Tensor; 3],
        mut clock: Option<&mut Clock>,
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
        lap(&mut clock, "lookup")?;
        let gates = gates.of(stage.update_block, block)?;
        let out = block.forward(net, gates, &lookup.corr, disp_topk, want.mask)?;
        lap(&mut clock, &format!("update_block_{}", stage.update_block))?;
        let refined = refine(
            &lookup.local_cost,
            &out.delta_cost,
            disp_topk,
            stage.radius,
            stage.peaks_kept,
        )?;
        lap(&mut clock, "refine")?;
        let Some(mask) = out.mask else {
            return Ok((refined.disp_topk, None));
        };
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

    /// Disparity of the left image, in pixels, at the input size: (B, H, W).
    /// Images are 0..255 float (B, 3, H, W) of any size; they are padded to a
    /// multiple of 32 by replication and the result is cropped back.
    pub fn disparity(&self, left: &Tensor, right: &Tensor, iters: usize) -> Result<Tensor> {
        Ok(self
            .padded(left, right, iters, false, Hooks::default())?
            .disparity)
    }

    /// [`MCStereo::disparity`] and, from the same forward pass, a per-pixel
    /// confidence in [0, 1], (B, H, W): the probability mass that the last
    /// iteration's refined cost puts within one 1/4-scale sample step of its
    /// expected disparity ([`update::Refined::confidence`]), brought to the
    /// input size by the same convex upsampling as the disparity. The
    /// disparity is bit-identical to [`MCStereo::disparity`]'s.
    pub fn disparity_with_confidence(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
    ) -> Result<(Tensor, Tensor)> {
        let out = self.padded(left, right, iters, true, Hooks::default())?;
        let confidence = out
            .confidence
            .ok_or_else(|| Error::input("no confidence was computed"))?;
        Ok((out.disparity, confidence))
    }

    /// [`MCStereo::disparity`], and with `confidence` also the confidence of
    /// [`MCStereo::disparity_with_confidence`], calling `progress` before
    /// every iteration. The outputs are bit-identical to those two methods'.
    pub fn disparity_with_progress(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        confidence: bool,
        progress: &mut Progress,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let hooks = Hooks {
            progress: Some(progress),
            ..Hooks::default()
        };
        let out = self.padded(left, right, iters, confidence, hooks)?;
        Ok((out.disparity, out.confidence))
    }

    /// The disparity of the right image, (B, H, W): right pixel x matches
    /// left pixel `x + d_R(x)`. Mirrored, the right image is a left view
    /// whose partner is the mirrored left image, so the model runs on that
    /// pair unchanged and its output is mirrored back. `progress` is called
    /// before every iteration.
    pub fn right_disparity(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        progress: Option<&mut Progress>,
    ) -> Result<Tensor> {
        let hooks = Hooks {
            progress,
            ..Hooks::default()
        };
        let out = self.padded(&mirrored(right)?, &mirrored(left)?, iters, false, hooks)?;
        mirrored(&out.disparity)
    }

    /// Pads, runs, and crops both outputs back to the input size, (B, H, W).
    fn padded(
        &self,
        left: &Tensor,
        right: &Tensor,
        iters: usize,
        confidence: bool,
        hooks: Hooks,
    ) -> Result<Output> {
        check_pair(left, right, iters)?;
        let (_, _, h, w) = left.dims4()?;
        self.check_fits_holding(h, w, 1)?;
        let before = budget::address_space_in_use();
        let padder = InputPadder::new(h, w);
        let out = self.run_outputs(
            &padder.pad(left)?,
            &padder.pad(right)?,
            iters,
            hooks,
            confidence,
        )?;
        if let (Some(before), Some(after)) = (before, budget::address_space_in_use()) {
            memory::record_kept(after.saturating_sub(before));
        }
        let crop =
            |t: &Tensor| -> Result<Tensor> { Ok(padder.unpad(&t.squeeze(1)?)?.contiguous()?) };
        Ok(Output {
            disparity: crop(&out.disparity)?,
            confidence: out.confidence.as_ref().map(crop).transpose()?,
        })
    }

    /// [`MCStereo::disparity`] with every stage timed: `fnet` (both images),
    /// `cnet` (with the `context_zqr_convs`), `volume` (with its pyramid and
    /// the initial top-k), then per iteration `lookup`, `update_block_N`,
    /// `refine`, and `upsample` for the last; `other` is the rest (padding,
    /// normalising, cropping). The stages run as in a plain run, the encoders
    /// one after the other, so the times add up to about a plain run's.
    pub fn profile(&self, left: &Tensor, right: &Tensor, iters: usize) -> Result<StageTimes> {
        let mut clock = Clock::start(&self.device)?;
        let hooks = Hooks {
            clock: Some(&mut clock),
            ..Hooks::default()
        };
        self.padded(left, right, iters, false, hooks)?;
        clock.lap("other")?;
        Ok(clock.times)
    }

    /// Runs the feature encoder alone on an image in 0..255 (for parity checks and
    /// feature extraction). The result has the input's dtype.
    pub fn features(&self, image: &Tensor) -> Result<Tensor> {
        self.install(|| {
            let x = image
                .to_device(&self.device)?
                .affine(2.0 / 255.0, -1.0)?
                .to_dtype(self.fnet.dtype())?;
            Ok(self.fnet.forward(&x)?.to_dtype(image.dtype())?)
        })
    }
}

/// A tier that cannot be used is a bad input (`MCSTEREO_ISA`, or a tier asked
/// for that this CPU lacks).
impl From<IsaError> for Error {
    fn from(e: IsaError) -> Self {
        Error::input(e.to_string())
    }
}

/// The callbacks of one run.
#[derive(Default)]
struct Hooks<'a, 'o, 'p> {
    observer: Option<&'a mut Observer<'o>>,
    progress: Option<&'a mut Progress<'p>>,
    clock: Option<&'a mut Clock>,
}

/// The gate biases of the update block in use ([`UpdateBlock::gates`]), made
/// when its stage begins; one block's at a time, as the stages run in turn.
struct BlockGates<'a> {
    levels: &'a [GateContext],
    context: &'a Tensor,
    made: Option<(usize, Vec<GateContext>)>,
}

impl<'a> BlockGates<'a> {
    fn new(levels: &'a [GateContext], context: &'a Tensor) -> Self {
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
struct Step<'a, 'g> {
    index: usize,
    gates: &'a mut BlockGates<'g>,
    pyramid: &'a CostPyramid,
    disp_topk: &'a Tensor,
    want: Want,
}

/// What an iteration computes beyond the next hypotheses.
#[derive(Clone, Copy)]
struct Want {
    /// The mask head, and with it the upsampled disparity.
    mask: bool,
    /// The upsampled confidence (needs `mask`).
    confidence: bool,
}

/// The last iteration's upsampled outputs.
struct Output {
    disparity: Tensor,
    confidence: Option<Tensor>,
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

/// The dtypes of `fnet` and of the volume, in that order. The initial top-k
/// and every later pick compare costs that can differ by less than 1e-7:
/// float32 features send a few of those picks the other way from the
/// original's, and the flip spreads (0.5 % of case-a's pixels off by up to 1.8
/// px). Float64 features agree with the original's float32 ones better than
/// our own float32 ones do (relative L2 6.3e-7 against 8.3e-7) and keep every
/// pick of the parity cases. `Precision::Mixed` keeps only the volume's sums
/// in float64. Other devices keep float32, where float64 is slow or missing.
fn precision_dtypes(device: &Device, precision: Precision) -> (DType, DType) {
    match precision {
        _ if !device.is_cpu() => (DType::F32, DType::F32),
        Precision::F64 => (DType::F64, DType::F64),
        Precision::F32 => (DType::F32, DType::F32),
        Precision::Mixed => (DType::F32, DType::F64),
    }
}

/// `x` with its last dimension (the image width) reversed, on its own device.
fn mirrored(x: &Tensor) -> Result<Tensor> {
    let width = x.dim(x.rank() - 1)?;
    let reversed: Vec<u32> = (0..width as u32).rev().collect();
    let index = Tensor::from_vec(reversed, width, x.device())?;
    Ok(x.index_select(&index, x.rank() - 1)?)
}

fn check_pair(left: &Tensor, right: &Tensor, iters: usize) -> Result<()> {
    if iters == 0 {
        return Err(Error::input(
            "the iteration count must be at least 1, got 0",
        ));
    }
    let (l, r) = (left.dims(), right.dims());
    if l.len() != 4 || l[1] != 3 {
        return Err(Error::input(format!(
            "images must be (B, 3, H, W), got {l:?}"
        )));
    }
    if l != r {
        return Err(Error::input(format!(
            "left image is {l:?} but right image is {r:?}"
        )));
    }
    if l[2] == 0 || l[3] == 0 {
        return Err(Error::input(format!("images must not be empty, got {l:?}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirrored_reverses_every_row_of_every_plane() {
        let x = Tensor::arange(0f32, 12., &Device::Cpu)
            .unwrap()
            .reshape((1, 2, 2, 3))
            .unwrap();
        let got: Vec<f32> = mirrored(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(got, [2., 1., 0., 5., 4., 3., 8., 7., 6., 11., 10., 9.]);
    }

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
