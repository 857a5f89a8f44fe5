//! What `infer` can write besides the disparity: confidence, the left-right
//! check's mask, depth and point clouds. The flags are parsed here; the work
//! is done by `mcstereo::geometry`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use mcstereo::geometry::calib_formats::RECTIFY_FIRST;
use mcstereo::geometry::{
    check_max_depth, depth_map, point_cloud, write_ply, Calibration, CalibrationFile,
};
use mcstereo::io::{self, Colormap, MapKind, Size, StereoImage};
use mcstereo::predict::Prediction;

use super::output::{self, check_extension};
use super::rig::Rectify;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Also write a per-pixel confidence in [0, 1] (.npy, .pfm, or .png 8-bit
    /// 255 c): the softmax mass of the last refined cost within one sample of
    /// the chosen disparity, from the same forward pass.
    #[arg(long, value_name = "OUT")]
    pub confidence: Option<PathBuf>,
    /// Left-right consistency check: also compute the right view's disparity
    /// and mark left pixels whose match points back more than PX away as
    /// invalid (inf in .npy/.pfm, 0 in KITTI PNG). PX >= 0 [default for a
    /// bare --lr-check: 1.0].
    #[arg(long, value_name = "PX", num_args = 0..=1, default_missing_value = "1.0",
          allow_negative_numbers = true, value_parser = parse_tolerance)]
    pub lr_check: Option<f32>,
    /// Write the --lr-check result as an 8-bit PNG: 255 valid, 0 invalid.
    #[arg(long, value_name = "OUT.png", requires = "lr_check")]
    pub mask: Option<PathBuf>,
    /// Calibration file: Middlebury 2014 calib.txt or KITTI calib_cam_to_cam.txt
    /// of rectified images; with --rectify, the raw rig's (OpenCV YAML/XML,
    /// ROS camera_info, KITTI raw, Kalibr). Its image size, when given, must
    /// be the image's, unless --calib-scale auto.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["focal", "baseline"])]
    pub calib: Option<PathBuf>,
    /// `auto`: rescale a --calib made for another image size (f, cx, cy and
    /// doffs by the ratio of the sizes) instead of refusing it.
    #[arg(long, value_parser = ["auto"], requires = "calib")]
    pub calib_scale: Option<String>,
    /// Focal length in pixels (calibration by hand, with --baseline).
    #[arg(long, requires = "baseline", allow_negative_numbers = true)]
    pub focal: Option<f64>,
    /// Baseline in millimetres (calibration by hand, with --focal).
    #[arg(long, requires = "focal", allow_negative_numbers = true)]
    pub baseline: Option<f64>,
    /// Principal point x in pixels (by hand; default: the image centre).
    #[arg(long, requires = "focal", allow_negative_numbers = true)]
    pub cx: Option<f64>,
    /// Principal point y in pixels (by hand; default: the image centre).
    #[arg(long, requires = "focal", allow_negative_numbers = true)]
    pub cy: Option<f64>,
    /// Disparity offset cx_right - cx_left in pixels (by hand; default 0).
    #[arg(long, requires = "focal", allow_negative_numbers = true)]
    pub doffs: Option<f64>,
    /// Write depth Z = f * baseline / (d + doffs) in the baseline's unit
    /// (.npy, .pfm; .png: 16-bit millimetres, 0 invalid). Needs a calibration.
    #[arg(long, value_name = "OUT")]
    pub depth: Option<PathBuf>,
    /// Write the valid pixels as a coloured point cloud (binary PLY). Needs a calibration.
    #[arg(long, value_name = "OUT.ply")]
    pub ply: Option<PathBuf>,
    /// Leave points farther than this (baseline's unit, > 0) out of --ply; top
    /// of the --depth colour scale with --color (default: no limit).
    #[arg(long, value_name = "Z")]
    pub max_depth: Option<f64>,
}

fn parse_tolerance(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(px) if px.is_finite() && px >= 0.0 => Ok(px),
        _ => Err(format!("'{s}' is not a tolerance in pixels >= 0")),
    }
}

/// Where one pair's extra outputs go.
#[derive(Debug, Clone, Default)]
pub struct Paths {
    pub confidence: Option<PathBuf>,
    pub mask: Option<PathBuf>,
    pub depth: Option<PathBuf>,
    pub ply: Option<PathBuf>,
}

impl Paths {
    pub fn all(&self) -> impl Iterator<Item = &PathBuf> {
        [&self.confidence, &self.mask, &self.depth, &self.ply]
            .into_iter()
            .flatten()
    }

