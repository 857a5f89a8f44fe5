//! The network, one module per stage of the original: `fnet` ([`features`]),
//! `cnet` ([`context`]), the cost volume and its pyramid ([`correlation`]), the
//! multi-peak lookup ([`lookup`]), the update blocks ([`update`]) and the convex
//! upsampling ([`upsample`]). [`MCStereo`] runs them as the cascade.

pub mod config;
pub mod context;
pub mod correlation;
pub mod features;
pub mod layers;
pub mod lookup;
pub mod memory;
pub mod ops;
pub mod padding;
pub mod update;
pub mod upsample;

use std::sync::Arc;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;

use self::config::{Config, Precision, Stage};
use self::context::{ContextEncoder, ContextZqrConvs, GateContext};
use self::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use self::features::FeatureEncoder;
use self::lookup::multi_peak_lookup;
use self::padding::InputPadder;
use self::update::{refine, UpdateBlock};
use self::upsample::upsample_disparity;
use crate::error::{Error, Result};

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
pub type Observer<'o> = dyn FnMut(&IterationTrace) -> candle_core::Result<()> + 'o;

/// The MC-Stereo network. Field names follow the original module names.
#[derive(Debug, Clone)]
pub struct MCStereo {
    pub config: Config,
    pub fnet: FeatureEncoder,
    pub cnet: ContextEncoder,
    pub context_zqr_convs: ContextZqrConvs,
    pub update_blocks: Vec<UpdateBlock>,
    /// The model's own thread pool ([`MCStereo::with_threads`]); `None` runs on
    /// the caller's rayon pool.
    pool: Option<Arc<rayon::ThreadPool>>,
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

impl MCStereo {
    /// Builds the model from a VarBuilder whose paths spell the checkpoint keys
    /// (without `module.`).
    pub fn new(cfg: &Config, vb: VarBuilder) -> candle_core::Result<Self> {
        let feature_dtype = feature_dtype(vb.device(), cfg.feature_precision);
        let feature_vb = vb.pp("fnet").set_dtype(feature_dtype);
        let update_blocks = cfg
            .update_blocks
            .iter()
            .enumerate()
            .map(|(i, &block)| UpdateBlock::new(cfg, block, vb.pp(format!("update_block_{i}"))))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            config: cfg.clone(),
            fnet: FeatureEncoder::new(cfg, feature_vb)?,
            cnet: ContextEncoder::new(cfg, vb.pp("cnet"))?,
            context_zqr_convs: ContextZqrConvs::new(cfg, vb.pp("context_zqr_convs"))?,
            update_blocks,
            pool: None,
        })
    }

    /// Runs the model on a pool of `threads` threads of its own: every kernel,
    /// GEMM and element-wise op of [`MCStereo::run`], [`MCStereo::disparity`] and
    /// [`MCStereo::prepare`]. Without it the model runs on the caller's rayon
    /// pool (rayon's global pool: one thread per logical CPU, or
    /// `RAYON_NUM_THREADS`). No environment variable is read or set here, and
    /// candle's own element-wise pool stays out of the hot path (see `ops`).
    pub fn with_threads(mut self, threads: usize) -> Result<Self> {
        if threads == 0 {
            return Err(Error::input("threads must be at least 1"));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("mcstereo-{i}"))
            .build()
            .map_err(|e| Error::input(format!("cannot start {threads} threads: {e}")))?;
        self.pool = Some(Arc::new(pool));
        Ok(self)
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
    /// The three encoders run concurrently: each has serial stretches (small
    /// ops, the GEMM packing) that the others' work fills.
    pub fn prepare(&self, left: &Tensor, right: &Tensor) -> candle_core::Result<Prepared> {
        self.install(|| self.prepare_here(left, right))
    }

    fn prepare_here(&self, left: &Tensor, right: &Tensor) -> candle_core::Result<Prepared> {
        let normalise = |x: &Tensor| x.affine(2.0 / 255.0, -1.0);
        let (left, right) = (normalise(left)?, normalise(right)?);
        let features = |x: &Tensor| self.fnet.forward(&x.to_dtype(self.fnet.dtype())?);
        let (context, (fmap_left, fmap_right)) = rayon::join(
            || self.context_zqr_convs.split(&self.cnet.forward(&left)?),
            || rayon::join(|| features(&left), || features(&right)),
        );
        let (net, gates) = context?;
        let (fmap_left, fmap_right) = (fmap_left?, fmap_right?);
        let volume = correlation_volume(&fmap_left, &fmap_right, self.config.volume_depth())?
            .to_dtype(left.dtype())?;
        let disp_topk = initial_hypotheses(&volume, self.config.peaks)?;
        let pyramid = CostPyramid::new(&volume, self.config.corr_levels)?;
        let net: [Tensor; 3] = net
            .try_into()
            .map_err(|_| candle_core::Error::Msg("3 GRU levels".into()))?;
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
        mut observer: Option<&mut Observer>,
    ) -> candle_core::Result<Tensor> {
        let Prepared {
            mut net,
            gates,
            context,
            pyramid,
            mut disp_topk,
        } = self.prepare(left, right)?;
        let mut last = None;
        for index in 0..iters {
            let want_mask = observer.is_some() || index + 1 == iters;
            let (next, disparity_up) = self.install(|| {
                self.iterate(
                    index, &mut net, &gates, &context, &pyramid, &disp_topk, want_mask,
                )
            })?;
            if let Some(disparity_up) = disparity_up {
                if let Some(observer) = observer.as_mut() {
                    observer(&IterationTrace {
                        index,
                        stage: self.config.stage(index),
                        disp_topk: &disp_topk,
                        disparity_up: &disparity_up,
                    })?;
                }
                last = Some(disparity_up);
            }
            disp_topk = next;
        }
        last.ok_or_else(|| candle_core::Error::Msg("iters must be at least 1".into()))
    }

    /// One iteration: lookup, update, refinement; returns the next hypotheses
    /// and, with `want_mask`, the disparity upsampled to the input size. Runs on
    /// the model's pool; the observer is called outside (it need not be `Send`).
    #[allow(clippy::too_many_arguments)]
    fn iterate(
        &self,
        index: usize,
        net: &mut [Tensor; 3],
        gates: &[GateContext],
        context: &Tensor,
        pyramid: &CostPyramid,
        disp_topk: &Tensor,
        want_mask: bool,
    ) -> candle_core::Result<(Tensor, Option<Tensor>)> {
        let stage = self.config.stage(index);
        let block = &self.update_blocks[stage.update_block];
        let lookup = multi_peak_lookup(pyramid, disp_topk, stage.radius)?;
        let out = block.forward(net, gates, &lookup.corr, disp_topk, context, want_mask)?;
        let refined = refine(
            &lookup.local_cost,
            &out.delta_cost,
            disp_topk,
            stage.radius,
            stage.peaks_kept,
        )?;
        let disparity_up = match out.mask {
            Some(mask) => Some(upsample_disparity(
                &refined.disparity,
                &mask,
                self.config.factor(),
            )?),
            None => None,
        };
        Ok((refined.disp_topk, disparity_up))
    }

    /// Disparity of the left image, in pixels, at the input size: (B, H, W).
    /// Images are 0..255 float (B, 3, H, W) of any size; they are padded to a
    /// multiple of 32 by replication and the result is cropped back.
    pub fn disparity(&self, left: &Tensor, right: &Tensor, iters: usize) -> Result<Tensor> {
        check_pair(left, right, iters)?;
        let (_, _, h, w) = left.dims4()?;
        let padder = InputPadder::new(h, w);
        let disp = self.run(&padder.pad(left)?, &padder.pad(right)?, iters, None)?;
        Ok(padder.unpad(&disp.squeeze(1)?)?.contiguous()?)
    }

    /// Runs the feature encoder alone on an image in 0..255 (for parity checks and
    /// feature extraction). The result has the input's dtype.
    pub fn features(&self, image: &Tensor) -> candle_core::Result<Tensor> {
        self.install(|| {
            let x = image
                .affine(2.0 / 255.0, -1.0)?
                .to_dtype(self.fnet.dtype())?;
            self.fnet.forward(&x)?.to_dtype(image.dtype())
        })
    }
}

/// The precision of `fnet` and the volume. The initial top-k and every later
/// pick compare costs that can differ by less than 1e-7: float32 features send a
/// few of those picks the other way from the original's, and the flip spreads
/// (0.5 % of case-a's pixels off by up to 1.8 px). Float64 features agree with the
/// original's float32 ones better than our own float32 ones do (relative L2 6.3e-7
/// against 8.3e-7) and keep every pick of the parity cases. Other devices keep
/// float32, where float64 is slow or missing; `Precision::F32` asks for float32
/// on the CPU too (faster, a few picks differ).
fn feature_dtype(device: &Device, precision: Precision) -> DType {
    if device.is_cpu() && precision == Precision::F64 {
        DType::F64
    } else {
        DType::F32
    }
}

fn check_pair(left: &Tensor, right: &Tensor, iters: usize) -> Result<()> {
    if iters == 0 {
        return Err(Error::input("--iters must be at least 1"));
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
