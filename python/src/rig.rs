//! `mcstereo.Rig`: a raw stereo rig's calibration, and the rectification
//! that `mcstereo rectify` and `infer --rectify` compute from it.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use mcstereo::geometry::{CalibrationFile, Rectifier, Rig as RustRig};
use mcstereo::io::{FloatMap, MapKind, Size, StereoImage, MAX_TEXT_BYTES};
use mcstereo::predict::Prediction;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use super::{channel_order, to_image, to_py_err, Calibration, FileSource, OrPyErr};

/// A rectified pair of (H, W, 3) uint8 images.
type Pair<'py> = (Bound<'py, PyArray3<u8>>, Bound<'py, PyArray3<u8>>);

/// A raw (distorted, not rectified) stereo rig, read from its calibration
/// file; it rectifies pairs as OpenCV does, with maps built once per image
/// size.
#[pyclass(name = "Rig", module = "mcstereo", frozen)]
pub(super) struct Rig {
    rig: RustRig,
    source: String,
    alpha: f64,
    rescale: bool,
    by_size: Mutex<HashMap<Size, Arc<Rectifier>>>,
}

#[pymethods]
impl Rig {
    /// Reads OpenCV FileStorage YAML or XML, KITTI raw
    /// `calib_cam_to_cam.txt` or a Kalibr `camchain.yaml`; for a ROS
    /// camera_info pair, `path` is the left camera's file and `right` the
    /// right one's. Each is a path, the file's bytes, or a binary file object.
    /// alpha: OpenCV's free scaling in [0, 1] (default 0: only pixels that
    /// see the raw images), for files without R1 R2 P1 P2.
    /// rescale: scale the calibration to images of another size than the
    /// file's (the CLI's --calib-scale auto) instead of refusing them.
    #[staticmethod]
    #[pyo3(signature = (path, right=None, *, alpha=None, rescale=false))]
    fn from_file(
        path: &Bound<'_, PyAny>,
        right: Option<&Bound<'_, PyAny>>,
        alpha: Option<f64>,
        rescale: bool,
    ) -> PyResult<Self> {
        let left = FileSource::of(path, Some(MAX_TEXT_BYTES))?;
        let right = right
            .map(|r| FileSource::of(r, Some(MAX_TEXT_BYTES)))
            .transpose()?;
        let rig = read(&left, right.as_ref()).py()?;
        let source = left.name();
        if let Some(a) = alpha {
            if rig.rectification.is_some() {
                return Err(PyValueError::new_err(format!(
                    "alpha: {source} gives its own rectification (R1 R2 P1 P2), which is used as it is"
                )));
            }
            if !(0.0..=1.0).contains(&a) {
                return Err(PyValueError::new_err(format!(
                    "alpha must be in [0, 1], got {a}"
                )));
            }
        }
        Ok(Rig {
            rig,
            source,
            alpha: alpha.unwrap_or(0.0),
            rescale,
            by_size: Mutex::default(),
        })
    }

    /// The rectified pair, uint8 (H, W, 3) each, in the channel order given
    /// ("bgr" for cv2 arrays); for a vertical rig turned by 90 degrees, as
    /// the network needs it (as `mcstereo rectify` writes it).
    #[pyo3(signature = (left, right, *, channels="rgb"))]
    fn rectify<'py>(
        &self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        channels: &str,
    ) -> PyResult<Pair<'py>> {
        let order = channel_order(channels)?;
        let left = to_image(py, left, order, "left", |_, _| Ok(()))?;
        let right = to_image(py, right, order, "right", |_, _| Ok(()))?;
        let (l, r) = py.detach(|| self.rectified(&left, &right))?;
        Ok((to_array(py, &l, channels)?, to_array(py, &r, channels)?))
    }

    /// The rectified left camera and the baseline, as a `Calibration` for
    /// depth and point clouds of the disparities `MCStereo.infer(...,
    /// rig=rig)` gives; for the file's image size, or for the size last
    /// rectified where the file gives none.
    #[getter]
    fn calibration(&self) -> PyResult<Calibration> {
        let size = match self.rig.image_size {
            Some(size) => size,
            None => self.last_size().ok_or_else(|| {
                PyValueError::new_err(format!(
                    "{} gives no image size: rectify a pair first",
                    self.source
                ))
            })?,
        };
        let rectifier = self.rectifier(size)?;
        let file = CalibrationFile {
            calibration: rectifier.calibration(),
            image_size: Some(rectifier.rectified_size()),
        };
        Ok(Calibration {
            file,
            rescale: false,
        })
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let size = match self.rig.image_size {
            Some(s) => super::py_repr(py, &s.to_string())?,
            None => "None".to_owned(),
        };
        Ok(format!(
            "Rig(source={}, image_size={size}, given_rectification={})",
            super::py_repr(py, &self.source)?,
            super::py_bool(self.rig.rectification.is_some())
        ))
    }
}

