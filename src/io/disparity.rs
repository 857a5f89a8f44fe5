//! The in-memory disparity map shared by all readers, writers and the metrics.

use candle_core::{DType, Device, Tensor};

use crate::error::{Error, Result};

/// A disparity map in pixels, rows top to bottom, `data[y * width + x]`.
///
/// Unknown pixels are non-finite: PFM ground truth keeps its `inf`, KITTI PNGs
/// read their 0 as NaN. Everything downstream treats non-finite as invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct DisparityMap {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl DisparityMap {
    /// Checks that `data` holds `width * height` values and both are non-zero.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        let map = DisparityMap {
            width,
            height,
            data,
        };
        map.validate()?;
        Ok(map)
    }

    /// Checks the invariant `new` establishes; the fields are public, so
    /// writers call this before trusting them.
    pub fn validate(&self) -> Result<()> {
        let (width, height) = (self.width, self.height);
        if width == 0 || height == 0 {
            return Err(Error::input(format!(
                "disparity map must not be empty, got {width}x{height}"
            )));
        }
        if width.checked_mul(height) != Some(self.data.len()) {
            return Err(Error::input(format!(
                "disparity map {width}x{height} needs {} values, got {}",
                width.saturating_mul(height),
                self.data.len()
            )));
        }
        Ok(())
    }

    /// The value at column `x`, row `y` (0 = top). Panics out of range, like indexing.
    pub fn get(&self, x: usize, y: usize) -> f32 {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) outside {}x{}",
            self.width,
            self.height
        );
        self.data[y * self.width + x]
    }

    /// One row, top to bottom.
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Takes a model output of shape (H, W), (1, H, W) or (1, 1, H, W), any float dtype.
    pub fn from_tensor(t: &Tensor) -> Result<Self> {
        let dims = t.dims();
        let (lead, hw) = dims.split_at(dims.len().saturating_sub(2));
        if hw.len() != 2 || lead.iter().any(|&d| d != 1) {
            return Err(Error::input(format!(
                "disparity tensor must have shape (H, W), (1, H, W) or (1, 1, H, W), got {dims:?}"
            )));
        }
        let data = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        DisparityMap::new(hw[1], hw[0], data)
    }

    /// The map as a (1, H, W) f32 tensor.
    pub fn to_tensor(&self, device: &Device) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.data,
            (1, self.height, self.width),
            device,
        )?)
    }

    /// Number of finite values (the pixels with a usable disparity).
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
        match (u32::try_from(self.width), u32::try_from(self.height)) {
            (Ok(w), Ok(h)) => Ok((w, h)),
            _ => Err(Error::input(format!(
                "disparity map {}x{} is too large for an image",
                self.width, self.height
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_checks_size() {
        assert!(DisparityMap::new(2, 2, vec![0.0; 4]).is_ok());
        assert!(DisparityMap::new(2, 2, vec![0.0; 3]).is_err());
        assert!(DisparityMap::new(0, 2, vec![]).is_err());
        assert!(DisparityMap::new(usize::MAX, 2, vec![]).is_err());
    }

    #[test]
    fn tensor_round_trip_and_shapes() {
        let map = DisparityMap::new(3, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let t = map.to_tensor(&Device::Cpu).unwrap();
        assert_eq!(t.dims(), &[1, 2, 3]);
        assert_eq!(DisparityMap::from_tensor(&t).unwrap(), map);
        let t4 = t.unsqueeze(0).unwrap();
        assert_eq!(DisparityMap::from_tensor(&t4).unwrap(), map);
        let t2 = t.squeeze(0).unwrap();
        assert_eq!(DisparityMap::from_tensor(&t2).unwrap().get(2, 1), 6.0);
        let bad = Tensor::zeros((2, 2, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(DisparityMap::from_tensor(&bad).is_err());
        let bad = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        assert!(DisparityMap::from_tensor(&bad).is_err());
    }

    #[test]
    fn finite_range_skips_inf_and_nan() {
        let map = DisparityMap::new(4, 1, vec![f32::INFINITY, 3.0, f32::NAN, -1.0]).unwrap();
        assert_eq!(map.finite_range(), Some((-1.0, 3.0)));
        assert_eq!(map.finite_count(), 2);
    }
}
