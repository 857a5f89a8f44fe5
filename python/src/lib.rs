//! `mcstereo._mcstereo`: the compiled part of the `mcstereo` Python package.
//!
//! Everything here converts between Python and the public Rust API and
//! nothing else: the pipeline is `mcstereo::predict`, the files are
//! `mcstereo::io`'s, the metrics `mcstereo::eval`'s, so that Python and the
//! `mcstereo` command give the same bits.

#![deny(unsafe_code)]

mod args;
mod rig;

use std::path::PathBuf;

use mcstereo::geometry::{self, Calibration as RustCalibration, CalibrationFile};
use mcstereo::io::{ChannelOrder, FloatMap, Size, StereoImage};
use mcstereo::predict::{predict, Prediction, Request};
use mcstereo::{ErrorKind, Precision};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray2, PyArrayDescrMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyDict, PyString};

/// The iterations of the released models, the default of `iters`.
const DEFAULT_ITERS: usize = 32;

pyo3::create_exception!(
    mcstereo,
    Error,
    PyRuntimeError,
    "A checkpoint, image or file mcstereo cannot use; the message names it."
);

/// The Python exception for a library error, by its kind: an I/O failure is
/// `OSError` with `errno` and `filename` (`FileNotFoundError` for a file that
/// is not there), a bad argument or value and a pair too large for the memory
/// `ValueError`, a run stopped by the callback whatever the callback raised,
/// the rest (weights, config, file contents, bugs) `mcstereo.Error`.
fn to_py_err(e: mcstereo::Error) -> PyErr {
    let e = match e.into_cancel_reason() {
        Ok(reason) => return raised_by_callback(reason),
        Err(e) => e,
    };
    match e.kind() {
        ErrorKind::Io => os_error(&e),
        ErrorKind::Parameter | ErrorKind::Limits => PyValueError::new_err(e.to_string()),
        _ => Error::new_err(e.to_string()),
    }
}

/// The exception a callback (or a signal handler) raised, which stopped the run.
fn raised_by_callback(reason: Box<dyn std::error::Error + Send + Sync>) -> PyErr {
    match reason.downcast::<PyErr>() {
        Ok(raised) => *raised,
        Err(other) => Error::new_err(other.to_string()),
    }
}

/// `OSError(errno, strerror, filename)`, which Python makes the subclass of
/// the errno (`FileNotFoundError`, `PermissionError`, ...). The library
/// rewords some errors (naming the output, not its temporary file), which
/// keeps their kind but not the operating system's number: those get the
/// number of their kind.
fn os_error(e: &mcstereo::Error) -> PyErr {
    let (Some(error), Some(path)) = (e.io_error(), e.path()) else {
        return PyOSError::new_err(e.to_string());
    };
    let errno = error
        .raw_os_error()
        .or_else(|| Python::attach(|py| errno_of(py, error.kind())));
    match errno {
        Some(errno) => {
            PyOSError::new_err((errno, error.to_string(), path.as_os_str().to_os_string()))
        }
        None => PyOSError::new_err(e.to_string()),
    }
}

/// This platform's errno of an I/O error kind, from Python's `errno` module.
fn errno_of(py: Python<'_>, kind: std::io::ErrorKind) -> Option<i32> {
    use std::io::ErrorKind as K;
    let name = match kind {
        K::NotFound => "ENOENT",
        K::PermissionDenied => "EACCES",
        K::AlreadyExists => "EEXIST",
        K::InvalidInput => "EINVAL",
        K::NotADirectory => "ENOTDIR",
        K::IsADirectory => "EISDIR",
        K::ReadOnlyFilesystem => "EROFS",
        K::StorageFull => "ENOSPC",
        _ => return None,
    };
    let module = py.import("errno").ok()?;
    module.getattr(name).ok()?.extract().ok()
}

trait OrPyErr<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> OrPyErr<T> for mcstereo::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py_err)
    }
}

/// The stereo network: load it once, then call `disparity` or `infer`.
#[pyclass(name = "MCStereo", module = "mcstereo", frozen)]
struct Model {
    inner: mcstereo::MCStereo,
    source: String,
}

