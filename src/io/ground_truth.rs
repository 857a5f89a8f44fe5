//! Ground-truth files beside the disparities: the non-occlusion masks of
//! Middlebury and ETH3D. (Ground-truth disparities themselves are float
//! maps, read by [`super::read_disparity`].)

use std::path::Path;

use super::{load_image, Size};
use crate::error::{Error, Result};

/// Reads a Middlebury / ETH3D `mask0nocc.png` of the ground truth's `size`:
/// true where the value is 255 (non-occluded), false for occluded (128) and
/// unknown (0).
pub fn read_nocc_mask(path: impl AsRef<Path>, size: Size) -> Result<Vec<bool>> {
    let path = path.as_ref();
    let image = load_image(path)?;
    if image.size != size {
        return Err(Error::format(
            path,
            format!("mask is {} but the ground truth is {size}", image.size),
        ));
    }
    // Gray masks load replicated into all three planes; the first one is enough.
    Ok(image.data[..size.height * size.width]
        .iter()
        .map(|&v| v == 255.0)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    #[test]
    fn nocc_mask_reading() {
        let dir = TempDir::new("mask");
        let path = dir.join("mask0nocc.png");
        let img = ::image::ImageBuffer::from_fn(3, 1, |x, _| {
            ::image::Luma([[255u8, 128, 0][x as usize]])
        });
        img.save(&path).unwrap();
        assert_eq!(
            read_nocc_mask(&path, Size::new(1, 3)).unwrap(),
            vec![true, false, false]
        );
        let err = read_nocc_mask(&path, Size::new(1, 2)).unwrap_err();
        assert!(
            err.to_string()
                .contains("mask is 3x1 but the ground truth is 2x1"),
            "{err}"
        );
    }
}
