//! Images that are already in memory (a NumPy array, a camera frame), turned
//! into a [`StereoImage`] by the same rules as image files.

use super::image::{to_planar, StereoImage};
use super::Size;
use crate::error::{Error, Result};

/// A pixel sample type, and how it maps to the network's 0..255 range: 8-bit
/// as is, 16-bit divided by 257 (as image files are read), float as is.
pub trait Sample: Copy {
    /// The sample on the 0..255 scale.
    fn level(self) -> f32;
    /// Whether the sample is a usable level; only floats can fail.
    fn is_level(self) -> bool {
        true
    }
    /// Floats can hold an image scaled to 0..1, which must be told apart.
    const FLOAT: bool = false;
}

impl Sample for u8 {
    fn level(self) -> f32 {
        self as f32
    }
}

impl Sample for u16 {
    fn level(self) -> f32 {
        self as f32 / 257.0
    }
}

impl Sample for f32 {
    fn level(self) -> f32 {
        self
    }
    fn is_level(self) -> bool {
        (0.0..=255.0).contains(&self)
    }
    const FLOAT: bool = true;
}

/// Which order the colour channels of an interleaved image come in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ChannelOrder {
    #[default]
    Rgb,
    /// OpenCV's order (`cv2.imread`).
    Bgr,
}

impl StereoImage {
    /// An image from interleaved samples, rows top to bottom, `channels` per
    /// pixel: 1 (gray, replicated), 3 (colour) or 4 (colour + alpha, dropped).
    /// Float samples must lie in 0..=255, and a float image whose brightest
    /// sample is in (0, 1] is refused as one scaled to 0..1.
    pub fn from_interleaved<T: Sample>(
        size: Size,
        channels: usize,
        order: ChannelOrder,
        samples: &[T],
    ) -> Result<StereoImage> {
        if size.is_empty() {
            return Err(Error::input(format!("the image is empty: {size} pixels")));
        }
        if !matches!(channels, 1 | 3 | 4) {
            return Err(Error::input(format!(
                "an image has 1 (gray), 3 (colour) or 4 (colour + alpha) channels, got {channels}"
            )));
        }
        let n = size
            .pixels()
            .filter(|n| n.checked_mul(channels) == Some(samples.len()))
            .ok_or_else(|| {
                Error::input(format!(
                    "a {size} image of {channels} channels needs {} samples, got {}",
                    size.height
                        .saturating_mul(size.width)
                        .saturating_mul(channels),
                    samples.len()
                ))
            })?;
        if let Some(bad) = samples.iter().position(|s| !s.is_level()) {
            return Err(Error::input(format!(
                "sample {bad} is not a level in 0..=255 (NaN, infinite or out of range)"
            )));
        }
        if T::FLOAT {
            check_float_scale(samples)?;
        }
        let mut data = to_planar(samples, channels, n, Sample::level).map_err(Error::Memory)?;
        if order == ChannelOrder::Bgr && channels >= 3 {
            let (red, rest) = data.split_at_mut(n);
            red.swap_with_slice(&mut rest[n..]);
        }
        Ok(StereoImage { size, data })
    }
}

/// Refuses float samples that look scaled to 0..1: taken as 0..255 levels,
/// such an image would be nearly black, with no error. An all-black image
/// reads the same on both scales and is kept.
fn check_float_scale<T: Sample>(samples: &[T]) -> Result<()> {
    let brightest = samples.iter().map(|s| s.level()).fold(0.0, f32::max);
    if brightest > 0.0 && brightest <= 1.0 {
        return Err(Error::input(format!(
            "float samples are levels in 0..=255, but the brightest is {brightest}: \
             an image scaled to 0..1? multiply it by 255"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sample_rules_of_image_files() {
        // Two pixels of 16-bit RGBA: alpha dropped, levels divided by 257.
        let rgba: [u16; 8] = [257, 514, 65535, 9, 0, 257, 0, 9];
        let img =
            StereoImage::from_interleaved(Size::new(1, 2), 4, ChannelOrder::Rgb, &rgba).unwrap();
        assert_eq!(img.data, vec![1.0, 0.0, 2.0, 1.0, 255.0, 0.0]);
        // Gray is replicated to three planes.
        let gray = StereoImage::from_interleaved(Size::new(2, 1), 1, ChannelOrder::Rgb, &[3u8, 4])
            .unwrap();
        assert_eq!(gray.data, vec![3.0, 4.0, 3.0, 4.0, 3.0, 4.0]);
    }

    #[test]
    fn bgr_swaps_red_and_blue() {
        let bgr = [1u8, 2, 3, 4, 5, 6];
        let img =
            StereoImage::from_interleaved(Size::new(1, 2), 3, ChannelOrder::Bgr, &bgr).unwrap();
        let rgb = [3u8, 2, 1, 6, 5, 4];
        let want =
            StereoImage::from_interleaved(Size::new(1, 2), 3, ChannelOrder::Rgb, &rgb).unwrap();
        assert_eq!(img, want);
    }

    #[test]
    fn bad_shapes_and_levels_are_refused() {
        let order = ChannelOrder::Rgb;
        let say = |r: Result<StereoImage>| r.unwrap_err().to_string();
        assert!(say(StereoImage::from_interleaved(
            Size::new(0, 2),
            3,
            order,
            &[0u8; 0]
        ))
        .contains("empty"));
        assert!(say(StereoImage::from_interleaved(
            Size::new(1, 1),
            2,
            order,
            &[0u8; 2]
        ))
        .contains("2"));
        assert!(say(StereoImage::from_interleaved(
            Size::new(2, 2),
            3,
            order,
            &[0u8; 3]
        ))
        .contains("needs 12"));
        let nan = [0.0, f32::NAN, 0.0];
        assert!(say(StereoImage::from_interleaved(
            Size::new(1, 1),
            3,
            order,
            &nan
        ))
        .contains("sample 1"));
        let over = [0.0, 0.0, 256.0];
        assert!(say(StereoImage::from_interleaved(
            Size::new(1, 1),
            3,
            order,
            &over
        ))
        .contains("sample 2"));
    }

    #[test]
    fn float_images_scaled_to_0_1_are_refused() {
        let image = |samples: &[f32]| {
            StereoImage::from_interleaved(Size::new(1, 1), 3, ChannelOrder::Rgb, samples)
        };
        let e = image(&[0.25, 1.0, 0.5]).unwrap_err().to_string();
        assert!(
            e.contains("the brightest is 1") && e.contains("multiply it by 255"),
            "{e}"
        );
        assert_eq!(image(&[0.0, 1.5, 0.5]).unwrap().data, [0.0, 1.5, 0.5]);
        assert_eq!(image(&[0.0; 3]).unwrap().data, [0.0; 3]);
        // Integer samples are levels whatever their values.
        let dark = StereoImage::from_interleaved(Size::new(1, 1), 1, ChannelOrder::Rgb, &[1u8]);
        assert_eq!(dark.unwrap().data, [1.0; 3]);
    }
}
