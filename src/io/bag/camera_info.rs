//! The calibration a pair of `camera_info` messages gives.

use super::msg::CameraInfo;
use crate::geometry::Calibration;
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

/// The depth calibration of an already rectified pair from `P` of each side
/// (`P_right[3] = -fx * baseline`, metres in ROS). Raw images (distortion or
/// a rectification rotation) are refused: they need rectifying first.
pub fn rectified_calibration(
    left: &CameraInfo,
    right: &CameraInfo,
    size: Size,
) -> Result<Calibration, String> {
    for (side, info) in [("left", left), ("right", right)] {
        if (info.width, info.height) != (0, 0)
            && (info.width as usize, info.height as usize) != (size.width, size.height)
        {
            return Err(format!(
                "the {side} camera_info is for {}x{} images, the images are {size}",
                info.width, info.height
            ));
        }
        if !is_rectified(info) {
            return Err(format!(
                "the {side} camera_info has distortion d = {:?} or a rectification r that is not the identity: \
                 these are raw images, and rectifying the images of a bag needs the rectification of the camera issue (#37), \
                 not in this build; give rectified image topics or --calib for rectified images",
                info.d
            ));
        }
    }
    let (lp, rp) = (&left.p, &right.p);
    let focal = lp[0];
    let baseline = -rp[3] / rp[0];
    let values = [focal, lp[2], lp[6], baseline, rp[2]];
    if !(values.iter().all(|v| v.is_finite()) && focal > 0.0 && baseline > 0.0) {
        return Err(format!(
            "the camera_info projections give focal length {focal} and baseline {baseline}: \
             both must be finite and > 0 (P_right[3] = -fx * baseline)"
        ));
    }
    Ok(Calibration {
        focal,
        cx: lp[2],
        cy: lp[6],
        baseline,
        millimetres_per_unit: 1000.0,
        doffs: rp[2] - lp[2],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(tx: f64) -> CameraInfo {
        CameraInfo {
            width: 4,
            height: 2,
            d: vec![0.0; 5],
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
            e.contains("right camera_info") && e.contains("camera issue"),
            "{e}"
        );
    }
}
