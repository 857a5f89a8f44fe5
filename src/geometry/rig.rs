//! A stereo rig as calibration files describe it before rectification: two
//! cameras with their intrinsics and lens distortion, where the right camera
//! sits relative to the left, and the rectification when the file gives it.
//! The readers of `calib_formats` build it; `rectify` turns it into maps.

use nalgebra::{Matrix3, Matrix3x4, Vector3};

use crate::io::Size;

/// A lens distortion model with its coefficients, in OpenCV's order.
#[derive(Debug, Clone, PartialEq)]
pub enum Distortion {
    /// An ideal pinhole (no coefficients, or all of them zero).
    None,
    /// OpenCV's default, ROS `plumb_bob`, Kalibr `radtan`: k1 k2 p1 p2 k3
    /// (k3 is 0 where the file gives four).
    RadialTangential([f64; 5]),
    /// ROS `rational_polynomial`, OpenCV `CALIB_RATIONAL_MODEL`:
    /// k1 k2 p1 p2 k3 k4 k5 k6.
    Rational([f64; 8]),
    /// `cv2.fisheye`, ROS `equidistant`, Kalibr `equidistant`: k1 k2 k3 k4.
    Fisheye([f64; 4]),
}

/// One camera: the 3x3 matrix `[fx 0 cx; 0 fy cy; 0 0 1]` and its lens.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub matrix: Matrix3<f64>,
    pub distortion: Distortion,
}

/// The right camera's pose: `X_right = rotation * X_left + translation`,
/// as `cv2.stereoCalibrate` gives `R`, `T` and Kalibr `T_cn_cnm1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Extrinsics {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

/// A rectification given by the file, as `cv2.stereoRectify` returns it:
/// the rotations `R1`, `R2` into the rectified frames and the projections
/// `P1`, `P2` of the rectified cameras (`P2[0][3] = -f * baseline`).
#[derive(Debug, Clone, PartialEq)]
pub struct Rectification {
    pub r1: Matrix3<f64>,
    pub r2: Matrix3<f64>,
    pub p1: Matrix3x4<f64>,
    pub p2: Matrix3x4<f64>,
}

/// A calibrated, not yet rectified stereo rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub left: Camera,
    pub right: Camera,
    /// Absent where the file gives only the rectification (ROS camera_info).
    pub extrinsics: Option<Extrinsics>,
    /// Present where the file gives R1 R2 P1 P2; then it is used as given.
    pub rectification: Option<Rectification>,
    /// The image size the calibration was made for, where the file says.
    pub image_size: Option<Size>,
    /// The size of the rectified images that the file's `rectification` is
    /// for, where it differs from the raw size (KITTI's `S_rect_02`);
    /// `None`: the raw size.
    pub rectified_size: Option<Size>,
    /// Millimetres per unit of the translation (1000 for metres), where the
    /// format fixes the unit; `None` where it is the calibration target's.
    pub millimetres_per_unit: Option<f64>,
}
