//! A ROS `camera_info` pair as `camera_calibration` writes it: one YAML
//! file per camera, with its rectification and projection.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4};

use super::tree::{Field, Node};
use super::validate::{
    check_camera, check_projection, check_projection_baseline, check_rotation, CameraNames,
};
use crate::error::{Error, Result};
use crate::geometry::rig::{Camera, Rectification, Rig};
use crate::io::Size;

/// One camera of a ROS `camera_info` pair, from a file or a bag message: K
/// and D, the rectifying rotation R and the projection P that
/// `stereo_image_proc` applies, and the size of its images.
pub(crate) struct RosCamera {
    pub camera: Camera,
    pub rotation: Matrix3<f64>,
    pub projection: Matrix3x4<f64>,
    pub size: Size,
}

pub(super) fn read(left: &str, left_path: &Path, right: &str, right_path: &Path) -> Result<Rig> {
    let (l, r) = (side(left, left_path)?, side(right, right_path)?);
    ros_rig(l, r).map_err(|m| Error::format(right_path, m))
}

/// The raw rig of a camera_info pair: both cameras' images of one size, the
/// projections from two places. The errors name camera_info's keys.
pub(crate) fn ros_rig(left: RosCamera, right: RosCamera) -> std::result::Result<Rig, String> {
    if left.size != right.size {
        return Err(format!(
            "key 'image_width': the right camera's images are {} but the left's are {}",
            right.size, left.size
        ));
    }
    let rectification = Rectification {
        r1: left.rotation,
        r2: right.rotation,
        p1: left.projection,
        p2: right.projection,
    };
    check_projection_baseline(&rectification, "projection_matrix")?;
    Ok(Rig {
        left: left.camera,
        right: right.camera,
        extrinsics: None,
        rectification: Some(rectification),
        image_size: Some(left.size),
        rectified_size: None,
        millimetres_per_unit: Some(1000.0),
    })
}

fn side(text: &str, path: &Path) -> Result<RosCamera> {
    let node = Node::from_yaml(text, path)?;
    let root = Field::root(&node, path);
    let field = |key: &str| root.require(key, "a ROS camera_info key");
    let coeffs = field("distortion_coefficients")?;
    let model = field("distortion_model")?;
    let distortion = super::distortion::lens(&model, &coeffs)?;
    let side = RosCamera {
        camera: Camera {
            matrix: field("camera_matrix")?.matrix3()?,
            distortion,
        },
        rotation: field("rectification_matrix")?.matrix3()?,
        projection: field("projection_matrix")?.matrix3x4()?,
        size: super::size_fields(&field("image_width")?, &field("image_height")?)?,
    };
    let names = CameraNames {
        matrix: "camera_matrix".into(),
        distortion: "distortion_coefficients".into(),
    };
    check_camera(&side.camera, &names, Some(side.size))
        .and_then(|()| check_rotation(&side.rotation, "rectification_matrix"))
        .and_then(|()| check_projection(&side.projection, "projection_matrix"))
        .map_err(|m| Error::format(path, m))?;
    Ok(side)
}