#[pymethods]
impl Model {
    /// Loads a model from a released `.pth`, a `.safetensors`, a folder
    /// written by `mcstereo convert` (config.json + model.safetensors), or a
    /// HuggingFace hub id `owner/name` holding such a folder (downloaded
    /// into the HF cache, `HF_HOME`; `HF_HUB_OFFLINE=1` reads the cache only).
    /// source may also be the bytes of a `.pth` or a `.safetensors` (bytes,
    /// bytearray, or a binary file object such as io.BytesIO or an open
    /// file), told apart by their first bytes; a bare `.safetensors` gets the
    /// released model's config, as a `.safetensors` file does.
    /// A missing path that looks local (`./x`, `~/x`, `a/b/c`, `x.pth`,
    /// `run/convx` beside a `run/` folder) is a FileNotFoundError, never
    /// sent to the hub.
    ///
    /// threads: worker threads of this model (default: one per logical CPU).
    /// precision: "split:conv1" (default: fnet's conv1 in f64, the rest in
    /// f32; keeps every top-K pick of the parity cases), "f64", "f32" (faster;
    /// near-tied picks can flip), "mixed" (f32 features, f64 volume) or
    /// "split:LAYER,..." (the fnet layers named in f64).
    /// allow_nonfinite: load weights that hold NaN or infinite values, which
    /// are refused by default (the CLI's --allow-nonfinite).
    #[staticmethod]
    #[pyo3(signature = (source, threads=None, precision=None, *, allow_nonfinite=false))]
    fn from_pretrained(
        py: Python<'_>,
        source: &Bound<'_, PyAny>,
        threads: Option<&Bound<'_, PyAny>>,
        precision: Option<&str>,
        allow_nonfinite: bool,
    ) -> PyResult<Self> {
        let threads = threads.map(|t| args::count(t, "threads")).transpose()?;
        let precision = precision.map(str::parse::<Precision>).transpose().py()?;
        let source = FileSource::of(source, None)?;
        let text = source.name();
        let model = py
            .detach(|| {
                let mut builder = mcstereo::MCStereo::builder().allow_nonfinite(allow_nonfinite);
                if let Some(n) = threads {
                    builder = builder.threads(n);
                }
                if let Some(p) = precision {
                    builder = builder.precision(p);
                }
                match &source {
                    FileSource::Path(path) => builder.load(path),
                    FileSource::Bytes { bytes, name } => builder.load_bytes(bytes, name),
                }
            })
            .py()?;
        Ok(Model {
            inner: model,
            source: text,
        })
    }

