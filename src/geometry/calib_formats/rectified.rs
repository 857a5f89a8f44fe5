//! What a given rectification says of the rectified pair: its baseline and
//! the [`Calibration`] that turns its disparities into depth.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4, Vector3};

use crate::error::{Error, Result};
use crate::geometry::calib::{Calibration, CalibrationFile};
use crate::geometry::rig::{Distortion, Rectification, Rig};

/// The end of a refusal of a raw or vertical rig where a rectified one is
/// needed; the binary adds its flags to it.
pub const RECTIFY_FIRST: &str = "rectify the images with it first";

impl Rectification {
    /// `T` of the rectified pair: `X_right = X_left + T` in the rectified
    /// frames, from `P = K [I | t]` (`(-baseline, 0, 0)` for a horizontal
    /// rig with the right camera on the right).
    pub fn translation(&self) -> Vector3<f64> {
        let t = |p: &Matrix3x4<f64>| {
            let k = p.fixed_view::<3, 3>(0, 0).into_owned();
            k.try_inverse().unwrap_or_else(Matrix3::zeros) * p.column(3)
        };
        t(&self.p2) - t(&self.p1)
    }

    /// Whether the cameras are one above the other (`|T_y| > |T_x|`).
    pub fn is_vertical(&self) -> bool {
        let t = self.translation();
        t.y.abs() > t.x.abs()
    }

    /// The rectified left camera and the baseline `|T|`, for a horizontal
    /// rig; `None` for a vertical one, whose disparities run along y.
    pub fn calibration(&self, millimetres_per_unit: f64) -> Option<Calibration> {
        if self.is_vertical() {
            return None;
        }
        Some(Calibration {
            focal: self.p1[(0, 0)],
            cx: self.p1[(0, 2)],
            cy: self.p1[(1, 2)],
            baseline: -self.translation().x,
            millimetres_per_unit,
            doffs: self.p2[(0, 2)] - self.p1[(0, 2)],
        })
    }
}

/// A rig file read where a rectified calibration is wanted (`infer --calib`
/// without rectifying): only one that describes rectified images, as
/// `--write-calib` writes them (`R1 = R2 = I`, no distortion). The unit of
/// an OpenCV file is taken for millimetres, as a Middlebury file's is.
pub(crate) fn rectified_calibration(bytes: &[u8], path: &Path) -> Result<CalibrationFile> {
    let rig = Rig::decode(bytes, path, None)?;
    let rectified = |r: &&Rectification| {
        r.r1 == Matrix3::identity()
            && r.r2 == Matrix3::identity()
            && [&rig.left, &rig.right]
                .iter()
                .all(|c| c.distortion == Distortion::None)
    };
    let Some(rectification) = rig.rectification.as_ref().filter(rectified) else {
        return Err(Error::format(
            path,
            format!("the calibration of a raw (not rectified) rig: {RECTIFY_FIRST}"),
        ));
    };
    let calibration = rectification
        .calibration(rig.millimetres_per_unit.unwrap_or(1.0))
        .ok_or_else(|| {
            Error::format(
                path,
                format!("a vertical rig: {RECTIFY_FIRST}, which turns the pair"),
            )
        })?;
    calibration
        .validate()
        .map_err(|e| Error::format(path, e.to_string()))?;
    Ok(CalibrationFile {
        calibration,
        image_size: rig.image_size,
    })
}
