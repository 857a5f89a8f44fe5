//! The calibration a pair of `camera_info` messages gives.

use nalgebra::{Matrix3, Matrix3x4};

use super::msg::CameraInfo;
use crate::geometry::calib_formats::{ros_rig, RosCamera};
use crate::geometry::{Calibration, Camera, Distortion, Rig};
use crate::io::Size;

const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Whether the images of `info` are already rectified: no distortion and an
/// identity rectification rotation.
pub fn is_rectified(info: &CameraInfo) -> bool {
    info.d.iter().all(|&d| d == 0.0)
        && info
            .r
            .iter()
            .zip(IDENTITY)
            .all(|(a, b)| (a - b).abs() < 1e-12)
}

/// The depth calibration of an already rectified pair of `size` from `P` of
/// each side (`P_right[3] = -fx * baseline`, metres in ROS). Raw images
/// (distortion or a rectification rotation) are refused: they need
/// rectifying first, by the [`raw_rig`] of the pair.
pub fn rectified_calibration(
    left: &CameraInfo,
    right: &CameraInfo,
    size: Size,
) -> Result<Calibration, String> {
    for (side, info) in [("left", left), ("right", right)] {
        if !is_rectified(info) {
            return Err(format!(
                "the {side} camera_info has distortion d = {:?} or a rectification r that is not the identity: \
                 its images are raw, and need rectifying first (see raw_rig)",
                info.d
            ));
        }
    }
    let rig = raw_rig(left, right, size)?;
    let calibration = rig
        .rectification
        .and_then(|r| r.calibration(1000.0))
        .ok_or(
            "the camera_info projections are of a vertical rig, whose disparities run along y",
        )?;
    calibration
        .validate()
        .map_err(|e| format!("the camera_info projections (P_right[3] = -fx * baseline): {e}"))?;
    Ok(calibration)
}

/// The raw rig of a camera_info pair for images of `size`, as a ROS
/// `camera_info` pair of files gives it: K and D of each camera, and the
/// rectification R and P that `stereo_image_proc` applies. Checked as
/// [`Rig::validate`] checks a file's. A camera_info of 0x0 (size not set)
/// takes the images' size.
pub fn raw_rig(left: &CameraInfo, right: &CameraInfo, size: Size) -> Result<Rig, String> {
    let camera = |side: &str, info: &CameraInfo| -> Result<RosCamera, String> {
        let given = Size::new(info.height as usize, info.width as usize);
        if (info.width, info.height) != (0, 0) && given != size {
            return Err(format!(
                "the {side} camera_info is for {given} images, the images are {size}"
            ));
        }
        let distortion = Distortion::from_model(&info.distortion_model, &info.d)
            .map_err(|e| format!("the {side} camera_info's distortion: {e}"))?;
        Ok(RosCamera {
            camera: Camera {
                matrix: Matrix3::from_row_slice(&info.k),
                distortion,
            },
            rotation: Matrix3::from_row_slice(&info.r),
            projection: Matrix3x4::from_row_slice(&info.p),
            size,
        })
    };
    let rig = ros_rig(camera("left", left)?, camera("right", right)?)
        .map_err(|e| format!("the camera_info pair: {e}"))?;
    rig.validate()
        .map_err(|e| format!("the camera_info pair: {e}"))?;
    Ok(rig)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(tx: f64) -> CameraInfo {
        CameraInfo {
            width: 4,
            height: 2,
            d: vec![0.0; 5],
            k: [100.0, 0.0, 2.0, 0.0, 100.0, 1.0, 0.0, 0.0, 1.0],
            r: IDENTITY,
            p: [
                100.0, 0.0, 2.0, tx, 0.0, 100.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            ..CameraInfo::default()
        }
    }

    #[test]
    fn baseline_from_the_right_projection() {
        let c = rectified_calibration(&info(0.0), &info(-12.0), Size::new(2, 4)).unwrap();
        assert_eq!(
            (c.focal, c.cx, c.cy, c.baseline, c.doffs),
            (100.0, 2.0, 1.0, 0.12, 0.0)
        );
        assert!(rectified_calibration(&info(0.0), &info(0.0), Size::new(2, 4)).is_err());
        let e = rectified_calibration(&info(0.0), &info(-12.0), Size::new(3, 4)).unwrap_err();
        assert!(e.contains("4x2 images"), "{e}");
        let mut raw = info(-12.0);
        raw.d[0] = 0.1;
        let e = rectified_calibration(&info(0.0), &raw, Size::new(2, 4)).unwrap_err();
        assert!(
            e.contains("right camera_info") && e.contains("rectifying first"),
            "{e}"
        );
    }

    #[test]
    fn a_raw_rig_takes_k_d_r_p_and_refuses_a_bad_distortion() {
        let mut left = info(0.0);
        left.distortion_model = "plumb_bob".to_owned();
        left.d = vec![0.05, 0.0, 0.0, 0.0, 0.0];
        let rig = raw_rig(&left, &info(-12.0), Size::new(2, 4)).unwrap();
        assert_eq!(
            rig.left.distortion,
            Distortion::RadialTangential([0.05, 0.0, 0.0, 0.0, 0.0])
        );
        assert_eq!(rig.image_size, Some(Size::new(2, 4)));
        let given = rig.rectification.unwrap();
        assert_eq!((given.p2[(0, 3)], given.r1[(1, 1)]), (-12.0, 1.0));
        let e = raw_rig(&left, &info(-12.0), Size::new(4, 8)).unwrap_err();
        assert!(
            e.contains("left camera_info is for 4x2 images, the images are 8x4"),
            "{e}"
        );
        left.d = vec![0.05, 0.0, 0.0];
        let e = raw_rig(&left, &info(-12.0), Size::new(2, 4)).unwrap_err();
        assert!(e.starts_with("the left camera_info's distortion"), "{e}");
    }
}
