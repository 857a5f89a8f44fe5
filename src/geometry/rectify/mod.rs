//! From a raw stereo pair to the rectified pair the network needs, as
//! OpenCV rectifies it: `cv2.stereoRectify` (Bouguet, `CALIB_ZERO_DISPARITY`)
//! or `cv2.fisheye.stereoRectify` where the file gives no R1 R2 P1 P2, the
//! maps of `cv2.initUndistortRectifyMap`, and `cv2.remap`'s bilinear
//! sampling with black outside. The maps are built once per rig and size.

mod bouguet;
mod fisheye;
mod lens;
mod maps;
mod rodrigues;
mod turn;
mod unrectify;

use std::sync::OnceLock;

use crate::error::{Error, Result};
use crate::geometry::calib::Calibration;
use crate::geometry::rig::{Extrinsics, Rectification, Rig};
use crate::io::{FloatMap, Size, StereoImage};
use lens::Lens;
pub use maps::PixelMap;
use turn::Turn;

/// A rig's rectification for one image size: the maps of both cameras,
/// ready to rectify any number of pairs.
#[derive(Debug)]
pub struct Rectifier {
    size: Size,
    rectification: Rectification,
    turn: Turn,
    left_lens: Lens,
    left_map: PixelMap,
    right_map: PixelMap,
    baseline: f64,
    millimetres_per_unit: f64,
    unrectify_index: OnceLock<Vec<Option<usize>>>,
}

impl Rectifier {
    /// The rectification of `rig` for `size` images: the file's R1 R2 P1
    /// P2 where it gives them (then `alpha` is not used), else computed as
    /// OpenCV does with `alpha` in [0, 1] (0: only valid pixels, 1: every
    /// source pixel). Refuses a rig whose rectification at alpha 0 leaves
    /// the centre of either rectified image without a source pixel.
    pub fn new(rig: &Rig, size: Size, alpha: f64) -> Result<Rectifier> {
        if !(0.0..=1.0).contains(&alpha) {
            return Err(Error::input(format!(
                "alpha must be in [0, 1], got {alpha}"
            )));
        }
        if size.is_empty() {
            return Err(Error::input(format!("cannot rectify {size} images")));
        }
        if let Some(expected) = rig.image_size.filter(|&s| s != size) {
            return Err(Error::input(format!(
                "the calibration is for {expected} images, these are {size}"
            )));
        }
        let (left, right) = (Lens::new(&rig.left), Lens::new(&rig.right));
        let rectification =
            match (&rig.rectification, &rig.extrinsics) {
                (Some(given), _) => {
                    check_valid_centre(&left, &right, given, size)?;
                    given.clone()
                }
                (None, Some(extrinsics)) => compute(&left, &right, size, extrinsics, alpha)?,
                (None, None) => return Err(Error::input(
                    "the calibration gives neither R and T nor R1 R2 P1 P2: nothing to rectify by",
                )),
            };
        check_finite(&rectification)?;
        let turn = Turn::of(&rectification)?;
        let map = |lens: &Lens, r, p| -> Result<PixelMap> {
            let map = PixelMap::build(lens, r, p, size)?;
            Ok(map.relaid(turn.size(size), &turn.layout(size)))
        };
        let left_map = map(&left, &rectification.r1, &rectification.p1)?;
        let right_map = map(&right, &rectification.r2, &rectification.p2)?;
        Ok(Rectifier {
            size,
            baseline: baseline(rig.extrinsics.as_ref(), &rectification),
            millimetres_per_unit: rig.millimetres_per_unit.unwrap_or(1.0),
            rectification,
            turn,
            left_lens: left,
            left_map,
            right_map,
            unrectify_index: OnceLock::new(),
        })
    }

    /// The rectified pair, as the network sees it: turned by 90 degrees
    /// for a vertical rig (and by 180 where the right camera is on the
    /// left), so that the first camera is on the left with its epipolar
    /// lines on the rows. Values are whole grey levels (see `cv2.remap`).
    pub fn rectify(
        &self,
        left: &StereoImage,
        right: &StereoImage,
    ) -> Result<(StereoImage, StereoImage)> {
        for (side, image) in [("left", left), ("right", right)] {
            if image.size != self.size {
                return Err(Error::input(format!(
                    "the rectification is for {} images, the {side} image is {}",
                    self.size, image.size
                )));
            }
        }
        let (l, r) = rayon::join(|| self.left_map.remap(left), || self.right_map.remap(right));
        Ok((l, r))
    }

    /// R1 R2 P1 P2 as `cv2.stereoRectify` gives them (or the file did),
    /// before any turn.
    pub fn rectification(&self) -> &Rectification {
        &self.rectification
    }

    /// R1 R2 P1 P2 of the pair [`Rectifier::rectify`] returns, turned with
    /// it: what a calibration written next to those images must hold.
    pub fn output_rectification(&self) -> Rectification {
        self.turn.rectification(&self.rectification, self.size)
    }

    /// The rectified left camera (unturned, the frame of the outputs after
    /// [`Rectifier::turn_back`]) and the baseline `|T|`, for depth; `doffs`
    /// is the principal points' offset along the disparity as measured on
    /// the turned pair (0 where OpenCV computed the rectification).
    pub fn calibration(&self) -> Calibration {
        let p1 = &self.rectification.p1;
        let turned = self.output_rectification();
        Calibration {
            focal: p1[(0, 0)],
            cx: p1[(0, 2)],
            cy: p1[(1, 2)],
            baseline: self.baseline,
            millimetres_per_unit: self.millimetres_per_unit,
            doffs: turned.p2[(0, 2)] - turned.p1[(0, 2)],
        }
    }