    /// The disparity of the left image in pixels, float32 (H, W).
    ///
    /// left, right: arrays (H, W, 3) RGB, (H, W) gray or (H, W, 4) with alpha
    /// dropped; uint8, uint16 (divided by 257, as image files are) or float
    /// in 0..255 (a float image whose maximum is at most 1 is refused: scale
    /// it by 255). Anything `numpy.asarray` takes (PIL images too), strided or
    /// not; paths and None are a TypeError. channels="bgr" for `cv2.imread`
    /// arrays.
    /// callback: called as callback(i, n) after iteration i, for i = 1..=n.
    #[pyo3(signature = (left, right, iters=None, *, channels="rgb", callback=None),
           text_signature = "(self, left, right, iters=32, *, channels=\"rgb\", callback=None)")]
    fn disparity<'py>(
        &self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        iters: Option<&Bound<'py, PyAny>>,
        channels: &str,
        callback: Option<Py<PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let request = Request::new(iters.map_or(Ok(DEFAULT_ITERS), |n| args::count(n, "iters"))?);
        let prediction = self.run(py, (left, right), channels, &request, callback)?;
        map_to_array(py, prediction.disparity)
    }

    /// The disparity and, on request, its confidence and the left-right check,
    /// from one call: an `Inference` with `disparity` (float32, inf where the
    /// check failed), `confidence` (float32 in [0, 1] or None) and `valid`
    /// (bool or None). lr_check: the tolerance in pixels (the CLI's 1.0 is
    /// usual); it runs the model a second time on the mirrored pair.
    /// rig: a `Rig` to rectify the raw pair with first; every output is then
    /// in the rectified left camera's frame (`rig.calibration` turns it into
    /// depth), and the disparity is that of `infer` on `rig.rectify`'s pair.
    #[pyo3(signature = (left, right, iters=None, *, confidence=false, lr_check=None, channels="rgb", callback=None, rig=None),
           text_signature = "(self, left, right, iters=32, *, confidence=False, lr_check=None, channels=\"rgb\", callback=None, rig=None)")]
    #[allow(clippy::too_many_arguments)]
    fn infer<'py>(
        &self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        iters: Option<&Bound<'py, PyAny>>,
        confidence: bool,
        lr_check: Option<f32>,
        channels: &str,
        callback: Option<Py<PyAny>>,
        rig: Option<PyRef<'py, rig::Rig>>,
    ) -> PyResult<Inference> {
        let request = Request {
            iters: iters.map_or(Ok(DEFAULT_ITERS), |n| args::count(n, "iters"))?,
            confidence,
            lr_check,
        };
        let p = match rig {
            None => self.run(py, (left, right), channels, &request, callback)?,
            Some(rig) => {
                let rig: &rig::Rig = &rig;
                let order = channel_order(channels)?;
                let left = to_image(py, left, order, "left", |_, _| Ok(()))?;
                let right = to_image(py, right, order, "right", |_, _| Ok(()))?;
                let (l, r) = py.detach(|| rig.rectified(&left, &right))?;
                self.check_fits(&l)?;
                let p = self.run_images(py, (l, r), &request, callback)?;
                rig.turned_back(left.size, p)?
            }
        };
        let Size { height, width } = p.disparity.size;
        Ok(Inference {
            disparity: map_to_array(py, p.disparity)?.unbind(),
            confidence: p
                .confidence
                .map(|c| map_to_array(py, c).map(Bound::unbind))
                .transpose()?,
            valid: p
                .valid
                .map(|v| array(py, height, width, v).map(Bound::unbind))
                .transpose()?,
        })
    }

    /// Worker threads the model runs on.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// "f64", "f32", "mixed" or "split:LAYER,...": the precision of the
    /// feature encoder and the volume.
    #[getter]
    fn precision(&self) -> String {
        self.inner.config().feature_precision.name()
    }

    /// The SIMD tier of the CPU kernels (avx512, avx2, neon or portable).
    #[getter]
    fn isa(&self) -> &'static str {
        self.inner.isa().name()
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let cfg = self.inner.config();
        Ok(format!(
            "MCStereo(source={}, threads={}, precision={}, isa={}, max_disp={}, peaks={}, cascade={:?})",
            py_repr(py, &self.source)?,
            self.threads(),
            py_repr(py, &self.precision())?,
            py_repr(py, self.isa())?,
            cfg.max_disp,
            cfg.peaks,
            cfg.schedule
                .iter()
                .map(|s| (s.first_iteration, s.radius, s.peaks_kept))
                .collect::<Vec<_>>()
        ))
    }
}

impl Model {
    /// Converts the pair, then runs `request` with the GIL released. Between
    /// iterations the GIL is taken back briefly to run `callback` and Python's
    /// signal handlers, so Ctrl-C stops the run with `KeyboardInterrupt`.
    fn run(
        &self,
        py: Python<'_>,
        (left, right): (&Bound<'_, PyAny>, &Bound<'_, PyAny>),
        channels: &str,
        request: &Request,
        callback: Option<Py<PyAny>>,
    ) -> PyResult<Prediction> {
        let order = channel_order(channels)?;
        args::check_callable(callback.as_ref(), py)?;
        let fits = |h, w| self.inner.check_fits(h, w).py();
        let left = to_image(py, left, order, "left", fits)?;
        let right = to_image(py, right, order, "right", fits)?;
        self.run_images(py, (left, right), request, callback)
    }

    fn check_fits(&self, image: &StereoImage) -> PyResult<()> {
        self.inner
            .check_fits(image.size.height, image.size.width)
            .py()
    }

