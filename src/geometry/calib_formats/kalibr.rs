//! Kalibr's `camchain.yaml`: `cam0` and `cam1` with their pinhole
//! intrinsics, lens and resolution, and `cam1.T_cn_cnm1` (metres).

use std::path::Path;

use nalgebra::{Matrix3, Matrix4};

use super::tree::{Field, Node};
use super::validate::{CameraNames, Names};
use crate::error::Result;
use crate::geometry::rig::{Camera, Distortion, Extrinsics, Rig};
use crate::io::Size;

pub(super) fn read(node: &Node, path: &Path) -> Result<Rig> {
    let root = Field::root(node, path);
    let cam0 = root.require("cam0", "the left camera")?;
    let cam1 = root.require("cam1", "the right camera")?;
    let (left, left_size) = camera(&cam0)?;
    let (right, right_size) = camera(&cam1)?;
    if left_size != right_size {
        return Err(cam1
            .require("resolution", "")?
            .error(format_args!("{right_size}, but cam0's is {left_size}")));
    }
    let pose = cam1.require("T_cn_cnm1", "the pose of cam1 from cam0")?;
    let t = Matrix4::from_row_slice(&pose.sized(4, 4)?);
    if t.row(3).iter().ne([0.0, 0.0, 0.0, 1.0].iter()) {
        return Err(pose.error("the last row of a rigid transform is [0, 0, 0, 1]"));
    }
    let rig = Rig {
        left,
        right,
        extrinsics: Some(Extrinsics {
            rotation: t.fixed_view::<3, 3>(0, 0).into_owned(),
            translation: t.fixed_view::<3, 1>(0, 3).into_owned(),
        }),
        rectification: None,
        image_size: Some(left_size),
        millimetres_per_unit: Some(1000.0),
    };
    let camera_names = |cam: &str| CameraNames {
        matrix: format!("{cam}.intrinsics"),
        distortion: format!("{cam}.distortion_coeffs"),
    };
    let names = Names {
        cameras: [camera_names("cam0"), camera_names("cam1")],
        rotation: "cam1.T_cn_cnm1".into(),
        translation: "cam1.T_cn_cnm1".into(),
        ..Names::opencv()
    };
    super::checked(rig, &names, path)
}

fn camera(cam: &Field) -> Result<(Camera, Size)> {
    if let Some(model) = cam.get("camera_model") {
        if model.text()? != "pinhole" {
            return Err(model.error(format_args!(
                "the camera model '{}' is not read: only 'pinhole'",
                model.text()?
            )));
        }
    }
    let intrinsics = cam.require("intrinsics", "[fu, fv, pu, pv]")?;
    let [fu, fv, pu, pv] = intrinsics.vector()?[..] else {
        return Err(intrinsics.error("expected 4 numbers [fu, fv, pu, pv]"));
    };
    let coeffs = cam.require("distortion_coeffs", "the lens's coefficients")?;
    let model = cam.require("distortion_model", "radtan or equidistant")?;
    let distortion =
        Distortion::from_model(model.text()?, &coeffs.vector()?).map_err(|m| coeffs.error(m))?;
    let size = super::size_pair(&cam.require("resolution", "[width, height]")?)?;
    let matrix = Matrix3::new(fu, 0.0, pu, 0.0, fv, pv, 0.0, 0.0, 1.0);
    Ok((Camera { matrix, distortion }, size))
}
