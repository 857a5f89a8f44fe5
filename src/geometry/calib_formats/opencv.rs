//! OpenCV FileStorage, YAML or XML, with the keys of OpenCV's `stereo_calib`
//! sample (`M1 D1 M2 D2 R T`, optionally `R1 R2 P1 P2`) or their common
//! variants.

use std::path::Path;

use super::tree::{Field, Node};
use super::validate::{CameraNames, Names};
use crate::error::{Error, Result};
use crate::geometry::rig::{Camera, Distortion, Extrinsics, Rectification, Rig};
use crate::io::Size;

/// The names of each camera's matrix and coefficients, first the sample's.
const MATRIX_KEYS: [[&str; 3]; 2] = [["M1", "K1", "cameraMatrix1"], ["M2", "K2", "cameraMatrix2"]];
const DISTORTION_KEYS: [[&str; 2]; 2] = [["D1", "distCoeffs1"], ["D2", "distCoeffs2"]];
const RECTIFICATION_KEYS: [&str; 4] = ["R1", "R2", "P1", "P2"];

pub(super) fn read(text: &str, path: &Path) -> Result<Rig> {
    let root = match text.trim_start().starts_with('<') {
        true => xml_root(text, path)?,
        false => Node::from_yaml(text, path)?,
    };
    let root = Field::root(&root, path);
    // Not a key of OpenCV's, but the only way an OpenCV file can say that
    // its four coefficients are a fisheye lens's rather than k1 k2 p1 p2.
    let model = root.get("distortion_model").map(|f| f.text()).transpose()?;
    let mut names = Names::opencv();
    let mut camera = |i: usize| -> Result<Camera> {
        let matrix = root.first_of(&MATRIX_KEYS[i], "a camera matrix")?;
        let coeffs = root.first_of(&DISTORTION_KEYS[i], "distortion coefficients")?;
        names.cameras[i] = CameraNames {
            matrix: matrix.name().to_owned(),
            distortion: coeffs.name().to_owned(),
        };
        let values = coeffs.vector()?;
        let distortion = match model {
            Some(name) => Distortion::from_model(name, &values),
            None => Distortion::from_opencv(&values),
        };
        Ok(Camera {
            matrix: matrix.matrix3()?,
            distortion: distortion.map_err(|m| coeffs.error(m))?,
        })
    };
    let (left, right) = (camera(0)?, camera(1)?);
    let rig = Rig {
        left,
        right,
        extrinsics: Some(Extrinsics {
            rotation: root
                .require("R", "the right camera's rotation")?
                .matrix3()?,
            translation: root
                .require("T", "the right camera's translation")?
                .vector3()?,
        }),
        rectification: rectification(&root)?,
        image_size: image_size(&root)?,
        millimetres_per_unit: None,
    };
    super::checked(rig, &names, path)
}

fn xml_root(text: &str, path: &Path) -> Result<Node> {
    let (name, root) = Node::from_xml(text, path)?;
    if name != "opencv_storage" {
        return Err(Error::format(
            path,
            format!(
                "an XML file whose root is <{name}>, not OpenCV FileStorage's <opencv_storage>"
            ),
        ));
    }
    Ok(root)
}

/// `R1 R2 P1 P2`, all of them or none.
fn rectification(root: &Field) -> Result<Option<Rectification>> {
    if !RECTIFICATION_KEYS.iter().any(|k| root.has(k)) {
        return Ok(None);
    }
    let field = |k: &str| root.require(k, "R1 R2 P1 P2 are read together");
    Ok(Some(Rectification {
        r1: field("R1")?.matrix3()?,
        r2: field("R2")?.matrix3()?,
        p1: field("P1")?.matrix3x4()?,
        p2: field("P2")?.matrix3x4()?,
    }))
}

/// `image_width` and `image_height`, or `imageSize` (`[width, height]`).
fn image_size(root: &Field) -> Result<Option<Size>> {
    match (
        root.get("image_width"),
        root.get("image_height"),
        root.get("imageSize"),
    ) {
        (Some(w), Some(h), _) => Ok(Some(super::size_fields(&w, &h)?)),
        (_, _, Some(pair)) => Ok(Some(super::size_pair(&pair)?)),
        (None, None, None) => Ok(None),
        (Some(w), None, _) => Err(w.error("given without 'image_height'")),
        (None, Some(h), _) => Err(h.error("given without 'image_width'")),
    }
}