    /// Runs `request` on a converted pair with the GIL released (see `run`).
    fn run_images(
        &self,
        py: Python<'_>,
        (left, right): (StereoImage, StereoImage),
        request: &Request,
        callback: Option<Py<PyAny>>,
    ) -> PyResult<Prediction> {
        args::check_callable(callback.as_ref(), py)?;
        let result = py.detach(|| {
            let mut progress = |i: usize, n: usize| -> mcstereo::Result<()> {
                Python::attach(|py| {
                    let checked = py.check_signals().and_then(|()| match &callback {
                        Some(f) => f.call1(py, (i, n)).map(drop),
                        None => Ok(()),
                    });
                    checked.map_err(mcstereo::Error::cancelled)
                })
            };
            predict(&self.inner, &left, &right, request, &mut progress)
        });
        result.py()
    }
}

/// What `MCStereo.infer` returns.
#[pyclass(module = "mcstereo", frozen, get_all)]
struct Inference {
    /// float32 (H, W), pixels; inf where the left-right check failed.
    disparity: Py<PyArray2<f32>>,
    /// float32 (H, W) in [0, 1], or None.
    confidence: Option<Py<PyArray2<f32>>>,
    /// bool (H, W), true where the left-right check passed, or None.
    valid: Option<Py<PyArray2<bool>>>,
}

#[pymethods]
impl Inference {
    fn __repr__(&self, py: Python<'_>) -> String {
        let [height, width] = *self.disparity.bind(py).shape() else {
            unreachable!("a disparity map has two axes")
        };
        format!(
            "Inference(shape=({height}, {width}), confidence={}, valid={})",
            py_bool(self.confidence.is_some()),
            py_bool(self.valid.is_some())
        )
    }
}

/// A point cloud: positions (N, 3) and colours (N, 3).
type Points<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<u8>>);

/// Pinhole intrinsics of the rectified left camera and the baseline: what
/// turns a disparity into depth and points. One read from a file that gives
/// its image size refuses maps of another size, as `mcstereo infer --calib`
/// does, or rescales to them with `rescale=True` (`--calib-scale auto`).
#[pyclass(name = "Calibration", module = "mcstereo", frozen)]
struct Calibration {
    file: CalibrationFile,
    rescale: bool,
}

#[pymethods]
impl Calibration {
    /// focal, cx, cy in pixels; baseline in the unit depth comes out in;
    /// doffs = cx_right - cx_left (Middlebury), added to every disparity.
    #[new]
    #[pyo3(signature = (focal, baseline, cx, cy, doffs=0.0))]
    fn new(focal: f64, baseline: f64, cx: f64, cy: f64, doffs: f64) -> PyResult<Self> {
        let calib = RustCalibration {
            focal,
            cx,
            cy,
            baseline,
            millimetres_per_unit: 1.0,
            doffs,
        };
        calib.validate().py()?;
        let file = CalibrationFile {
            calibration: calib,
            image_size: None,
        };
        Ok(Calibration {
            file,
            rescale: false,
        })
    }

    /// Reads a Middlebury 2014 `calib.txt` or a KITTI `calib_cam_to_cam.txt`:
    /// a path, the file's bytes, or a binary file object (io.BytesIO, an
    /// open file).
    /// rescale: scale it to maps of another size than the file's (f, cx, cy
    /// and doffs by the ratio of the sizes) instead of refusing them.
    #[staticmethod]
    #[pyo3(signature = (path, *, rescale=false))]
    fn from_file(path: &Bound<'_, PyAny>, rescale: bool) -> PyResult<Self> {
        let file = match FileSource::of(path, Some(mcstereo::io::MAX_TEXT_BYTES))? {
            FileSource::Path(path) => CalibrationFile::read(&path),
            FileSource::Bytes { bytes, name } => CalibrationFile::decode(&bytes, name),
        };
        Ok(Calibration {
            file: file.py()?,
            rescale,
        })
    }

