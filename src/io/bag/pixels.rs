//! The pixels of `sensor_msgs/Image` and `CompressedImage` as the network's
//! planar RGB, and float maps as `32FC1` images.

use std::io::Cursor;
use std::path::Path;

use super::msg::{CompressedImage, Header, Image};
use crate::error::Result;
use crate::io::image::{to_planar, MAX_IMAGE_SIDE};
use crate::io::{decode_image, FloatMap, Size, StereoImage};

/// Bytes per pixel and channels of each raw encoding read.
fn layout(encoding: &str) -> Option<(usize, usize)> {
    Some(match encoding {
        "mono8" | "8UC1" => (1, 1),
        "mono16" | "16UC1" => (2, 1),
        "rgb8" | "bgr8" | "8UC3" => (3, 3),
        "rgba8" | "bgra8" | "8UC4" => (4, 4),
        _ => return None,
    })
}

/// The image of an `Image` message, honouring `step` and `is_bigendian`.
pub fn raw_image(image: &Image) -> Result<StereoImage, String> {
    let (bytes_per_pixel, channels) = layout(&image.encoding).ok_or_else(|| {
        format!(
            "encoding '{}' is not read (mono8, mono16, rgb8, bgr8, rgba8, bgra8)",
            image.encoding
        )
    })?;
    let size = checked_size(image.width, image.height)?;
    let (width, height) = (size.width, size.height);
    let row = width * bytes_per_pixel;
    let step = image.step as usize;
    if step < row {
        return Err(format!(
            "step {step} is shorter than a row of {width} {} pixels ({row} bytes)",
            image.encoding
        ));
    }
    let needed = step * (height - 1) + row;
    if image.data.len() < needed {
        return Err(format!(
            "the message is shorter than declared: {height} rows of step {step} need {needed} bytes of data, it holds {}",
            image.data.len()
        ));
    }
    let rows = image.data.chunks(step).take(height).map(|r| &r[..row]);
    let data = match bytes_per_pixel / channels {
        2 => {
            let big = image.is_bigendian != 0;
            let samples: Vec<u16> = rows
                .flat_map(|r| r.chunks_exact(2))
                .map(|b| match big {
                    true => u16::from_be_bytes([b[0], b[1]]),
                    false => u16::from_le_bytes([b[0], b[1]]),
                })
                .collect();
            to_planar(&samples, 1, width * height, |v| v as f32 / 257.0)?
        }
        _ => {
            let samples: Vec<u8> = rows.flatten().copied().collect();
            let mut planes = to_planar(&samples, channels, width * height, f32::from)?;
            if image.encoding.starts_with("bgr") {
                let n = width * height;
                let (blue, rest) = planes.split_at_mut(n);
                blue.swap_with_slice(&mut rest[n..]);
            }
            planes
        }
    };
    Ok(StereoImage { size, data })
}

fn checked_size(width: u32, height: u32) -> Result<Size, String> {
    let size = Size::new(height as usize, width as usize);
    if size.is_empty() || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(format!(
            "{size} is not an image size read (1 to {MAX_IMAGE_SIDE} pixels a side)"
        ));
    }
    Ok(size)
}

/// The image of a `CompressedImage`, through the bounded decoder of image
/// files (format told by content); `source` names it in errors.
pub fn compressed_image(image: &CompressedImage, source: &Path) -> Result<StereoImage> {
    decode_image(Cursor::new(&image.data[..]), source)
}

/// A float map as a little-endian `32FC1` image, `invalid` written where the
/// map is not finite.
pub fn float_image(map: &FloatMap, header: &Header, invalid: f32) -> Image {
    let data = map
        .data
        .iter()
        .flat_map(|&v| match v.is_finite() {
            true => v.to_le_bytes(),
            false => invalid.to_le_bytes(),
        })
        .collect();
    Image {
        header: header.clone(),
        height: map.size.height as u32,
        width: map.size.width as u32,
        encoding: "32FC1".to_owned(),
        is_bigendian: 0,
        step: map.size.width as u32 * 4,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, width: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            height: 2,
            width,
            encoding: encoding.to_owned(),
            step,
            data,
            ..Image::default()
        }
    }

    #[test]
    fn bgr_with_padding_is_rgb() {
        // 1x2 pixels a row, rows of step 8 (2 bytes of padding).
        let data = vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let out = raw_image(&image("bgr8", 2, 8, data)).unwrap();
        assert_eq!(out.size, Size::new(2, 2));
        let r: Vec<f32> = (0..2)
            .flat_map(|y| (0..2).map(move |x| (y, x)))
            .map(|(y, x)| out.at(0, y, x))
            .collect();
        assert_eq!(r, [3.0, 6.0, 9.0, 12.0]);
        assert_eq!(out.at(2, 1, 1), 10.0);
    }

    #[test]
    fn mono16_big_endian() {
        let data = vec![0xff, 0xff, 0x01, 0x01, 0, 0, 0x02, 0x02];
        let mut im = image("mono16", 2, 4, data);
        im.is_bigendian = 1;
        let out = raw_image(&im).unwrap();
        assert_eq!(out.at(1, 0, 0), 255.0);
        assert_eq!(out.at(2, 0, 1), 1.0);
        assert_eq!(out.at(0, 1, 1), 2.0);
    }

    #[test]
    fn short_data_and_other_encodings_are_refused() {
        let e = raw_image(&image("rgb8", 2, 6, vec![0; 11])).unwrap_err();
        assert!(
            e.contains("shorter than declared") && e.contains("12 bytes"),
            "{e}"
        );
        let e = raw_image(&image("yuv422", 2, 4, vec![0; 8])).unwrap_err();
        assert!(e.contains("'yuv422' is not read"), "{e}");
        let e = raw_image(&image("mono8", 2, 1, vec![0; 8])).unwrap_err();
        assert!(e.contains("step 1"), "{e}");
    }
}
