//! Depth from disparity: `Z = f * baseline / (d + doffs)` for a rectified pair.

use super::Calibration;
use crate::io::{FloatMap, MapKind};

/// The depth of one pixel in the baseline's unit; `None` where the disparity
/// is not finite, `d + doffs <= 0` (a point at or beyond infinity), or the
/// depth is too large for the f32 maps and points it goes into (a focal
/// length and baseline of 1e30 each, say).
pub fn depth(d: f32, calib: &Calibration) -> Option<f64> {
    let denominator = d as f64 + calib.doffs;
    if !(d.is_finite() && denominator > 0.0) {
        return None;
    }
    let z = calib.focal * calib.baseline / denominator;
    (z as f32).is_finite().then_some(z)
}

/// The depth map of a disparity map, `inf` where [`depth`] has none (the same
/// convention as an invalid disparity). Its kind records the calibration's
/// unit, which a `.png` of it needs (`crate::io::write_depth_png`).
pub fn depth_map(disparity: &FloatMap, calib: &Calibration) -> FloatMap {
    let data = disparity
        .data
        .iter()
        .map(|&d| depth(d, calib).map_or(f32::INFINITY, |z| z as f32))
        .collect();
    let kind = MapKind::Depth {
        millimetres_per_unit: calib.millimetres_per_unit,
    };
    FloatMap {
        kind,
        size: disparity.size,
        data,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::io::Size;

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
        let huge = Calibration {
            focal: 1e30,
            baseline: 1e30,
            ..c
        };
        assert_eq!(depth(3.0, &huge), None); // 1e60 / 5 overflows f32
        assert_eq!(depth(3.0, &Calibration { focal: 1e10, ..c }), Some(1e11));
        let disp = FloatMap::disparity(Size::new(1, 3), vec![3.0, f32::NAN, 8.0]).unwrap();
        let z = depth_map(&disp, &c);
        assert_eq!(z.data, [1000.0, f32::INFINITY, 500.0]);
        let unit = MapKind::Depth {
            millimetres_per_unit: 1.0,
        };
        assert_eq!((z.kind, z.size), (unit, disp.size));
    }
}
