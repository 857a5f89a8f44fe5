//! A raw rig read from `--calib` (and `--calib-right`), rectified as OpenCV
//! does: what `mcstereo rectify` and `infer --rectify` share. One
//! [`Rectifier`] is built per image size, when the plan is checked (so that
//! a rig that cannot rectify these images is refused before any work), and
//! reused for every pair of that size.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context, Result};
use mcstereo::geometry::{Calibration, Rectifier, Rig};
use mcstereo::io::{FloatMap, MapKind, Size, StereoImage};
use mcstereo::predict::Prediction;

use super::infer::pair_size;

/// The flags of the rig besides `--calib`, in both commands.
#[derive(Debug, clap::Args)]
pub struct RigArgs {
    /// The right camera's file of a ROS camera_info pair (--calib is the left's).
    #[arg(long, value_name = "FILE")]
    pub calib_right: Option<PathBuf>,
    /// OpenCV's free scaling of the rectified images, in [0, 1]: 0 keeps only
    /// pixels that see the raw image, 1 keeps every raw pixel [default: 0].
    #[arg(long, value_name = "A", value_parser = parse_alpha)]
    pub alpha: Option<f64>,
}

/// `infer`'s flags of rectification.
#[derive(Debug, clap::Args)]
pub struct InferArgs {
    /// Rectify each raw pair with the --calib rig first (as `mcstereo
    /// rectify` does); every output is then in the rectified left camera's
    /// frame.
    #[arg(long, requires = "calib")]
    pub rectify: bool,
    /// Map --depth back onto the raw left image's pixels (NaN, or 0 in a
    /// .png, where no rectified pixel sees the raw one).
    #[arg(long, requires = "rectify")]
    pub unrectify: bool,
    #[command(flatten)]
    pub rig: RigArgs,
}

fn parse_alpha(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(a) if (0.0..=1.0).contains(&a) => Ok(a),
        _ => Err(format!("'{s}' is not a number in [0, 1]")),
    }
}

/// A rig and its rectifiers, one per image size.
#[derive(Debug)]
pub struct Rectify {
    calib: PathBuf,
    rig: Rig,
    alpha: f64,
    rescale: bool,
    unrectify: bool,
    by_size: Mutex<HashMap<Size, Arc<Rectifier>>>,
}

impl Rectify {
    /// Reads the rig; `rescale` is `--calib-scale auto`.
    pub fn read(calib: &Path, args: &RigArgs, rescale: bool, unrectify: bool) -> Result<Rectify> {
        let rig = Rig::read(calib, args.calib_right.as_deref())?;
        if rig.rectification.is_some() && args.alpha.is_some() {
            bail!(
                "--alpha: {} gives its own rectification (R1 R2 P1 P2), which is used as it is: drop --alpha",
                calib.display()
            );
        }
        if rescale && rig.image_size.is_none() {
            bail!(
                "--calib-scale auto: {} gives no image size to scale from",
                calib.display()
            );
        }
        Ok(Rectify {
            calib: calib.to_path_buf(),
            rig,
            alpha: args.alpha.unwrap_or(0.0),
            rescale,
            unrectify,
            by_size: Mutex::default(),
        })
    }

    /// `infer`'s rig, where --rectify is given.
    pub fn for_infer(
        args: &InferArgs,
        calib: Option<&Path>,
        rescale: bool,
    ) -> Result<Option<Arc<Rectify>>> {
        let rig = &args.rig;
        if !args.rectify {
            if rig.calib_right.is_some() || rig.alpha.is_some() {
                bail!("--calib-right and --alpha describe the raw rig that --rectify rectifies: add --rectify");
            }
            return Ok(None);
        }
        let calib = calib.context("--rectify needs --calib FILE")?;
        Ok(Some(Arc::new(Rectify::read(
            calib,
            rig,
            rescale,
            args.unrectify,
        )?)))
    }

    /// The rectifier of `size` images, built on first use.
    pub fn rectifier(&self, size: Size) -> Result<Arc<Rectifier>> {
        let mut by_size = self.by_size.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = by_size.get(&size) {
            return Ok(r.clone());
        }
        let context = || format!("--calib {}", self.calib.display());
        let rig = self
            .rig
            .for_image(size, self.rescale)
            .with_context(context)?;
        let rectifier = Arc::new(Rectifier::new(&rig, size, self.alpha).with_context(context)?);
        by_size.insert(size, rectifier.clone());
        Ok(rectifier)
    }

    /// Builds the rectifier of each pair's size from the image headers,
    /// refusing pairs of two sizes and a rig that cannot rectify them.
    pub fn check_pairs<'a>(
        &self,
        pairs: impl IntoIterator<Item = (&'a Path, &'a Path)>,
    ) -> Result<()> {
        for (left, right) in pairs {
            let size = pair_size(left, right)?;
            self.rectifier(size)
                .with_context(|| left.display().to_string())?;
        }
        Ok(())
    }

    /// The rectified pair as the network sees it.
    pub fn pair(
        &self,
        left: &StereoImage,
        right: &StereoImage,
    ) -> Result<(StereoImage, StereoImage)> {
        Ok(self.rectifier(left.size)?.rectify(left, right)?)
    }

    /// The rectified left camera of `rectified` images, for depth.
    pub fn calibration(&self, rectified: Size) -> Result<Calibration> {
        Ok(self.of_rectified(rectified)?.calibration())
    }

    /// The rectifier whose rectified images (before any turn) are of
    /// `size`: the outputs are in that frame, and a file's rectification
    /// may be for another size than the raw one (KITTI's S_rect_02). The
    /// pair's own rectifier is built by then; a size none has is a raw one.
    fn of_rectified(&self, size: Size) -> Result<Arc<Rectifier>> {
        let by_size = self.by_size.lock().unwrap_or_else(|e| e.into_inner());
        let built = by_size
            .values()
            .find(|r| r.rectified_size() == size)
            .cloned();
        drop(by_size);
        built.map_or_else(|| self.rectifier(size), Ok)
    }

    /// The network's outputs for a raw `size` pair, and its left image,
    /// in the rectified left camera's frame (turned back for a vertical rig).
    pub fn turn_back(
        &self,
        size: Size,
        left: &StereoImage,
        prediction: Prediction,
    ) -> Result<(StereoImage, Prediction)> {
        let r = self.rectifier(size)?;
        let valid = match prediction.valid {
            Some(valid) => {
                let ones = valid.iter().map(|&v| f32::from(u8::from(v))).collect();
                let map = prediction.disparity.with_data(MapKind::Confidence, ones)?;
                Some(r.turn_back(&map)?.data.iter().map(|&v| v > 0.0).collect())
            }
            None => None,
        };
        let confidence = prediction.confidence.map(|c| r.turn_back(&c)).transpose()?;
        let prediction = Prediction {
            disparity: r.turn_back(&prediction.disparity)?,
            confidence,
            valid,
        };
        Ok((r.turn_back_image(left)?, prediction))
    }

    /// `depth` in the frame the outputs are written in: the raw left
    /// image's with --unrectify, else the rectified left camera's.
    pub fn depth_frame(&self, depth: FloatMap) -> Result<FloatMap> {
        match self.unrectify {
            true => Ok(self.of_rectified(depth.size)?.unrectify(&depth)?),
            false => Ok(depth),
        }
    }

    pub fn unrectifies(&self) -> bool {
        self.unrectify
    }

    pub fn millimetres_per_unit(&self) -> f64 {
        self.rig.millimetres_per_unit.unwrap_or(1.0)
    }
}
