//! Padding to the network's stride, as the original demo does, and cropping back.

use candle_core::{Result, Tensor};

/// The network needs sides divisible by this (1/4 features, then 1/8 and 1/16).
pub const DIVISOR: usize = 32;

/// Replicate padding of (H, W) up to multiples of 32, split `pad // 2` before and
/// the rest after, on each axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputPadder {
    pub height: usize,
    pub width: usize,
    top: usize,
    bottom: usize,
    left: usize,
    right: usize,
}

impl InputPadder {
    pub fn new(height: usize, width: usize) -> Self {
        let ph = (DIVISOR - height % DIVISOR) % DIVISOR;
        let pw = (DIVISOR - width % DIVISOR) % DIVISOR;
        Self {
            height,
            width,
            top: ph / 2,
            bottom: ph - ph / 2,
            left: pw / 2,
            right: pw - pw / 2,
        }
    }

    /// The padded size (H, W).
    pub fn padded(&self) -> (usize, usize) {
        (
            self.height + self.top + self.bottom,
            self.width + self.left + self.right,
        )
    }

    /// Pads an NCHW tensor by repeating its border pixels.
    pub fn pad(&self, x: &Tensor) -> Result<Tensor> {
        x.pad_with_same(2, self.top, self.bottom)?
            .pad_with_same(3, self.left, self.right)
    }

    /// Crops an (..., H', W') tensor back to the original size.
    pub fn unpad(&self, x: &Tensor) -> Result<Tensor> {
        let rank = x.rank();
        x.narrow(rank - 2, self.top, self.height)?
            .narrow(rank - 1, self.left, self.width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn split_matches_the_original_demo() {
        // 500 -> 512: 6 above, 6 below; 741 -> 768: 13 left, 14 right.
        let p = InputPadder::new(500, 741);
        assert_eq!(p.padded(), (512, 768));
        assert_eq!((p.top, p.bottom, p.left, p.right), (6, 6, 13, 14));
        assert_eq!(InputPadder::new(64, 96).padded(), (64, 96));
    }

    #[test]
    fn pad_replicates_and_unpad_inverts() -> Result<()> {
        let x = Tensor::arange(0f32, 6., &Device::Cpu)?.reshape((1, 1, 2, 3))?;
        let p = InputPadder::new(2, 3);
        let y = p.pad(&x)?;
        assert_eq!(y.dims(), &[1, 1, 32, 32]);
        let rows = y.squeeze(0)?.squeeze(0)?.to_vec2::<f32>()?;
        // Top-left corner repeats x[0, 0]; the last row repeats x's last row.
        assert_eq!(rows[0][0], 0.0);
        assert_eq!(rows[31][31], 5.0);
        assert_eq!(
            p.unpad(&y)?.flatten_all()?.to_vec1::<f32>()?,
            vec![0., 1., 2., 3., 4., 5.]
        );
        Ok(())
    }
}
