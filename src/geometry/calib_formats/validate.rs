//! The refusals of a calibration that cannot be right, before any work:
//! each names the field as the file names it.

use nalgebra::{Matrix3, Matrix3x4};

use crate::error::{Error, Result};
use crate::geometry::rig::{Camera, Rectification, Rig};
use crate::io::Size;

/// How the file names each part of a rig, for the refusals.
#[derive(Debug, Clone)]
pub(super) struct Names {
    pub cameras: [CameraNames; 2],
    pub rotation: String,
    pub translation: String,
    pub rectification: [String; 4],
}

#[derive(Debug, Clone)]
pub(super) struct CameraNames {
    pub matrix: String,
    pub distortion: String,
}

impl Names {
    /// OpenCV's `stereo_calib` names, in which the rig's parts are known.
    pub(super) fn opencv() -> Names {
        let camera = |i| CameraNames {
            matrix: format!("M{i}"),
            distortion: format!("D{i}"),
        };
        Names {
            cameras: [camera(1), camera(2)],
            rotation: "R".into(),
            translation: "T".into(),
            rectification: ["R1", "R2", "P1", "P2"].map(String::from),
        }
    }
}

/// A maximum deviation of `R^T R` from the identity, and of `det R` from 1,
/// above which a matrix is not a rotation (the bound).
const ROTATION_TOLERANCE: f64 = 1e-6;

impl Rig {
    /// Refuses what no rectification can use: a non-finite value, a focal
    /// length that is not positive, a principal point outside the image
    /// (where the size is known), a rotation that is not one, a zero
    /// baseline. The error names the field (OpenCV's names: M1, D1, R, T,
    /// R1, P1, ...).
    pub fn validate(&self) -> Result<()> {
        self.check(&Names::opencv()).map_err(Error::input)
    }

    pub(super) fn check(&self, names: &Names) -> std::result::Result<(), String> {
        for (camera, name) in [&self.left, &self.right].into_iter().zip(&names.cameras) {
            check_camera(camera, name, self.image_size)?;
        }
        if let Some(e) = &self.extrinsics {
            check_rotation(&e.rotation, &names.rotation)?;
            check_finite(e.translation.iter(), &names.translation)?;
            if e.translation.norm() == 0.0 {
                return Err(format!(
                    "key '{}': the baseline is zero: both cameras at one place",
                    names.translation
                ));
            }
        }
        if let Some(r) = &self.rectification {
            check_rectification(r, &names.rectification)?;
        }
        Ok(())
    }

    /// The rig for images of `size`. One of another size than the file's is
    /// refused unless `rescale`, which scales the camera matrices and the
    /// given projections by the ratio of the sizes (the aspect ratio must
    /// agree within 1 %). The principal points must lie in the image.
    pub fn for_image(&self, size: Size, rescale: bool) -> Result<Rig> {
        let mut rig = self.clone();
        match self.image_size {
            Some(file) if file != size => {
                if !rescale {
                    return Err(Error::input(format!(
                        "the calibration is for {file} images but this one is {size}: \
                         every depth would be off by the scale"
                    )));
                }
                let sx = size.width as f64 / file.width as f64;
                let sy = size.height as f64 / file.height as f64;
                if (sx / sy - 1.0).abs() > 0.01 {
                    return Err(Error::input(format!(
                        "the calibration is for {file} images but this one is {size}, \
                         another aspect ratio: not a rescaled image"
                    )));
                }
                rig.scale(sx, sy);
            }
            _ => {}
        }
        rig.image_size = Some(size);
        rig.validate()?;
        Ok(rig)
    }

    fn scale(&mut self, sx: f64, sy: f64) {
        let s = Matrix3::from_diagonal(&nalgebra::Vector3::new(sx, sy, 1.0));
        for camera in [&mut self.left, &mut self.right] {
            camera.matrix = s * camera.matrix;
        }
        if let Some(r) = &mut self.rectification {
            r.p1 = s * r.p1;
            r.p2 = s * r.p2;
        }
    }
}

