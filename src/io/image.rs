//! Loading the left/right input images the way the original Python pipeline
//! feeds them to the network: RGB, values 0..255 as float, planar (C, H, W).
//!
//! The original reads with PIL, then `np.array(img).astype(np.uint8)`, tiles a
//! 2-D (gray) array to 3 channels and otherwise keeps `[..., :3]`. Here:
//!
//! - 8-bit RGB: as is.
//! - 8-bit gray: replicated to 3 channels (as the original's tiling).
//! - RGBA / gray + alpha: alpha dropped (gray + alpha then replicated; the
//!   original would have passed a 2-channel array on and failed).
//! - Palette PNGs: expanded to their colours by the decoder (the original
//!   would have tiled the palette indices as if they were gray).
//! - 16-bit: scaled to 0..255 as `value / 257`, fractional. The original
//!   differs here: PIL keeps 16-bit gray as `I;16`, which `astype(uint8)` wraps
//!   modulo 256 (garbage), and reduces 16-bit RGB to its high byte.
//! - Float images (32-bit float TIFF and the like): refused with an error,
//!   since there is no agreed way to map them to 0..255.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use ::image::{ColorType, DynamicImage, ImageDecoder, ImageReader, Limits};
use candle_core::{Device, Tensor};

use crate::error::{Error, Result};

/// Largest decoded image accepted, in bytes. The image crate's `max_alloc`
/// limit does not cover the output buffer of every decoder, and a forged
/// header can claim gigabytes, so the size is checked before decoding.
pub(crate) const MAX_DECODED_BYTES: u64 = 1 << 30;

/// Refuses images whose decoded size exceeds [`MAX_DECODED_BYTES`].
pub(crate) fn check_decoded_size(decoder: &impl ImageDecoder) -> std::result::Result<(), String> {
    let (w, h) = decoder.dimensions();
    let bytes = decoder.total_bytes();
    if bytes > MAX_DECODED_BYTES {
        return Err(format!(
            "{w}x{h} {:?} image would need {bytes} bytes decoded, more than the {MAX_DECODED_BYTES} allowed",
            decoder.color_type()
        ));
    }
    Ok(())
}

/// An input image: `data` is planar RGB (all R, then all G, then all B, rows
/// top to bottom), `3 * height * width` values in 0..=255.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl StereoImage {
    /// The image as a (1, 3, H, W) f32 tensor, the network's input layout.
    pub fn to_tensor(&self, device: &Device) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.data,
            (1, 3, self.height, self.width),
            device,
        )?)
    }

    /// Channel `c` (0 = R) at column `x`, row `y`.
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }
}

/// Reads an image file (format found from its contents, not its name).
pub fn load_image(path: impl AsRef<Path>) -> Result<StereoImage> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = ImageReader::new(BufReader::new(file))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    reader.limits(Limits::default());
    let Some(format) = reader.format() else {
        return Err(Error::image(
            path,
            "not an image in a supported format (PNG, JPEG, BMP, TIFF, PNM)",
        ));
    };
    let decoder = reader
        .into_decoder()
        .map_err(|e| Error::image(path, format!("cannot read the {format:?} header: {e}")))?;
    let (w, h) = decoder.dimensions();
    if w == 0 || h == 0 {
        return Err(Error::image(path, format!("image has zero size {w}x{h}")));
    }
    check_color_type(decoder.color_type()).map_err(|m| Error::image(path, m))?;
    check_decoded_size(&decoder).map_err(|m| Error::image(path, m))?;
    let image = DynamicImage::from_decoder(decoder)
        .map_err(|e| Error::image(path, format!("cannot decode the {format:?} data: {e}")))?;
    let data = planar_rgb(&image).map_err(|m| Error::image(path, m))?;
    Ok(StereoImage {
        width: w as usize,
        height: h as usize,
        data,
    })
}

/// Refuses, before decoding, the sample types we do not convert.
fn check_color_type(color: ColorType) -> std::result::Result<(), String> {
    match color {
        ColorType::L8 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8 => Ok(()),
        ColorType::L16 | ColorType::La16 | ColorType::Rgb16 | ColorType::Rgba16 => Ok(()),
        ColorType::Rgb32F | ColorType::Rgba32F => Err(format!(
            "{color:?} (32-bit float) images are refused: expected 8- or 16-bit integer RGB or gray"
        )),
        other => Err(format!(
            "{other:?} images are refused: expected 8- or 16-bit integer RGB or gray"
        )),
    }
}