    /// Depth of every pixel, float32 (H, W), in the baseline's unit; inf where
    /// the disparity is invalid.
    fn depth<'py>(
        &self,
        py: Python<'py>,
        disparity: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let map = to_map(py, disparity)?;
        map_to_array(py, geometry::depth_map(&map, &self.for_size(map.size)?))
    }

    /// The coloured points of every valid pixel no farther than max_depth
    /// (finite and > 0):
    /// (xyz float32 (N, 3) in the left camera's frame, rgb uint8 (N, 3)),
    /// ready for open3d.utility.Vector3dVector.
    #[pyo3(signature = (disparity, image, max_depth=None, *, channels="rgb"))]
    fn point_cloud<'py>(
        &self,
        py: Python<'py>,
        disparity: &Bound<'py, PyAny>,
        image: &Bound<'py, PyAny>,
        max_depth: Option<f64>,
        channels: &str,
    ) -> PyResult<Points<'py>> {
        let map = to_map(py, disparity)?;
        let image = to_image(py, image, channel_order(channels)?, "image", |_, _| Ok(()))?;
        let calib = self.for_size(map.size)?;
        let points = geometry::point_cloud(&map, &image, &calib, max_depth).py()?;
        let xyz = points.iter().flat_map(|p| p.position).collect();
        let rgb = points.iter().flat_map(|p| p.color).collect();
        Ok((
            array(py, points.len(), 3, xyz)?,
            array(py, points.len(), 3, rgb)?,
        ))
    }

    #[getter]
    fn focal(&self) -> f64 {
        self.file.calibration.focal
    }
    #[getter]
    fn baseline(&self) -> f64 {
        self.file.calibration.baseline
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.file.calibration.cx
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.file.calibration.cy
    }
    #[getter]
    fn doffs(&self) -> f64 {
        self.file.calibration.doffs
    }

    fn __repr__(&self) -> String {
        let c = &self.file.calibration;
        format!(
            "Calibration(focal={:?}, baseline={:?}, cx={:?}, cy={:?}, doffs={:?})",
            c.focal, c.baseline, c.cx, c.cy, c.doffs
        )
    }
}

impl Calibration {
    /// The calibration for maps of `size`, by the CLI's rule.
    fn for_size(&self, size: Size) -> PyResult<RustCalibration> {
        self.file.for_image(size, self.rescale).map_err(|e| {
            let hint = match self.rescale {
                true => "",
                false => " (Calibration.from_file(path, rescale=True) rescales it)",
            };
            to_py_err(mcstereo::Error::input(format!("{e}{hint}")))
        })
    }
}

/// Reads a disparity map as float32 (H, W): `.npy`, `.pfm` (inf = unknown) or
/// a KITTI 16-bit `.png` (0 = unknown, read as NaN). path: a path (the
/// format told by its extension), or the file's bytes or a binary file
/// object (io.BytesIO, an open file; the format told by its first bytes).
#[pyfunction]
fn read_disparity<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let map = match FileSource::of(path, Some(mcstereo::io::MAX_DATA_FILE_BYTES))? {
        FileSource::Path(path) => mcstereo::io::read_disparity(&path),
        FileSource::Bytes { bytes, name } => mcstereo::io::decode_disparity(&bytes, name),
    };
    map_to_array(py, map.py()?)
}

/// Writes a float32 (H, W) disparity as the extension says: `.npy`, `.pfm`
/// or a KITTI 16-bit `.png`, as `mcstereo infer` writes them.
#[pyfunction]
fn write_disparity(py: Python<'_>, path: PathBuf, disparity: &Bound<'_, PyAny>) -> PyResult<()> {
    let map = to_map(py, disparity)?;
    mcstereo::io::write_map(&path, &map).py()
}

/// EPE (px), bad-1..4 and D1-all (percent of scored pixels) of `disparity`
/// against `gt`, as `mcstereo eval` defines them: pixels with a finite
/// ground truth (and `valid`, if given) are scored, and those among them
/// whose prediction is NaN or infinite are counted in
/// `non_finite_predictions` (eval's JSON count) instead.
#[pyfunction]
#[pyo3(signature = (disparity, gt, valid=None))]
fn metrics<'py>(
    py: Python<'py>,
    disparity: &Bound<'py, PyAny>,
    gt: &Bound<'py, PyAny>,
    valid: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (pred, gt) = (to_map(py, disparity)?, to_map(py, gt)?);
    let mask: Option<Vec<bool>> = valid
        .map(|v| {
            let v = asarray(py, v)?;
            if v.shape() != [pred.size.height, pred.size.width] {
                return Err(PyValueError::new_err(format!(
                    "valid has shape {} but the disparity {}: a mask is of the disparity's shape",
                    args::shape(v.shape()),
                    args::shape(&[pred.size.height, pred.size.width])
                )));
            }
            let v: PyReadonlyArrayDyn<'_, bool> = v.extract().map_err(|_| {
                PyValueError::new_err("valid must be a bool array of the disparity's shape")
            })?;
            Ok::<_, PyErr>(v.as_array().iter().copied().collect())
        })
        .transpose()?;
    let counts = mcstereo::eval::error_counts(&pred, &gt, mask.as_deref()).py()?;
    let m = counts.metrics();
    let out = PyDict::new(py);
    out.set_item("valid_pixels", m.valid_pixels)?;
    out.set_item("non_finite_predictions", counts.non_finite_predictions)?;
    for (key, value) in m.named() {
        out.set_item(key, value)?;
    }
    Ok(out)
}