    /// Each path with the flag that asked for it.
    pub fn flagged(&self) -> impl Iterator<Item = (&'static str, &Path)> {
        [
            ("--confidence", &self.confidence),
            ("--mask", &self.mask),
            ("--depth", &self.depth),
            ("--ply", &self.ply),
        ]
        .into_iter()
        .filter_map(|(flag, p)| Some((flag, p.as_deref()?)))
    }

    /// The same outputs at the paths `f` gives, or its first error.
    pub fn try_map(&self, mut f: impl FnMut(&Path) -> Result<PathBuf>) -> Result<Paths> {
        let mut each = |p: &Option<PathBuf>| p.as_deref().map(&mut f).transpose();
        Ok(Paths {
            confidence: each(&self.confidence)?,
            mask: each(&self.mask)?,
            depth: each(&self.depth)?,
            ply: each(&self.ply)?,
        })
    }
}

/// A calibration read once, or the hand-given values, whose default
/// principal point depends on each image's size.
#[derive(Debug, Clone)]
pub enum Camera {
    File {
        path: PathBuf,
        file: CalibrationFile,
        /// `--calib-scale auto`.
        rescale: bool,
    },
    ByHand {
        focal: f64,
        baseline: f64,
        cx: Option<f64>,
        cy: Option<f64>,
        doffs: f64,
    },
    /// `--rectify`: the raw rig, whose rectified left camera gives depth.
    Rig(Arc<Rectify>),
}

impl Camera {
    /// The calibration of an image of `size`; one made for another size is
    /// refused, or rescaled with --calib-scale auto.
    pub fn for_image(&self, size: Size) -> Result<Calibration> {
        let calib = match self {
            Camera::Rig(rig) => rig.calibration(size)?,
            Camera::File {
                path,
                file,
                rescale,
            } => file.for_image(size, *rescale).with_context(|| {
                format!(
                    "--calib {}{}",
                    path.display(),
                    if *rescale {
                        ""
                    } else {
                        " (--calib-scale auto rescales it)"
                    }
                )
            })?,
            &Camera::ByHand {
                focal,
                baseline,
                cx,
                cy,
                doffs,
            } => Calibration {
                focal,
                cx: cx.unwrap_or((size.width as f64 - 1.0) / 2.0),
                cy: cy.unwrap_or((size.height as f64 - 1.0) / 2.0),
                baseline,
                millimetres_per_unit: 1.0,
                doffs,
            },
        };
        calib.validate().context("calibration")?;
        Ok(calib)
    }

    /// The raw rig that --rectify rectifies with.
    pub fn rig(&self) -> Option<&Rectify> {
        match self {
            Camera::Rig(rig) => Some(rig),
            _ => None,
        }
    }
}

impl Args {
    /// Checks the flags, the extensions and the calibration before any work;
    /// `color` is whether --color is given, `rig` the --rectify rig.
    pub fn check(&self, color: bool, rig: Option<Arc<Rectify>>) -> Result<Option<Camera>> {
        let maps = [("--confidence", &self.confidence), ("--depth", &self.depth)];
        for (flag, path) in maps {
            if let Some(p) = path {
                output::map_format(flag, p)?;
            }
        }
        if let Some(p) = &self.mask {
            check_extension("--mask", p, "png")?;
        }
        if let Some(p) = &self.ply {
            check_extension("--ply", p, "ply")?;
        }
        if let Some(m) = self.max_depth {
            check_max_depth(m).context("--max-depth")?;
        }
        if rig.as_ref().is_some_and(|r| r.unrectifies()) && self.depth.is_none() {
            bail!("--unrectify maps --depth onto the raw left image: add --depth, or drop --unrectify");
        }
        let camera = match rig {
            Some(rig) => Some(Camera::Rig(rig)),
            None => self.camera()?,
        };
        if camera.is_none() && (self.depth.is_some() || self.ply.is_some()) {
            bail!("--depth and --ply need a calibration: --calib FILE, or --focal F --baseline B");
        }
        if let Some(c @ Camera::ByHand { .. }) = &camera {
            c.for_image(Size::new(1, 1))?; // refuses a bad --focal or --baseline now
        }
        if let Some(Camera::File { file, .. }) = &camera {
            if self.calib_scale.is_some() && file.image_size.is_none() {
                bail!("--calib-scale auto: the --calib file gives no image size (width/height, S_rect_02) to scale from");
            }
        }
        let used_by_geometry = matches!(camera, Some(Camera::File { .. } | Camera::ByHand { .. }));
        self.check_used(used_by_geometry, color)?;
        Ok(camera)
    }

