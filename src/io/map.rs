//! The in-memory float map shared by all readers, writers and the metrics:
//! a disparity, a depth or a confidence, one f32 a pixel.

use candle_core::{DType, Device, Tensor};

use super::Size;
use crate::error::{Error, Result};

/// What a [`FloatMap`] holds. The values are f32 whatever the kind; the kind
/// decides how a `.png` stores them (see [`super::MapFormat::Png`]), since an
/// 8- or 16-bit PNG needs a scale and the right one depends on the quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MapKind {
    /// Disparity in pixels; `.png` is KITTI 16-bit, `round(d * 256)`.
    Disparity,
    /// Depth in the calibration's baseline unit; `.png` is 16-bit whole
    /// millimetres, so the map carries how many millimetres one unit is.
    Depth { millimetres_per_unit: f64 },
    /// Confidence in [0, 1]; `.png` is 8-bit gray, `round(255 c)`.
    Confidence,
}

impl MapKind {
    /// The kind's name in messages.
    pub fn name(self) -> &'static str {
        match self {
            MapKind::Disparity => "disparity",
            MapKind::Depth { .. } => "depth",
            MapKind::Confidence => "confidence",
        }
    }
}

/// A float map, rows top to bottom, `data[y * width + x]`.
///
/// Unknown pixels are non-finite: PFM ground truth keeps its `inf`, KITTI PNGs
/// read their 0 as NaN. Everything downstream treats non-finite as invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatMap {
    pub kind: MapKind,
    pub size: Size,
    pub data: Vec<f32>,
}

impl FloatMap {
    /// Checks that `data` holds `size.height * size.width` values and both are non-zero.
    pub fn new(kind: MapKind, size: Size, data: Vec<f32>) -> Result<Self> {
        let map = FloatMap { kind, size, data };
        map.validate()?;
        Ok(map)
    }

    /// A disparity map (the most common kind).
    pub fn disparity(size: Size, data: Vec<f32>) -> Result<Self> {
        Self::new(MapKind::Disparity, size, data)
    }

    /// A map of another kind over the same pixels, e.g. a mask of a disparity.
    pub fn with_data(&self, kind: MapKind, data: Vec<f32>) -> Result<Self> {
        Self::new(kind, self.size, data)
    }

    /// Checks the invariant `new` establishes; the fields are public, so
    /// writers call this before trusting them.
    pub fn validate(&self) -> Result<()> {
        let (size, kind) = (self.size, self.kind.name());
        if size.is_empty() {
            return Err(Error::input(format!(
                "{kind} map must not be empty, got {size}"
            )));
        }
        if size.pixels() != Some(self.data.len()) {
            return Err(Error::input(format!(
                "{kind} map {size} needs {} values, got {}",
                size.height.saturating_mul(size.width),
                self.data.len()
            )));
        }
        Ok(())
    }

    /// The value at row `y` (0 = top), column `x`. Panics out of range, like indexing.
    pub fn at(&self, y: usize, x: usize) -> f32 {
        let size = self.size;
        assert!(
            y < size.height && x < size.width,
            "pixel (row {y}, column {x}) outside {size}"
        );
        self.data[y * size.width + x]
    }

    /// One row, top to bottom.
    pub fn row(&self, y: usize) -> &[f32] {
        let width = self.size.width;
        &self.data[y * width..(y + 1) * width]
    }

    /// Takes a model output of shape (H, W), (1, H, W) or (1, 1, H, W), any float dtype.
    pub fn from_tensor(kind: MapKind, t: &Tensor) -> Result<Self> {
        let dims = t.dims();
        let (lead, hw) = dims.split_at(dims.len().saturating_sub(2));
        if hw.len() != 2 || lead.iter().any(|&d| d != 1) {
            return Err(Error::input(format!(
                "{} tensor must have shape (H, W), (1, H, W) or (1, 1, H, W), got {dims:?}",
                kind.name()
            )));
        }
        let data = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        FloatMap::new(kind, Size::new(hw[0], hw[1]), data)
    }

    /// The map as a (1, H, W) f32 tensor.
    pub fn to_tensor(&self, device: &Device) -> Result<Tensor> {
        let Size { height, width } = self.size;
        Ok(Tensor::from_slice(&self.data, (1, height, width), device)?)
    }

    /// Number of finite values (the pixels with a usable value).
    pub fn finite_count(&self) -> usize {
        self.data.iter().filter(|v| v.is_finite()).count()
    }

    /// Smallest and largest finite value, or `None` if there is none.
    pub fn finite_range(&self) -> Option<(f32, f32)> {
        self.data
            .iter()
            .filter(|v| v.is_finite())
            .fold(None, |acc, &v| match acc {
                None => Some((v, v)),
                Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
            })
    }

    /// Width and height as u32 for image encoders, refusing maps that do not fit.
    pub(crate) fn dims_u32(&self) -> Result<(u32, u32)> {
        let size = self.size;
        match (u32::try_from(size.width), u32::try_from(size.height)) {
            (Ok(w), Ok(h)) => Ok((w, h)),
            _ => Err(Error::input(format!(
                "{} map {size} is too large for an image",
                self.kind.name()
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disparity(height: usize, width: usize, data: Vec<f32>) -> Result<FloatMap> {
        FloatMap::disparity(Size::new(height, width), data)
    }

    #[test]
    fn new_checks_size() {
        assert!(disparity(2, 2, vec![0.0; 4]).is_ok());
        assert!(disparity(2, 2, vec![0.0; 3]).is_err());
        assert!(disparity(2, 0, vec![]).is_err());
        assert!(disparity(2, usize::MAX, vec![]).is_err());
        let err = FloatMap::new(MapKind::Confidence, Size::new(1, 2), vec![0.5]).unwrap_err();
        assert!(err.to_string().contains("confidence map 2x1"), "{err}");
    }

    #[test]
    fn at_is_row_then_column() {
        let map = disparity(2, 3, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        assert_eq!(map.at(1, 0), 4.0);
        assert_eq!(map.at(0, 2), 3.0);
        assert_eq!(map.row(1), &[4.0, 5.0, 6.0]);
    }

    #[test]
    fn tensor_round_trip_and_shapes() {
        let map = disparity(2, 3, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let t = map.to_tensor(&Device::Cpu).unwrap();
        assert_eq!(t.dims(), &[1, 2, 3]);
        let from = |t: &Tensor| FloatMap::from_tensor(MapKind::Disparity, t);
        assert_eq!(from(&t).unwrap(), map);
        assert_eq!(from(&t.unsqueeze(0).unwrap()).unwrap(), map);
        assert_eq!(from(&t.squeeze(0).unwrap()).unwrap().at(1, 2), 6.0);
        let bad = Tensor::zeros((2, 2, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(from(&bad).is_err());
        let bad = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        assert!(from(&bad).is_err());
    }

    #[test]
    fn finite_range_skips_inf_and_nan() {
        let map = disparity(1, 4, vec![f32::INFINITY, 3.0, f32::NAN, -1.0]).unwrap();
        assert_eq!(map.finite_range(), Some((-1.0, 3.0)));
        assert_eq!(map.finite_count(), 2);
    }
}