// ---- conversions ----------------------------------------------------------

fn channel_order(channels: &str) -> PyResult<ChannelOrder> {
    match channels {
        "rgb" => Ok(ChannelOrder::Rgb),
        "bgr" => Ok(ChannelOrder::Bgr),
        other => Err(PyValueError::new_err(format!(
            "channels must be \"rgb\" or \"bgr\", got {other:?}"
        ))),
    }
}

fn asarray<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyUntypedArray>> {
    let array = py.import("numpy")?.call_method1("asarray", (obj,))?;
    Ok(array.cast_into::<PyUntypedArray>()?)
}

/// An image array of any layout, by the rules of `StereoImage::from_interleaved`,
/// once `fits` accepts its height and width: before any copy of its size.
fn to_image(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    order: ChannelOrder,
    which: &str,
    fits: impl Fn(usize, usize) -> PyResult<()>,
) -> PyResult<StereoImage> {
    args::check_array_like(obj, &format!("{which} image"), args::IMAGE_FORMS)?;
    let array = asarray(py, obj)?;
    let (height, width, channels) = match *array.shape() {
        [h, w] => (h, w, 1),
        [h, w, c] => (h, w, c),
        ref other => {
            return Err(PyValueError::new_err(format!(
                "{which} image has shape {}: expected (H, W), (H, W, 3) or (H, W, 4)",
                args::shape(other)
            )))
        }
    };
    fits(height, width)?;
    let dtype = array.dtype();
    let image = if dtype.is_equiv_to(&numpy::dtype::<u8>(py)) {
        interleaved::<u8>(&array, height, width, channels, order)
    } else if dtype.is_equiv_to(&numpy::dtype::<u16>(py)) {
        interleaved::<u16>(&array, height, width, channels, order)
    } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        interleaved::<f32>(&array, height, width, channels, order)
    } else if dtype.is_equiv_to(&numpy::dtype::<f64>(py)) {
        let as_f32 = array.call_method1("astype", ("float32",))?;
        interleaved::<f32>(&asarray(py, &as_f32)?, height, width, channels, order)
    } else {
        Err(PyValueError::new_err(format!(
            "{which} image has dtype {dtype}: expected uint8, uint16 or float in 0..255"
        )))
    };
    image.map_err(|e| match e.is_instance_of::<PyValueError>(py) {
        true => PyValueError::new_err(format!("{which} image: {}", e.value(py))),
        false => e,
    })
}

fn interleaved<T: mcstereo::io::Sample + numpy::Element>(
    array: &Bound<'_, PyUntypedArray>,
    height: usize,
    width: usize,
    channels: usize,
    order: ChannelOrder,
) -> PyResult<StereoImage> {
    let typed: PyReadonlyArrayDyn<'_, T> = array.extract()?;
    let view = typed.as_array();
    // Logical (row-major) order, whatever the strides; allocated fallibly, as
    // a limit tighter than the memory check saw can still meet it here.
    let mut samples: Vec<T> = Vec::new();
    samples.try_reserve_exact(view.len()).map_err(|_| {
        PyValueError::new_err(format!(
            "cannot allocate a copy of the {height}x{width}x{channels} image"
        ))
    })?;
    samples.extend(view.iter().copied());
    StereoImage::from_interleaved(Size::new(height, width), channels, order, &samples).py()
}

