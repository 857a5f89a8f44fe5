//! mcstereo in the browser: what web/www/worker.js calls, through
//! wasm-bindgen. Everything reads bytes the page was given (files the user
//! picked, never uploaded) and hands back bytes or typed arrays; every error
//! is the library's one-line message, shown on the page as the CLI prints it.

use std::io::Cursor;

use mcstereo::candle::Device;
use mcstereo::checkpoint::pretrained::decode_config;
use mcstereo::geometry::{encode_ply, point_cloud, Calibration, CalibrationFile, Point};
use mcstereo::io::{colorize, decode_image, encode_kitti_png, encode_npy_map, Colormap};
use mcstereo::io::{FloatMap, StereoImage};
use mcstereo::predict::{predict, Request};
use mcstereo::MCStereo;
use wasm_bindgen::prelude::*;
/// `initThreadPool(n)` for the page: rayon's global pool on n Web Workers.
#[cfg(feature = "threads")]
pub use wasm_bindgen_rayon::init_thread_pool;

/// The library's message as the page shows it.
fn message(e: mcstereo::Error) -> JsError {
    JsError::new(&e.to_string())
}

/// A loaded checkpoint, on the widest tier this module runs (simd128).
#[wasm_bindgen]
pub struct Model {
    inner: MCStereo,
}

#[wasm_bindgen]
impl Model {
    /// Loads the bytes of a `.pth` or `.safetensors` named `name`, checked
    /// against `config` (a config.json's text, as a converted folder holds)
    /// when given, else against the released configuration.
    #[wasm_bindgen(constructor)]
    pub fn new(weights: &[u8], name: &str, config: Option<String>) -> Result<Model, JsError> {
        let mut builder = MCStereo::builder().device(&Device::Cpu);
        if let Some(text) = config {
            builder = builder.config(decode_config(&text, "config.json").map_err(message)?);
        }
        let inner = builder.load_bytes(weights, name).map_err(message)?;
        Ok(Model { inner })
    }

    /// The SIMD tier the kernels run on.
    pub fn isa(&self) -> String {
        self.inner.isa().to_string()
    }

    /// The disparity and confidence of the left image with `iters`
    /// iterations, as `mcstereo infer` computes them (the same checks of
    /// the pair, its size and the memory first); `progress` is called with
    /// (i, n) after iteration i of n.
    pub fn run(
        &self,
        left: &Input,
        right: &Input,
        iters: usize,
        progress: &js_sys::Function,
    ) -> Result<Disparity, JsError> {
        let mut report = |i: usize, n: usize| {
            // A throwing callback only loses a progress step, never the run.
            let _ = progress.call2(&JsValue::NULL, &(i as u32).into(), &(n as u32).into());
            Ok(())
        };
        let request = Request {
            confidence: true,
            ..Request::new(iters)
        };
        let out = predict(
            &self.inner,
            &left.image,
            &right.image,
            &request,
            &mut report,
        )
        .map_err(message)?;
        let Some(confidence) = out.confidence else {
            return Err(JsError::new("the run gave no confidence"));
        };
        Ok(Disparity {
            disparity: out.disparity,
            confidence,
            left: left.image.clone(),
        })
    }
}

/// One decoded image of the pair.
#[wasm_bindgen]
pub struct Input {
    image: StereoImage,
}

#[wasm_bindgen]
impl Input {
    /// Decodes a PNG, JPEG, BMP, TIFF or PNM file's bytes; `name` names it in errors.
    #[wasm_bindgen(constructor)]
    pub fn new(bytes: &[u8], name: &str) -> Result<Input, JsError> {
        let image = decode_image(Cursor::new(bytes), name).map_err(message)?;
        Ok(Input { image })
    }
}

/// A run's outputs: the disparity, its confidence and the left image's colours.
#[wasm_bindgen]
pub struct Disparity {
    disparity: FloatMap,
    confidence: FloatMap,
    left: StereoImage,
}

#[wasm_bindgen]
impl Disparity {
    pub fn width(&self) -> usize {
        self.disparity.size.width
    }

    pub fn height(&self) -> usize {
        self.disparity.size.height
    }

    /// The disparity in turbo (near is red), as RGBA for an `ImageData`.
    pub fn turbo(&self) -> Result<Vec<u8>, JsError> {
        rgba(&self.disparity, Colormap::Turbo, None)
    }

    /// The confidence, 0 black to 1 white, as RGBA.
    pub fn confidence(&self) -> Result<Vec<u8>, JsError> {
        rgba(&self.confidence, Colormap::Gray, Some(1.0))
    }

    /// The disparity as a (H, W) float32 `.npy`.
    pub fn npy(&self) -> Result<Vec<u8>, JsError> {
        encode_npy_map(&self.disparity).map_err(message)
    }

    /// The disparity as a KITTI 16-bit PNG (round(d * 256), 0 unknown).
    pub fn kitti_png(&self) -> Result<Vec<u8>, JsError> {
        encode_kitti_png(&self.disparity).map_err(message)
    }

    /// The point cloud, with the calibration file's bytes when given (a
    /// Middlebury or KITTI file, rescaled to this image), else a stand-in
    /// camera: focal length = image width, centred, baseline 1 (a shape up
    /// to scale).
    pub fn cloud(&self, calibration: Option<Vec<u8>>, name: &str) -> Result<Cloud, JsError> {
        let size = self.disparity.size;
        let calib = match calibration {
            Some(bytes) => CalibrationFile::decode(&bytes, name)
                .and_then(|file| file.for_image(size, true))
                .map_err(message)?,
            None => Calibration {
                focal: size.width as f64,
                cx: size.width as f64 / 2.0,
                cy: size.height as f64 / 2.0,
                baseline: 1.0,
                millimetres_per_unit: 1.0,
                doffs: 0.0,
            },
        };
        let points = point_cloud(&self.disparity, &self.left, &calib, None).map_err(message)?;
        Ok(Cloud { points })
    }
}

/// A coloured point cloud in the left camera's frame.
#[wasm_bindgen]
pub struct Cloud {
    points: Vec<Point>,
}

#[wasm_bindgen]
impl Cloud {
    /// x, y, z of every point.
    pub fn positions(&self) -> Vec<f32> {
        self.points.iter().flat_map(|p| p.position).collect()
    }

    /// r, g, b of every point.
    pub fn colors(&self) -> Vec<u8> {
        self.points.iter().flat_map(|p| p.color).collect()
    }

    /// The cloud as a binary PLY, as `mcstereo infer --ply` writes it.
    pub fn ply(&self) -> Vec<u8> {
        encode_ply(&self.points)
    }
}

fn rgba(map: &FloatMap, colormap: Colormap, max: Option<f32>) -> Result<Vec<u8>, JsError> {
    let rgb = colorize(map, colormap, max).map_err(message)?;
    Ok(rgb
        .chunks_exact(3)
        .flat_map(|c| [c[0], c[1], c[2], 255])
        .collect())
}
