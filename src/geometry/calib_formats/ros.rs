//! A ROS `camera_info` pair as `camera_calibration` writes it: one YAML
//! file per camera, with its rectification and projection.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4};

use super::tree::{Field, Node};
use super::validate::{
    check_camera, check_projection, check_projection_baseline, check_rotation, CameraNames,
};
use crate::error::{Error, Result};
use crate::geometry::rig::{Camera, Distortion, Rectification, Rig};
use crate::io::Size;

/// One file's camera, its rectifying rotation and projection, and size.
struct Side {
    camera: Camera,
    rotation: Matrix3<f64>,
    projection: Matrix3x4<f64>,
    size: Size,
}

pub(super) fn read(left: &str, left_path: &Path, right: &str, right_path: &Path) -> Result<Rig> {
    let (l, r) = (side(left, left_path)?, side(right, right_path)?);
    if l.size != r.size {
        return Err(Error::format(
            right_path,
            format!(
                "key 'image_width': the right camera's images are {} but the left's are {}",
                r.size, l.size
            ),
        ));
    }
    let rectification = Rectification {
        r1: l.rotation,
        r2: r.rotation,
        p1: l.projection,
        p2: r.projection,
    };
    check_projection_baseline(&rectification, "projection_matrix")
        .map_err(|m| Error::format(right_path, m))?;
    Ok(Rig {
        left: l.camera,
        right: r.camera,
        extrinsics: None,
        rectification: Some(rectification),
        image_size: Some(l.size),
        millimetres_per_unit: Some(1000.0),
    })
}

fn side(text: &str, path: &Path) -> Result<Side> {
    let node = Node::from_yaml(text, path)?;
    let root = Field::root(&node, path);
    let field = |key: &str| root.require(key, "a ROS camera_info key");
    let coeffs = field("distortion_coefficients")?;
    let model = field("distortion_model")?;
    let distortion =
        Distortion::from_model(model.text()?, &coeffs.vector()?).map_err(|m| coeffs.error(m))?;
    let side = Side {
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
