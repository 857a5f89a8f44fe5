//! Coloured point clouds as binary little-endian PLY, the format Open3D,
//! MeshLab and CloudCompare open.

use std::path::Path;

use super::depth::depth;
use super::Calibration;
use crate::error::{Error, Result};
use crate::io::{write_all, write_atomic, FloatMap, StereoImage};

/// One point: position in the left camera's frame (x right, y down, z
/// forward, the baseline's unit) and its colour in the left image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub position: [f32; 3],
    pub color: [u8; 3],
}

/// The point of every pixel with a depth no farther than `max_depth`:
/// `Z` from [`depth`], `X = (u - cx) Z / f`, `Y = (v - cy) Z / f`. A pixel
/// with no depth, or with a coordinate that is not finite in f32, has no point.
/// A `max_depth` that [`check_max_depth`] refuses is an error.
pub fn point_cloud(
    disparity: &FloatMap,
    image: &StereoImage,
    calib: &Calibration,
    max_depth: Option<f64>,
) -> Result<Vec<Point>> {
    max_depth.map_or(Ok(()), check_max_depth)?;
    if image.size != disparity.size {
        return Err(Error::input(format!(
            "image is {} but the disparity is {}",
            image.size, disparity.size
        )));
    }
    let mut points = Vec::new();
    for v in 0..disparity.size.height {
        for (u, &d) in disparity.row(v).iter().enumerate() {
            let Some(z) = depth(d, calib).filter(|&z| max_depth.is_none_or(|m| z <= m)) else {
                continue;
            };
            let (x, y) = (
                (u as f64 - calib.cx) * z / calib.focal,
                (v as f64 - calib.cy) * z / calib.focal,
            );
            let position = [x as f32, y as f32, z as f32];
            if !position.iter().all(|c| c.is_finite()) {
                continue;
            }
            points.push(Point {
                position,
                color: [0, 1, 2].map(|c| image.at(c, v, u).round().clamp(0.0, 255.0) as u8),
            });
        }
    }
    Ok(points)
}

/// Refuses a farthest depth that would keep no point (0, negative or NaN)
/// or is no limit (infinite).
pub fn check_max_depth(max_depth: f64) -> Result<()> {
    if max_depth.is_finite() && max_depth > 0.0 {
        return Ok(());
    }
    Err(Error::input(format!(
        "the maximum depth must be finite and > 0, got {max_depth}"
    )))
}

/// Writes `points` as a binary little-endian PLY: one `vertex` element with
/// `float x, y, z` and `uchar red, green, blue`.
pub fn write_ply(path: impl AsRef<Path>, points: &[Point]) -> Result<()> {
    let path = path.as_ref();
    let ply = encode_ply(points);
    write_atomic(path, |w| write_all(w, &ply, path))
}

/// The bytes [`write_ply`] writes, for a caller without files (a browser).
pub fn encode_ply(points: &[Point]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by mcstereo\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 15);
    out.extend_from_slice(header.as_bytes());
    for p in points {
        p.position
            .iter()
            .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
        out.extend_from_slice(&p.color);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::Size;

    #[test]
    fn points_by_hand() {
        // f = 100, cx = 1, cy = 0.5, baseline 50, doffs 2: Z = 5000 / (d + 2).
        let calib = Calibration {
            focal: 100.0,
            cx: 1.0,
            cy: 0.5,
            baseline: 50.0,
            millimetres_per_unit: 1.0,
            doffs: 2.0,
        };
        // 2x2: (0,0) d = 3 -> Z 1000; (1,0) invalid; (0,1) d = 8 -> Z 500; (1,1) d = 48 -> Z 100.
        let disp =
            FloatMap::disparity(Size::new(2, 2), vec![3.0, f32::INFINITY, 8.0, 48.0]).unwrap();
        let image = StereoImage {
            size: Size::new(2, 2),
            data: (0..12).map(|i| i as f32 * 10.0).collect(),
        };
        let points = point_cloud(&disp, &image, &calib, None).unwrap();
        let positions: Vec<_> = points.iter().map(|p| p.position).collect();
        // X = (u - 1) Z / 100, Y = (v - 0.5) Z / 100.
        assert_eq!(
            positions,
            [[-10.0, -5.0, 1000.0], [-5.0, 2.5, 500.0], [0.0, 0.5, 100.0]]
        );
        // Planar RGB: pixel (0,1) is index 2 of each plane of 4.
        assert_eq!(points[1].color, [20, 60, 100]);
        let near = point_cloud(&disp, &image, &calib, Some(500.0)).unwrap();
        assert_eq!(near.len(), 2);
        let small = StereoImage {
            size: Size::new(2, 1),
            ..image
        };
        assert!(point_cloud(&disp, &small, &calib, None).is_err());
    }

    /// A limit that keeps no point, or limits nothing, is refused, not an empty cloud.
    #[test]
    fn a_max_depth_that_is_no_distance_is_refused() {
        let calib = crate::geometry::depth::tests::calib();
        let disp = FloatMap::disparity(Size::new(1, 1), vec![3.0]).unwrap();
        let image = StereoImage {
            size: Size::new(1, 1),
            data: vec![0.0; 3],
        };
        for m in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = point_cloud(&disp, &image, &calib, Some(m)).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("the maximum depth must be finite and > 0, got {m}")
            );
        }
    }

    /// X = (u - cx) Z / f = (u - cx) baseline / (d + doffs) whatever f is:
    /// with Z = 1e38, u = 0 gives X = 3e38 (in f32), u = 1 gives 4e38 (past it).
    #[test]
    fn points_with_a_coordinate_past_f32_are_dropped() {
        let calib = Calibration {
            focal: 1.0,
            cx: -3.0,
            cy: 0.0,
            baseline: 1e38,
            millimetres_per_unit: 1.0,
            doffs: 0.0,
        };
        let disp = FloatMap::disparity(Size::new(1, 2), vec![1.0, 1.0]).unwrap();
        let image = StereoImage {
            size: Size::new(1, 2),
            data: vec![0.0; 6],
        };
        let points = point_cloud(&disp, &image, &calib, None).unwrap();
        let positions: Vec<_> = points.iter().map(|p| p.position).collect();
        assert_eq!(positions, [[3e38, 0.0, 1e38]]);
    }
}
