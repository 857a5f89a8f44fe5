//! KITTI raw `calib_cam_to_cam.txt` as a raw rig of the colour cameras 02
//! (left) and 03 (right): `K_0i D_0i R_0i T_0i S_0i`, and the
//! rectification `R_rect_0i P_rect_0i`. The rectified reader of
//! [`crate::geometry::calib`] reads the same file's `P_rect_02 P_rect_03`.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4, Vector3};

use super::validate::{CameraNames, Names};
use crate::error::{Error, Result};
use crate::geometry::calib::{Fields, Format};
use crate::geometry::rig::{Camera, Distortion, Extrinsics, Rectification, Rig};

pub(super) fn read(text: &str, path: &Path) -> Result<Rig> {
    let fields = Fields::parse(text, Format::Kitti, path)?;
    let matrix3 =
        |key: &str| Ok::<_, Error>(Matrix3::from_row_slice(&fields.numbers(key, 9, "3x3")?));
    let vector3 =
        |key: &str| Ok::<_, Error>(Vector3::from_row_slice(&fields.numbers(key, 3, "3")?));
    let camera = |i: &str| -> Result<Camera> {
        let key = format!("D_{i}");
        let coeffs = fields.numbers(&key, 5, "k1 k2 p1 p2 k3")?;
        let distortion = Distortion::from_model("plumb_bob", &coeffs)
            .map_err(|m| Error::format(path, format!("key '{key}': {m}")))?;
        Ok(Camera {
            matrix: matrix3(&format!("K_{i}"))?,
            distortion,
        })
    };
    // R_0i and T_0i take camera 00's points into camera 0i's.
    let (r2, t2) = (matrix3("R_02")?, vector3("T_02")?);
    let (r3, t3) = (matrix3("R_03")?, vector3("T_03")?);
    let rotation = r3 * r2.transpose();
    let rig = Rig {
        left: camera("02")?,
        right: camera("03")?,
        extrinsics: Some(Extrinsics {
            rotation,
            translation: t3 - rotation * t2,
        }),
        rectification: rectification(&fields)?,
        image_size: fields.size("S_02", None)?,
        millimetres_per_unit: Some(1000.0),
    };
    let camera_names = |i: &str| CameraNames {
        matrix: format!("K_{i}"),
        distortion: format!("D_{i}"),
    };
    let names = Names {
        cameras: [camera_names("02"), camera_names("03")],
        rotation: "R_03".into(),
        translation: "T_03".into(),
        rectification: ["R_rect_02", "R_rect_03", "P_rect_02", "P_rect_03"].map(String::from),
    };
    super::checked(rig, &names, path)
}

/// KITTI's projections take rectified camera 00's points, so both have an
/// offset; the left one's is moved into the right's, giving OpenCV's
/// convention (`P1 = [K | 0]`, `P2[0][3] = -f * baseline`) for the same maps.
fn rectification(fields: &Fields) -> Result<Option<Rectification>> {
    let keys = ["R_rect_02", "R_rect_03", "P_rect_02", "P_rect_03"];
    if !keys.iter().any(|k| fields.get(k).is_ok()) {
        return Ok(None);
    }
    let rotation = |key| Ok::<_, Error>(Matrix3::from_row_slice(&fields.numbers(key, 9, "3x3")?));
    let projection =
        |key| Ok::<_, Error>(Matrix3x4::from_row_slice(&fields.numbers(key, 12, "3x4")?));
    let (mut p1, mut p2) = (projection("P_rect_02")?, projection("P_rect_03")?);
    let offset = p1.column(3).into_owned();
    p1.column_mut(3).fill(0.0);
    p2.set_column(3, &(p2.column(3) - offset));
    Ok(Some(Rectification {
        r1: rotation("R_rect_02")?,
        r2: rotation("R_rect_03")?,
        p1,
        p2,
    }))
}