    /// Refuses a calibration or --max-depth that no output would use.
    fn check_used(&self, camera: bool, color: bool) -> Result<()> {
        let geometry = self.depth.is_some() || self.ply.is_some();
        if camera && !geometry {
            let flag = if self.calib.is_some() {
                "--calib"
            } else {
                "--focal/--baseline"
            };
            bail!("{flag} is used only by --depth and --ply: add one of them, or drop {flag}");
        }
        if self.max_depth.is_some() && !(self.ply.is_some() || (self.depth.is_some() && color)) {
            bail!("--max-depth limits --ply, and the --color scale of --depth: add --ply (or --depth with --color), or drop --max-depth");
        }
        Ok(())
    }

    pub fn camera(&self) -> Result<Option<Camera>> {
        if let Some(path) = &self.calib {
            return Ok(Some(Camera::File {
                path: path.clone(),
                file: CalibrationFile::read(path).map_err(with_rectify_advice)?,
                rescale: self.calib_scale.is_some(),
            }));
        }
        Ok(match (self.focal, self.baseline) {
            (Some(focal), Some(baseline)) => Some(Camera::ByHand {
                focal,
                baseline,
                cx: self.cx,
                cy: self.cy,
                doffs: self.doffs.unwrap_or(0.0),
            }),
            _ => None,
        })
    }

    /// The paths as given, for one pair.
    pub fn paths(&self) -> Paths {
        Paths {
            confidence: self.confidence.clone(),
            mask: self.mask.clone(),
            depth: self.depth.clone(),
            ply: self.ply.clone(),
        }
    }

    /// For one of many pairs: beside `output`, named `<output stem>_<flag's file name>`
    /// (`--depth depth.png` and `scene_im0.npy` give `scene_im0_depth.png`).
    pub fn paths_beside(&self, output: &Path) -> Paths {
        let stem = output.file_stem().unwrap_or_default();
        let beside = |flag: &Option<PathBuf>| {
            let mut name = stem.to_os_string();
            name.push("_");
            name.push(flag.as_ref()?.file_name()?);
            Some(output.with_file_name(name))
        };
        Paths {
            confidence: beside(&self.confidence),
            mask: beside(&self.mask),
            depth: beside(&self.depth),
            ply: beside(&self.ply),
        }
    }
}

/// Writes the extra outputs of one pair.
pub fn write(
    args: &Args,
    paths: &Paths,
    camera: Option<&Camera>,
    color: Option<Colormap>,
    left: &StereoImage,
    prediction: &Prediction,
) -> Result<()> {
    let disparity = &prediction.disparity;
    if let (Some(path), Some(c)) = (&paths.confidence, &prediction.confidence) {
        output::write_confidence(path, c, color)?;
    }
    if let (Some(path), Some(valid)) = (&paths.mask, &prediction.valid) {
        let data = valid.iter().map(|&v| if v { 1.0 } else { 0.0 }).collect();
        let mask = disparity.with_data(MapKind::Confidence, data)?;
        io::write_png8(path, &mask, |v| if v > 0.0 { 255 } else { 0 })?;
    }
    let Some(camera) = camera else { return Ok(()) };
    let calib = camera.for_image(disparity.size)?;
    if let Some(path) = &paths.depth {
        let z = depth_map(disparity, &calib);
        let z = match camera.rig() {
            Some(rig) => rig.depth_frame(z)?,
            None => z,
        };
        let max = args.max_depth.map(|m| m as f32);
        output::write_map(path, &z, color.map(|c| (c, max)))?;
    }
    if let Some(path) = &paths.ply {
        let points = point_cloud(disparity, left, &calib, args.max_depth)?;
        if points.is_empty() {
            // A PLY without vertices is one that Open3D refuses to read.
            match args.max_depth {
                Some(m) => bail!("--ply: no valid pixel is within --max-depth {m}: raise it"),
                None => bail!("--ply: no pixel has a valid depth"),
            }
        }
        write_ply(path, &points)?;
    }
    Ok(())
}

/// A raw or vertical rig given where a rectified calibration is read, with
/// the flags that rectify with it.
fn with_rectify_advice(e: mcstereo::Error) -> anyhow::Error {
    match e.to_string().contains(RECTIFY_FIRST) {
        true => anyhow::anyhow!(
            "{e}: add --rectify (and --calib-right for a ROS pair), or write the rectified pair \
             with `mcstereo rectify`"
        ),
        false => e.into(),
    }
}
