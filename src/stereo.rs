//! [`MCStereo`], the model as callers use it: loaded by a [`Builder`], run
//! by [`MCStereo::run`] on a pair of any size with [`Options`]. Every method
//! of `MCStereo` is here; the network it wraps is `model`'s.

use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::builder::Builder;
use crate::error::{Error, Result};
use crate::model::clock::{Clock, StageTimes};
use crate::model::config::Config;
use crate::model::padding::InputPadder;
use crate::model::{budget, check_iters, memory, Hooks, Network, Observer, Output, Progress};
use mcstereo_kernels::isa::Isa;

/// The MC-Stereo model: weights on a device, the SIMD tier its kernels run
/// on, the threads it runs on and the cap on the pairs it takes.
#[derive(Debug, Clone)]
pub struct MCStereo {
    net: Network,
    /// The cap on padded pixels that replaces the memory budget
    /// ([`MCStereo::with_max_pixels`]).
    max_pixels: Option<usize>,
}

/// Which image of the pair a run gives the disparity of.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum View {
    /// Left pixel x matches right pixel `x - d(x)`.
    #[default]
    Left,
    /// Right pixel x matches left pixel `x + d(x)`: the mirrored right image
    /// is a left view whose partner is the mirrored left image, so the model
    /// runs on that pair unchanged and its output is mirrored back.
    Right,
}

/// How [`MCStereo::run`] runs: `Options { iters: 8, confidence: true,
/// ..Options::default() }`.
pub struct Options<'a> {
    /// Iterations of the cascade, 1..=[`crate::MAX_ITERS`] (default 32, as
    /// the released models were trained).
    pub iters: usize,
    /// Also the confidence in [0, 1] of [`Output::confidence`]: the
    /// probability mass the last iteration's refined cost puts within one
    /// 1/4-scale sample step of its expected disparity, brought to the input
    /// size by the same convex upsampling as the disparity. The disparity is
    /// bit-identical with and without it.
    pub confidence: bool,
    /// The image whose disparity is computed (default the left one).
    pub view: View,
    /// Called with `(i, n)` after iteration `i` of `n`, i = 1..=n; an error
    /// it returns stops the run with that error.
    pub progress: Option<&'a mut Progress<'a>>,
    /// Called after every iteration with its hypotheses and upsampled
    /// disparity at the padded size (every iteration is then upsampled).
    pub observer: Option<&'a mut Observer<'a>>,
}

impl Default for Options<'_> {
    fn default() -> Self {
        Options {
            iters: 32,
            confidence: false,
            view: View::Left,
            progress: None,
            observer: None,
        }
    }
}

impl MCStereo {
    /// The options of a load, all at their defaults: the CPU, rayon's global
    /// pool, the precision of the config.
    pub fn builder() -> Builder {
        Builder::default()
    }

    /// Loads a model from a folder (config.json + model.safetensors), a `.pth`
    /// or `.safetensors` file (released configuration), or a hub repo id such
    /// as `owner/mc-stereo-sceneflow` (needs the `hub` feature), with the
    /// default options of [`MCStereo::builder`] on `device`.
    pub fn from_pretrained(source: impl AsRef<Path>, device: &Device) -> Result<Self> {
        Self::builder().device(device).load(source)
    }

    pub(crate) fn from_network(net: Network, max_pixels: Option<usize>) -> Self {
        Self { net, max_pixels }
    }

    /// The network, for `verify`'s stage-by-stage runs.
    pub(crate) fn network(&self) -> &Network {
        &self.net
    }

    /// Runs the model on a pair in 0..255 float, (B, 3, H, W), of any size:
    /// padded to a multiple of 32 by replication inside, the outputs cropped
    /// back to (B, H, W). A pair too large for this model's cap
    /// ([`MCStereo::with_max_pixels`]) or for the memory of the process is
    /// refused first, with an [`crate::ErrorKind::Limits`] error.
    pub fn run(&self, left: &Tensor, right: &Tensor, options: Options) -> Result<Output> {
        let Options {
            iters,
            confidence,
            view,
            progress,
            observer,
        } = options;
        let hooks = Hooks {
            observer,
            progress,
            clock: None,
        };
        match view {
            View::Left => self.padded(left, right, iters, confidence, hooks),
            View::Right => {
                let out = self.padded(
                    &mirrored(right)?,
                    &mirrored(left)?,
                    iters,
                    confidence,
                    hooks,
                )?;
                Ok(Output {
                    disparity: mirrored(&out.disparity)?,
                    confidence: out.confidence.as_ref().map(mirrored).transpose()?,
                })
            }
        }
    }

