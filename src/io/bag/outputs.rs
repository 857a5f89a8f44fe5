//! The messages written for a pair, all in the rectified left camera's
//! frame with the left image's header, in metres (REP 103, REP 118).

use super::msg::{
    CameraInfo, DisparityImage, Header, Image, PointCloud2, PointField, RegionOfInterest, FLOAT32,
};
use super::pixels::float_image;
use crate::geometry::depth::depth;
use crate::geometry::Calibration;
use crate::io::{FloatMap, StereoImage};

/// Metres per unit of the calibration's baseline.
fn metres_per_unit(calib: &Calibration) -> f64 {
    calib.millimetres_per_unit / 1000.0
}

/// `stereo_msgs/DisparityImage`: 32FC1 pixels, `f` in pixels, `t` the
/// baseline in metres; the disparity range is the map's finite range, and
/// pixels without a disparity (the left-right check's) are +inf, beyond it,
/// which the message's definition calls invalid. `delta_d` is 0: the
/// disparities are continuous.
pub fn disparity_image(
    header: &Header,
    disparity: &FloatMap,
    calib: &Calibration,
) -> DisparityImage {
    let (min, max) = disparity.finite_range().unwrap_or((0.0, 0.0));
    let size = disparity.size;
    DisparityImage {
        header: header.clone(),
        image: float_image(disparity, header, f32::INFINITY),
        f: calib.focal as f32,
        t: (calib.baseline * metres_per_unit(calib)) as f32,
        valid_window: RegionOfInterest {
            height: size.height as u32,
            width: size.width as u32,
            ..RegionOfInterest::default()
        },
        min_disparity: min,
        max_disparity: max,
        delta_d: 0.0,
    }
}

/// The depth of each pixel in metres, NaN where there is none.
fn depth_metres(disparity: &FloatMap, calib: &Calibration) -> Vec<f32> {
    let scale = metres_per_unit(calib);
    disparity
        .data
        .iter()
        .map(|&d| depth(d, calib).map_or(f32::NAN, |z| (z * scale) as f32))
        .collect()
}

/// Depth as a 32FC1 `sensor_msgs/Image` in metres, NaN where invalid (REP 118).
pub fn depth_image(header: &Header, disparity: &FloatMap, calib: &Calibration) -> Image {
    let map = FloatMap {
        data: depth_metres(disparity, calib),
        ..disparity.clone()
    };
    float_image(&map, header, f32::NAN)
}

/// An organised `PointCloud2`, one point per pixel in row-major order: x, y,
/// z float32 in metres (x right, y down, z forward) and `rgb` as PCL packs
/// it (0x00RRGGBB in a float32's bits); NaN where there is no depth.
pub fn point_cloud(
    header: &Header,
    disparity: &FloatMap,
    left: &StereoImage,
    calib: &Calibration,
) -> PointCloud2 {
    let z = depth_metres(disparity, calib);
    let (width, height) = (disparity.size.width, disparity.size.height);
    let mut data = Vec::with_capacity(z.len() * 16);
    for v in 0..height {
        for u in 0..width {
            let z = z[v * width + u];
            let x = ((u as f64 - calib.cx) * z as f64 / calib.focal) as f32;
            let y = ((v as f64 - calib.cy) * z as f64 / calib.focal) as f32;
            let [r, g, b] = [0, 1, 2].map(|c| left.at(c, v, u).round().clamp(0.0, 255.0) as u32);
            let rgb = f32::from_bits((r << 16) | (g << 8) | b);
            for value in [x, y, z, rgb] {
                data.extend_from_slice(&value.to_le_bytes());
            }
        }
    }
    let field = |name, offset| PointField {
        name,
        offset,
        datatype: FLOAT32,
        count: 1,
    };
    PointCloud2 {
        header: header.clone(),
        height: height as u32,
        width: width as u32,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("rgb", 12),
        ],
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * width as u32,
        data,
        is_dense: false,
    }
}

/// The rectified left camera: K and P of the rectified pinhole, no
/// distortion, identity R.
pub fn camera_info(header: &Header, size: crate::io::Size, calib: &Calibration) -> CameraInfo {
    let (f, cx, cy) = (calib.focal, calib.cx, calib.cy);
    CameraInfo {
        header: header.clone(),
        height: size.height as u32,
        width: size.width as u32,
        distortion_model: "plumb_bob".to_owned(),
        d: vec![0.0; 5],
        k: [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        ..CameraInfo::default()
    }
}