pub(super) fn check_camera(
    camera: &Camera,
    names: &CameraNames,
    size: Option<Size>,
) -> std::result::Result<(), String> {
    let key = &names.matrix;
    check_intrinsics(&camera.matrix, key, size)?;
    let m = &camera.matrix;
    if m[(1, 0)] != 0.0 || m[(2, 0)] != 0.0 || m[(2, 1)] != 0.0 || m[(2, 2)] != 1.0 {
        return Err(format!(
            "key '{key}': not a camera matrix [fx s cx; 0 fy cy; 0 0 1]: {}",
            row_text(m.as_slice(), 3)
        ));
    }
    check_finite(camera.distortion.coefficients().iter(), &names.distortion)
}

/// The focal lengths and principal point of a camera or projection matrix.
fn check_intrinsics<S: nalgebra::Storage<f64, nalgebra::U3, C>, C: nalgebra::Dim>(
    m: &nalgebra::Matrix<f64, nalgebra::U3, C, S>,
    key: &str,
    size: Option<Size>,
) -> std::result::Result<(), String> {
    check_finite(m.iter(), key)?;
    for (axis, f) in [("fx", m[(0, 0)]), ("fy", m[(1, 1)])] {
        if f <= 0.0 {
            return Err(format!(
                "key '{key}': the focal length {axis} = {f} is not positive"
            ));
        }
    }
    if let Some(size) = size {
        let (cx, cy) = (m[(0, 2)], m[(1, 2)]);
        let inside =
            (0.0..=size.width as f64).contains(&cx) && (0.0..=size.height as f64).contains(&cy);
        if !inside {
            return Err(format!(
                "key '{key}': the principal point ({cx}, {cy}) is outside the {size} image"
            ));
        }
    }
    Ok(())
}

pub(super) fn check_rotation(r: &Matrix3<f64>, key: &str) -> std::result::Result<(), String> {
    check_finite(r.iter(), key)?;
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if off > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(format!(
            "key '{key}': not a rotation (|R^T R - I| = {off:.3e}, det R = {det}): {}",
            row_text(r.as_slice(), 3)
        ));
    }
    Ok(())
}

/// `R1 R2 P1 P2` in `names`' order: rotations, projections of positive
/// focal lengths, and cameras that are not at one place.
pub(super) fn check_rectification(
    r: &Rectification,
    names: &[String; 4],
) -> std::result::Result<(), String> {
    check_rotation(&r.r1, &names[0])?;
    check_rotation(&r.r2, &names[1])?;
    check_projection(&r.p1, &names[2])?;
    check_projection(&r.p2, &names[3])?;
    check_projection_baseline(r, &names[3])
}

pub(super) fn check_projection(p: &Matrix3x4<f64>, key: &str) -> std::result::Result<(), String> {
    check_intrinsics(p, key, None)
}

/// Refuses projections from one place; `key` names the right one.
pub(super) fn check_projection_baseline(
    r: &Rectification,
    key: &str,
) -> std::result::Result<(), String> {
    if projection_offset(&r.p1, &r.p2).norm() == 0.0 {
        return Err(format!(
            "key '{key}': the baseline is zero: both projections from one place"
        ));
    }
    Ok(())
}

/// The right projection's fourth column less the left's: `f * baseline`
/// along the rectified axis.
fn projection_offset(p1: &Matrix3x4<f64>, p2: &Matrix3x4<f64>) -> nalgebra::Vector3<f64> {
    p2.column(3) - p1.column(3)
}

pub(super) fn check_finite<'a>(
    values: impl Iterator<Item = &'a f64>,
    key: &str,
) -> std::result::Result<(), String> {
    let values: Vec<f64> = values.copied().collect();
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(format!("key '{key}': {v} is not a finite number")),
        None => Ok(()),
    }
}

/// A column-major slice's rows as `[a b c; d e f]`.
fn row_text(column_major: &[f64], rows: usize) -> String {
    let cols = column_major.len() / rows;
    let lines: Vec<String> = (0..rows)
        .map(|r| {
            let row: Vec<String> = (0..cols)
                .map(|c| column_major[c * rows + r].to_string())
                .collect();
            row.join(" ")
        })
        .collect();
    format!("[{}]", lines.join("; "))
}