fn planar_rgb(image: &DynamicImage) -> std::result::Result<Vec<f32>, String> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let n = w * h;
    let eight = |v: u8| v as f32;
    let sixteen = |v: u16| v as f32 / 257.0;
    Ok(match image {
        DynamicImage::ImageLuma8(b) => to_planar(b.as_raw(), 1, n, eight),
        DynamicImage::ImageLumaA8(b) => to_planar(b.as_raw(), 2, n, eight),
        DynamicImage::ImageRgb8(b) => to_planar(b.as_raw(), 3, n, eight),
        DynamicImage::ImageRgba8(b) => to_planar(b.as_raw(), 4, n, eight),
        DynamicImage::ImageLuma16(b) => to_planar(b.as_raw(), 1, n, sixteen),
        DynamicImage::ImageLumaA16(b) => to_planar(b.as_raw(), 2, n, sixteen),
        DynamicImage::ImageRgb16(b) => to_planar(b.as_raw(), 3, n, sixteen),
        DynamicImage::ImageRgba16(b) => to_planar(b.as_raw(), 4, n, sixteen),
        other => return Err(format!("{:?} images are refused", other.color())),
    })
}

/// Interleaved samples with `channels` per pixel to planar RGB: one or two
/// channels (gray, gray + alpha) replicate the gray, three or four keep RGB.
pub(crate) fn to_planar<T: Copy>(
    raw: &[T],
    channels: usize,
    n: usize,
    conv: impl Fn(T) -> f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; 3 * n];
    for (i, px) in raw.chunks_exact(channels).take(n).enumerate() {
        for c in 0..3 {
            let src = if channels < 3 { 0 } else { c };
            out[c * n + i] = conv(px[src]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::testutil::TempDir;
    use super::*;
    use ::image::{ImageBuffer, Luma, LumaA, Rgb, Rgba};

    #[test]
    fn rgb8_is_planar() {
        let dir = TempDir::new("img-rgb");
        let path = dir.join("a.png");
        let img = ImageBuffer::from_fn(3, 2, |x, y| Rgb([x as u8, y as u8, 200]));
        img.save(&path).unwrap();
        let s = load_image(&path).unwrap();
        assert_eq!((s.width, s.height, s.data.len()), (3, 2, 18));
        assert_eq!(&s.data[..6], &[0.0, 1.0, 2.0, 0.0, 1.0, 2.0]);
        assert_eq!(&s.data[6..12], &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        assert!(s.data[12..].iter().all(|&v| v == 200.0));
        let t = s.to_tensor(&Device::Cpu).unwrap();
        assert_eq!(t.dims(), &[1, 3, 2, 3]);
        assert_eq!(t.flatten_all().unwrap().to_vec1::<f32>().unwrap(), s.data);
    }

    #[test]
    fn gray8_is_replicated() {
        let dir = TempDir::new("img-gray");
        let path = dir.join("g.png");
        ImageBuffer::from_fn(2, 2, |x, y| Luma([(10 * x + 100 * y) as u8]))
            .save(&path)
            .unwrap();
        let s = load_image(&path).unwrap();
        for c in 0..3 {
            assert_eq!(s.get(c, 1, 1), 110.0);
            assert_eq!(s.get(c, 1, 0), 10.0);
        }
    }

    #[test]
    fn alpha_is_dropped() {
        let dir = TempDir::new("img-alpha");
        let path = dir.join("rgba.png");
        ImageBuffer::from_pixel(2, 1, Rgba([1u8, 2, 3, 4]))
            .save(&path)
            .unwrap();
        assert_eq!(
            load_image(&path).unwrap().data,
            vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
        );
        let path = dir.join("la.png");
        ImageBuffer::from_pixel(1, 1, LumaA([9u8, 0]))
            .save(&path)
            .unwrap();
        assert_eq!(load_image(&path).unwrap().data, vec![9.0, 9.0, 9.0]);
    }

    #[test]
    fn sixteen_bit_is_scaled() {
        let dir = TempDir::new("img-16");
        let path = dir.join("g16.png");
        ImageBuffer::from_fn(3, 1, |x, _| Luma([[0u16, 257 * 100, 65535][x as usize]]))
            .save(&path)
            .unwrap();
        assert_eq!(
            load_image(&path).unwrap().data,
            vec![0.0, 100.0, 255.0, 0.0, 100.0, 255.0, 0.0, 100.0, 255.0]
        );
        let path = dir.join("rgb16.png");
        ImageBuffer::from_pixel(1, 1, Rgb([65535u16, 0, 257]))
            .save(&path)
            .unwrap();
        assert_eq!(load_image(&path).unwrap().data, vec![255.0, 0.0, 1.0]);
    }

    #[test]
    fn other_formats_load_by_content() {
        let dir = TempDir::new("img-fmt");
        let img = ImageBuffer::from_pixel(2, 2, Rgb([7u8, 8, 9]));
        // Saved as BMP but named .png: the content decides.
        let path = dir.join("looks-like.png");
        img.save_with_format(&path, ::image::ImageFormat::Bmp)
            .unwrap();
        assert_eq!(load_image(&path).unwrap().get(2, 1, 1), 9.0);
    }

    #[test]
    fn float_images_are_refused() {
        let dir = TempDir::new("img-float");
        let path = dir.join("f.tiff");
        let img: ImageBuffer<Rgb<f32>, Vec<f32>> =
            ImageBuffer::from_pixel(2, 2, Rgb([0.5, 0.5, 0.5]));
        DynamicImage::ImageRgb32F(img).save(&path).unwrap();
        let err = load_image(&path).unwrap_err();
        assert!(
            matches!(err, Error::Image { .. }) && err.to_string().contains("float"),
            "{err}"
        );
    }

    #[test]
    fn missing_garbage_and_truncated() {
        let dir = TempDir::new("img-bad");
        let missing = dir.join("missing.png");
        let err = load_image(&missing).unwrap_err();
        assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("missing.png"));

        let garbage = dir.join("garbage.png");
        std::fs::write(&garbage, b"this is not an image").unwrap();
        let err = load_image(&garbage).unwrap_err();
        assert!(
            matches!(err, Error::Image { .. }) && err.to_string().contains("not an image"),
            "{err}"
        );

        let good = dir.join("good.png");
        ImageBuffer::from_pixel(16, 16, Rgb([1u8, 2, 3]))
            .save(&good)
            .unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        assert!(matches!(load_image(&cut).unwrap_err(), Error::Image { .. }));

        assert!(matches!(
            load_image(dir.path()).unwrap_err(),
            Error::Io { .. }
        ));
    }

    #[test]
    fn zero_size_is_refused() {
        // A PNM header can state a 0 width; the decoder may refuse it itself.
        let dir = TempDir::new("img-zero");
        let path = dir.join("zero.ppm");
        std::fs::write(&path, b"P6\n0 0\n255\n").unwrap();
        let err = load_image(&path).unwrap_err();
        assert!(matches!(err, Error::Image { .. }), "{err}");
    }

    #[test]
    fn huge_dimensions_are_refused_before_decoding() {
        let dir = TempDir::new("img-huge");
        let path = dir.join("huge.ppm");
        std::fs::write(&path, b"P6\n100000 100000\n255\n\0\0\0").unwrap();
        let err = load_image(&path).unwrap_err();
        assert!(matches!(err, Error::Image { .. }), "{err}");
    }

    #[test]
    fn generated_inputs_never_panic() {
        let dir = TempDir::new("img-fuzz");
        let good = dir.join("good.png");
        ImageBuffer::from_fn(6, 5, |x, y| Rgb([x as u8 * 40, y as u8 * 50, 7]))
            .save(&good)
            .unwrap();
        let mut bases = vec![std::fs::read(&good).unwrap()];
        ImageBuffer::from_fn(6, 5, |x, y| Luma([x as u8 * y as u8]))
            .save_with_format(&good, ::image::ImageFormat::Bmp)
            .unwrap();
        bases.push(std::fs::read(&good).unwrap());
        bases.push(b"P6\n2 2\n255\n0123456789ab".to_vec());
        let mut rng = super::super::testutil::Rng::new(99);
        let path = dir.join("fuzz.img");
        for i in 0..super::super::testutil::fuzz_iters(600) {
            std::fs::write(&path, rng.mutate(&bases[i % bases.len()])).unwrap();
            if let Ok(img) = load_image(&path) {
                assert_eq!(img.data.len(), 3 * img.width * img.height);
            }
        }
    }

    #[test]
    fn real_middlebury_image() {
        let data = crate::testing::data_dir();
        let path = crate::testing::fixture(data, "middlebury/Motorcycle/im0.png").unwrap();
        let s = load_image(&path).unwrap();
        assert_eq!((s.width, s.height), (741, 500));
        assert!(s.data.iter().all(|&v| (0.0..=255.0).contains(&v)));
    }
}
