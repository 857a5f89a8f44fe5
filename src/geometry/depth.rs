//! Depth from disparity: `Z = f * baseline / (d + doffs)` for a rectified pair.

use std::path::Path;

use super::Calibration;
use crate::error::Result;
use crate::io::{write_png16, DisparityMap};

/// The depth of one pixel in the baseline's unit; `None` where the disparity
/// is not finite or `d + doffs <= 0` (a point at or beyond infinity).
pub fn depth(d: f32, calib: &Calibration) -> Option<f64> {
    let denominator = d as f64 + calib.doffs;
    (d.is_finite() && denominator > 0.0).then(|| calib.focal * calib.baseline / denominator)
}

/// The depth map of a disparity map, `inf` where [`depth`] has none (the same
/// convention as an invalid disparity).
pub fn depth_map(disparity: &DisparityMap, calib: &Calibration) -> DisparityMap {
    let data = disparity
        .data
        .iter()
        .map(|&d| depth(d, calib).map_or(f32::INFINITY, |z| z as f32))
        .collect();
    DisparityMap { data, ..*disparity }
}

/// Writes a depth map as a 16-bit PNG in whole millimetres, 0 = invalid;
/// depths that round to more than 65535 mm cannot be stored and are 0 too.
pub fn write_depth_png(
    path: impl AsRef<Path>,
    depth: &DisparityMap,
    calib: &Calibration,
) -> Result<()> {
    write_png16(path, depth, |z| millimetres(z, calib))
}

fn millimetres(z: f32, calib: &Calibration) -> u16 {
    let mm = (z as f64 * calib.millimetres_per_unit).round();
    if mm.is_finite() && (1.0..=65535.0).contains(&mm) {
        mm as u16
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f = 100 px, baseline 50 mm, doffs 2 px: Z = 5000 / (d + 2) mm.
    pub(crate) fn calib() -> Calibration {
        Calibration {
            focal: 100.0,
            cx: 1.0,
            cy: 0.5,
            baseline: 50.0,
            millimetres_per_unit: 1.0,
            doffs: 2.0,
        }
    }

    #[test]
    fn depth_by_hand() {
        let c = calib();
        assert_eq!(depth(3.0, &c), Some(1000.0)); // 5000 / 5
        assert_eq!(depth(48.0, &c), Some(100.0)); // 5000 / 50
        assert_eq!(depth(-2.0, &c), None); // d + doffs = 0
        assert_eq!(depth(-3.0, &c), None);
        assert_eq!(depth(f32::INFINITY, &c), None);
        let disp = DisparityMap::new(3, 1, vec![3.0, f32::NAN, 8.0]).unwrap();
        assert_eq!(depth_map(&disp, &c).data, [1000.0, f32::INFINITY, 500.0]);
    }

    #[test]
    fn millimetre_png_values() {
        let mut c = calib();
        assert_eq!(millimetres(1000.4, &c), 1000);
        assert_eq!(millimetres(f32::INFINITY, &c), 0);
        assert_eq!(millimetres(70000.0, &c), 0); // too far for 16 bits
        c.millimetres_per_unit = 1000.0; // metres, as KITTI
        assert_eq!(millimetres(1.5, &c), 1500);
    }
}