    /// The disparity of the left image in pixels, (B, H, W): [`MCStereo::run`]
    /// with `iters` iterations and nothing else.
    pub fn disparity(&self, left: &Tensor, right: &Tensor, iters: usize) -> Result<Tensor> {
        let options = Options {
            iters,
            ..Options::default()
        };
        Ok(self.run(left, right, options)?.disparity)
    }

    /// [`MCStereo::disparity`] with every stage timed: `fnet` (both images),
    /// `cnet` (with the `context_zqr_convs`), `volume` (with its pyramid and
    /// the initial top-k), then per iteration `lookup`, `update_block_N`,
    /// `refine`, and `upsample` for the last; `other` is the rest (padding,
    /// normalising, cropping).
    pub fn profile(&self, left: &Tensor, right: &Tensor, iters: usize) -> Result<StageTimes> {
        let mut clock = Clock::start(self.device())?;
        let hooks = Hooks {
            clock: Some(&mut clock),
            ..Hooks::default()
        };
        self.padded(left, right, iters, false, hooks)?;
        clock.lap("other")?;
        Ok(clock.times)
    }

    /// The feature encoder alone on an image in 0..255 (for parity checks and
    /// feature extraction). The result has the input's dtype.
    pub fn features(&self, image: &Tensor) -> Result<Tensor> {
        self.net.features(image)
    }

    /// Refuses an H x W pair too large for this model's cap
    /// ([`MCStereo::with_max_pixels`]) or for the memory of the process,
    /// before anything of its size is allocated: every run checks it, and a
    /// caller about to build a large pair can check it first.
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
        let need = memory::estimate_for(self.config(), height, width);
        memory::check_fits_after(need, (height, width), self.max_pixels, allocated).map(drop)
    }

    /// This model on a pool of `threads` threads of its own (see
    /// [`Builder::threads`]), sharing its weights: for running one set of
    /// weights at several thread counts, as `mcstereo bench --threads 1,2`
    /// does. Refuses 0 and more than [`crate::max_threads`] before starting any.
    pub fn with_threads(self, threads: usize) -> Result<Self> {
        Ok(Self {
            net: self.net.with_threads(threads)?,
            ..self
        })
    }

    /// This model with `max_pixels` as the cap on a pair's padded pixels
    /// instead of the memory budget of the process; `None` goes back to the
    /// budget.
    pub fn with_max_pixels(mut self, max_pixels: Option<usize>) -> Self {
        self.max_pixels = max_pixels;
        self
    }

    /// The architecture and schedule the model was built with.
    pub fn config(&self) -> &Config {
        self.net.config()
    }

    /// The device the weights are on and the model runs on.
    pub fn device(&self) -> &Device {
        self.net.device()
    }

    /// The SIMD tier this model's kernels run on.
    pub fn isa(&self) -> Isa {
        self.net.isa()
    }

    /// The number of threads the model runs on.
    pub fn threads(&self) -> usize {
        self.net.threads()
    }

    /// The dtype the feature encoder runs in (see [`crate::Precision`]).
    pub fn feature_dtype(&self) -> DType {
        self.net.feature_dtype()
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
        let (left, right) = (padder.pad(left)?, padder.pad(right)?);
        let out = self.net.run(&left, &right, iters, confidence, hooks)?;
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
}

/// `x` with its last dimension (the image width) reversed, on its own device.
fn mirrored(x: &Tensor) -> Result<Tensor> {
    let width = x.dim(x.rank() - 1)?;
    let reversed: Vec<u32> = (0..width as u32).rev().collect();
    let index = Tensor::from_vec(reversed, width, x.device())?;
    Ok(x.index_select(&index, x.rank() - 1)?)
}

fn check_pair(left: &Tensor, right: &Tensor, iters: usize) -> Result<()> {
    check_iters(iters)?;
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
}