impl Rig {
    /// The rectifier of `size` images, built on first use.
    fn rectifier(&self, size: Size) -> PyResult<Arc<Rectifier>> {
        let mut by_size = self.by_size.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = by_size.get(&size) {
            return Ok(r.clone());
        }
        let named =
            |e: mcstereo::Error| to_py_err(mcstereo::Error::input(format!("{}: {e}", self.source)));
        let rig = self.rig.for_image(size, self.rescale).map_err(named)?;
        let rectifier = Arc::new(Rectifier::new(&rig, size, self.alpha).map_err(named)?);
        by_size.insert(size, rectifier.clone());
        Ok(rectifier)
    }

    fn last_size(&self) -> Option<Size> {
        let by_size = self.by_size.lock().unwrap_or_else(|e| e.into_inner());
        by_size.keys().next().copied()
    }

    /// The rectified pair as the network sees it.
    pub(super) fn rectified(
        &self,
        left: &StereoImage,
        right: &StereoImage,
    ) -> PyResult<(StereoImage, StereoImage)> {
        self.rectifier(left.size)?.rectify(left, right).py()
    }

    /// The network's outputs on the rectified pair of raw `size` images, in
    /// the rectified left camera's frame (turned back for a vertical rig).
    pub(super) fn turned_back(&self, size: Size, p: Prediction) -> PyResult<Prediction> {
        let r = self.rectifier(size)?;
        let valid = match p.valid {
            Some(valid) => {
                let ones = valid.iter().map(|&v| f32::from(u8::from(v))).collect();
                let map = FloatMap::new(MapKind::Confidence, p.disparity.size, ones).py()?;
                Some(
                    r.turn_back(&map)
                        .py()?
                        .data
                        .iter()
                        .map(|&v| v > 0.0)
                        .collect(),
                )
            }
            None => None,
        };
        Ok(Prediction {
            disparity: r.turn_back(&p.disparity).py()?,
            confidence: p.confidence.map(|c| r.turn_back(&c)).transpose().py()?,
            valid,
        })
    }
}

fn read(left: &FileSource, right: Option<&FileSource>) -> mcstereo::Result<RustRig> {
    let bytes = |source: &FileSource| -> mcstereo::Result<(Vec<u8>, std::path::PathBuf)> {
        match source {
            FileSource::Path(path) => Ok((
                mcstereo::io::read_bytes(path, MAX_TEXT_BYTES)?,
                path.clone(),
            )),
            FileSource::Bytes { bytes, name } => Ok((bytes.clone(), name.into())),
        }
    };
    let (left_bytes, left_name) = bytes(left)?;
    let right = right.map(bytes).transpose()?;
    let right = right.as_ref().map(|(b, p)| (b.as_slice(), p.as_path()));
    RustRig::decode(&left_bytes, left_name, right)
}

/// A rectified image (whole grey levels, planar RGB) as (H, W, 3) uint8 in
/// `channels`' order.
fn to_array<'py>(
    py: Python<'py>,
    image: &StereoImage,
    channels: &str,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let Size { height, width } = image.size;
    let plane = height * width;
    let order: [usize; 3] = match channels {
        "bgr" => [2, 1, 0],
        _ => [0, 1, 2],
    };
    let mut data = Vec::with_capacity(plane * 3);
    for i in 0..plane {
        data.extend(order.map(|c| image.data[c * plane + i].clamp(0.0, 255.0) as u8));
    }
    Array3::from_shape_vec((height, width, 3), data)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| super::Error::new_err(format!("internal shape error: {e}")))
}
