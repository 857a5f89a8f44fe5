//! From a stereo pair to everything a user asks of it in one call: the
//! disparity and, on request, its confidence and the left-right check. The
//! `mcstereo infer` command and the Python binding both go through here, so
//! they give the same bits.

use crate::error::{Error, Result};
use crate::geometry::{consistency_mask, invalidate};
use crate::io::{FloatMap, MapKind, StereoImage};
use crate::model::{check_iters, Progress};
use crate::stereo::{MCStereo, Options, View};

/// What to compute for a pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    pub iters: usize,
    /// Also the confidence in [0, 1] (one forward pass gives both).
    pub confidence: bool,
    /// Keep a pixel only where the right view's disparity agrees within this
    /// many pixels; the others become inf. Runs the model a second time.
    pub lr_check: Option<f32>,
}

impl Request {
    /// The disparity alone, after `iters` iterations.
    pub fn new(iters: usize) -> Self {
        Request {
            iters,
            confidence: false,
            lr_check: None,
        }
    }

    /// Forward passes the request takes, each of `iters` iterations.
    pub fn passes(&self) -> usize {
        1 + usize::from(self.lr_check.is_some())
    }
}

/// What the model gave for a pair, at the input size.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// In pixels; with the left-right check, inf where it failed.
    pub disparity: FloatMap,
    /// Of kind [`MapKind::Confidence`].
    pub confidence: Option<FloatMap>,
    /// The left-right check's result, true where consistent.
    pub valid: Option<Vec<bool>>,
}

/// Runs `request` on a pair of the same size. `progress` sees every
/// iteration of every pass, after it, numbered 1..=n over all of them, and
/// may stop the run. A pair too large for the memory of the process is
/// refused first, with an [`crate::ErrorKind::Limits`] error (see
/// [`MCStereo::check_fits`]).
pub fn predict(
    model: &MCStereo,
    left: &StereoImage,
    right: &StereoImage,
    request: &Request,
    progress: &mut Progress,
) -> Result<Prediction> {
    check_request(left, right, request)?;
    // The caller holds the pair; the tensors made of it are a second copy.
    model.check_fits_holding(left.size.height, left.size.width, 1)?;
    let total = request.passes() * request.iters;
    let device = model.device();
    let (l, r) = (left.to_tensor(device)?, right.to_tensor(device)?);
    let mut first = |i: usize, _: usize| progress(i, total);
    let options = Options {
        iters: request.iters,
        confidence: request.confidence,
        progress: Some(&mut first),
        ..Options::default()
    };
    let out = model.run(&l, &r, options)?;
    let mut disparity = FloatMap::from_tensor(MapKind::Disparity, &out.disparity)?;
    let confidence = out
        .confidence
        .map(|c| FloatMap::from_tensor(MapKind::Confidence, &c))
        .transpose()?;
    let valid = match request.lr_check {
        None => None,
        Some(tolerance) => {
            let mut second = |i: usize, n: usize| progress(n + i, total);
            let options = Options {
                iters: request.iters,
                view: View::Right,
                progress: Some(&mut second),
                ..Options::default()
            };
            let right_view = model.run(&l, &r, options)?.disparity;
            let right_view = FloatMap::from_tensor(MapKind::Disparity, &right_view)?;
            let valid = consistency_mask(&disparity, &right_view, tolerance)?;
            invalidate(&mut disparity, &valid);
            Some(valid)
        }
    };
    Ok(Prediction {
        disparity,
        confidence,
        valid,
    })
}

/// Refuses, before any work, what the run would refuse after it.
fn check_request(left: &StereoImage, right: &StereoImage, request: &Request) -> Result<()> {
    if left.size != right.size {
        return Err(Error::input(format!(
            "the left image is {} but the right one is {}: a stereo pair has one size",
            left.size, right.size
        )));
    }
    check_iters(request.iters)?;
    match request.lr_check {
        Some(t) if !(t.is_finite() && t >= 0.0) => Err(Error::input(format!(
            "the left-right tolerance must be a finite number of pixels >= 0, got {t}"
        ))),
        _ => Ok(()),
    }
}