/// A 2-D float array as a disparity map (any float dtype, any layout).
fn to_map(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<FloatMap> {
    args::check_array_like(obj, "a disparity map", "a float array (H, W)")?;
    let array = asarray(py, obj)?;
    let [height, width] = *array.shape() else {
        return Err(PyValueError::new_err(format!(
            "a disparity map is (H, W), got shape {}",
            args::shape(array.shape())
        )));
    };
    let as_f32 = array.call_method1("astype", ("float32",))?;
    let typed: PyReadonlyArrayDyn<'_, f32> = as_f32.extract()?;
    let data = typed.as_array().iter().copied().collect();
    FloatMap::disparity(Size::new(height, width), data).py()
}

fn map_to_array(py: Python<'_>, map: FloatMap) -> PyResult<Bound<'_, PyArray2<f32>>> {
    array(py, map.size.height, map.size.width, map.data)
}

fn array<T: numpy::Element>(
    py: Python<'_>,
    rows: usize,
    cols: usize,
    data: Vec<T>,
) -> PyResult<Bound<'_, PyArray2<T>>> {
    Array2::from_shape_vec((rows, cols), data)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| Error::new_err(format!("internal shape error: {e}")))
}

/// A file as Python names it: a path (str or os.PathLike), or its contents
/// (bytes, bytearray, or a binary file object: anything with `.read()`).
enum FileSource {
    Path(PathBuf),
    /// `name` is the file object's `.name` where it has one, else `<bytes>`:
    /// what the reader's errors name.
    Bytes {
        bytes: Vec<u8>,
        name: String,
    },
}

impl FileSource {
    /// `obj` as a file; a file object is read up to one byte past `cap`, so
    /// that the reader refuses an oversized one as it refuses such a file.
    fn of(obj: &Bound<'_, PyAny>, cap: Option<u64>) -> PyResult<FileSource> {
        let bytes = |bytes: Vec<u8>, name: Option<String>| FileSource::Bytes {
            bytes,
            name: name.unwrap_or_else(|| "<bytes>".to_owned()),
        };
        if let Ok(b) = obj.cast::<PyBytes>() {
            return Ok(bytes(b.as_bytes().to_vec(), None));
        }
        if let Ok(b) = obj.cast::<PyByteArray>() {
            return Ok(bytes(b.to_vec(), None));
        }
        if obj.hasattr("read")? {
            let data = match cap {
                Some(cap) => obj.call_method1("read", (cap.saturating_add(1),))?,
                None => obj.call_method0("read")?,
            };
            let Ok(data) = data.cast::<PyBytes>() else {
                return Err(PyTypeError::new_err(format!(
                    "a file object's read() gave {}, not bytes: open the file in binary mode ('rb')",
                    data.get_type().name()?
                )));
            };
            let name = obj.getattr("name").ok().and_then(|n| n.extract().ok());
            return Ok(bytes(data.as_bytes().to_vec(), name));
        }
        obj.extract::<PathBuf>().map(FileSource::Path).map_err(|_| {
            PyTypeError::new_err(
                "expected a path (str or os.PathLike), bytes, or a binary file object",
            )
        })
    }

    /// What the source is called in `repr` and messages.
    fn name(&self) -> String {
        match self {
            FileSource::Path(path) => path.to_string_lossy().into_owned(),
            FileSource::Bytes { name, .. } => name.clone(),
        }
    }
}

/// Python's repr of a string: quoted as Python quotes it.
fn py_repr(py: Python<'_>, text: &str) -> PyResult<String> {
    Ok(PyString::new(py, text).repr()?.to_string())
}

fn py_bool(value: bool) -> &'static str {
    match value {
        true => "True",
        false => "False",
    }
}

#[pymodule]
fn _mcstereo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("Error", m.py().get_type::<Error>())?;
    m.add_class::<Model>()?;
    m.add_class::<Inference>()?;
    m.add_class::<Calibration>()?;
    m.add_class::<rig::Rig>()?;
    m.add_function(wrap_pyfunction!(read_disparity, m)?)?;
    m.add_function(wrap_pyfunction!(write_disparity, m)?)?;
    m.add_function(wrap_pyfunction!(metrics, m)?)?;
    Ok(())
}