    /// The maps of the left and right cameras, laid out as the pair
    /// [`Rectifier::rectify`] returns (turned with it).
    pub fn maps(&self) -> [&PixelMap; 2] {
        [&self.left_map, &self.right_map]
    }

    /// The size of the pair [`Rectifier::rectify`] returns.
    pub fn output_size(&self) -> Size {
        self.turn.size(self.size)
    }

    /// Whether the pair is turned for the network (a vertical rig, or one
    /// whose second camera is on the left).
    pub fn is_turned(&self) -> bool {
        self.turn != Turn::None
    }

    /// A map of the network's outputs (in the turned frame) in the rectified
    /// left camera's own frame.
    pub fn turn_back(&self, map: &FloatMap) -> Result<FloatMap> {
        check_size(map, self.output_size(), "turned rectified")?;
        let data = self.turn.inverse().apply(map.size, &map.data);
        FloatMap::new(map.kind, self.size, data)
    }

    /// A map of the rectified left camera (after [`Rectifier::turn_back`])
    /// on the raw left image's pixels: each raw pixel takes its nearest
    /// rectified pixel, and is NaN where none sees its ray.
    pub fn unrectify(&self, map: &FloatMap) -> Result<FloatMap> {
        check_size(map, self.size, "rectified")?;
        let index = self.unrectify_index.get_or_init(|| {
            let r = &self.rectification;
            unrectify::nearest_rectified(&self.left_lens, &r.r1, &r.p1, self.size, self.size)
        });
        let data = index
            .iter()
            .map(|i| i.map_or(f32::NAN, |i| map.data[i]))
            .collect();
        FloatMap::new(map.kind, self.size, data)
    }
}

fn check_size(map: &FloatMap, expected: Size, what: &str) -> Result<()> {
    if map.size == expected {
        return Ok(());
    }
    Err(Error::input(format!(
        "the {} map is {}, the {what} left image {expected}",
        map.kind.name(),
        map.size
    )))
}

/// `cv2.stereoRectify` for two pinhole lenses, refused where OpenCV's
/// valid region of either camera at alpha 0 is empty;
/// `cv2.fisheye.stereoRectify` for two fisheye ones, refused where the
/// centre of either rectified image at alpha 0 has no source pixel.
fn compute(
    left: &Lens,
    right: &Lens,
    size: Size,
    extrinsics: &Extrinsics,
    alpha: f64,
) -> Result<Rectification> {
    match (left.is_fisheye(), right.is_fisheye()) {
        (false, false) => {
            let (rectification, valid) =
                bouguet::stereo_rectify(left, right, size, extrinsics, alpha)?;
            if let Some(side) = ["left", "right"]
                .into_iter()
                .zip(valid)
                .find_map(|(s, v)| (!v).then_some(s))
            {
                return Err(Error::input(format!(
                    "the rectification at alpha 0 leaves no valid pixel in the {side} image \
                     (OpenCV's validPixROI is empty): are R and T those of this pair?"
                )));
            }
            Ok(rectification)
        }
        (true, true) => {
            let at_zero = fisheye::stereo_rectify(left, right, size, extrinsics, 0.0)?;
            check_valid_centre(left, right, &at_zero, size)?;
            fisheye::stereo_rectify(left, right, size, extrinsics, alpha)
        }
        _ => Err(Error::input(
            "one camera is fisheye and the other is not: OpenCV rectifies two of one model",
        )),
    }
}

fn check_finite(r: &Rectification) -> Result<()> {
    let finite =
        r.r1.iter()
            .chain(&r.r2)
            .chain(&r.p1)
            .chain(&r.p2)
            .all(|v| v.is_finite());
    let focal = r.p1[(0, 0)];
    if finite && focal > 0.0 {
        return Ok(());
    }
    Err(Error::input(format!(
        "the rectification is degenerate (P1's focal length {focal}, or a value not finite)"
    )))
}

/// The refusal of a rectification that leaves the images black: the centre
/// of each rectified image must see its raw image.
fn check_valid_centre(left: &Lens, right: &Lens, r: &Rectification, size: Size) -> Result<()> {
    check_finite(r)?;
    let centre = Size::new(1, 1);
    let (cx, cy) = ((size.width / 2) as f64, (size.height / 2) as f64);
    for (side, lens, rotation, p) in [("left", left, &r.r1, &r.p1), ("right", right, &r.r2, &r.p2)]
    {
        let mut p = *p;
        // A one-pixel map of the centre: the projection shifted onto it.
        p[(0, 2)] -= cx;
        p[(1, 2)] -= cy;
        let map = PixelMap::build(lens, rotation, &p, centre)?;
        if !map.is_inside(0, size) {
            return Err(Error::input(format!(
                "the rectification leaves no valid pixel: the {side} camera's \
                 rectified centre ({cx}, {cy}) samples ({:.1}, {:.1}), outside the {size} image",
                map.x[0], map.y[0]
            )));
        }
    }
    Ok(())
}

/// `|T|` where the file gives T, else the distance between the rectified
/// camera centres that P1 and P2 encode.
fn baseline(extrinsics: Option<&Extrinsics>, r: &Rectification) -> f64 {
    if let Some(e) = extrinsics {
        return e.translation.norm();
    }
    let offset = r.p2.column(3) - r.p1.column(3);
    offset.fixed_rows::<2>(0).norm() / r.p2[(0, 0)]
}
