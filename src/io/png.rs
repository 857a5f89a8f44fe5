//! Float maps as grayscale PNGs, each kind in its own scale, 0 = unknown:
//! KITTI disparities (16-bit, `round(d * 256)`), depths (16-bit whole
//! millimetres) and 8-bit maps (confidence, masks).
//!
//! Reading a KITTI PNG returns NaN for the 0 (invalid) pixels, so the
//! validity of a pixel is simply "finite" everywhere in this crate (as the
//! metrics treat it).

use std::io::Cursor;
use std::path::Path;

use ::image::codecs::png::PngEncoder;
use ::image::{DynamicImage, ExtendedColorType, ImageDecoder, ImageEncoder, ImageReader};

use super::{write_atomic, FloatMap, MapKind, Size, StereoImage};
use crate::error::{Error, Result};

/// The KITTI encoding of one disparity: 0 for unknown (non-finite or <= 0),
/// otherwise round(d * 256) clamped to 1..=65535 so a tiny positive
/// disparity stays valid and a huge one saturates instead of wrapping.
pub fn kitti_value(d: f32) -> u16 {
    if !d.is_finite() || d <= 0.0 {
        return 0;
    }
    (d as f64 * 256.0).round().clamp(1.0, 65535.0) as u16
}

/// Writes `map` as a KITTI 16-bit disparity PNG.
pub fn write_kitti_png(path: impl AsRef<Path>, map: &FloatMap) -> Result<()> {
    write_png16(path, map, kitti_value)
}

/// The bytes [`write_kitti_png`] writes, for a caller without files (a browser).
pub fn encode_kitti_png(map: &FloatMap) -> Result<Vec<u8>> {
    encode_gray_png(
        Path::new("<bytes>"),
        map,
        &png16_samples(map, kitti_value),
        ExtendedColorType::L16,
    )
}

/// Writes a depth map as a 16-bit PNG in whole millimetres, 0 = invalid;
/// depths that round to more than 65535 mm cannot be stored and are 0 too.
/// The map's kind must be [`MapKind::Depth`], which gives the unit.
pub fn write_depth_png(path: impl AsRef<Path>, depth: &FloatMap) -> Result<()> {
    let MapKind::Depth {
        millimetres_per_unit,
    } = depth.kind
    else {
        return Err(Error::input(format!(
            "a {} map is not written as a depth PNG",
            depth.kind.name()
        )));
    };
    write_png16(path, depth, |z| millimetres(z, millimetres_per_unit))
}

/// A depth in whole millimetres, 0 where it is unknown or does not fit.
fn millimetres(z: f32, millimetres_per_unit: f64) -> u16 {
    let mm = (z as f64 * millimetres_per_unit).round();
    if mm.is_finite() && (1.0..=65535.0).contains(&mm) {
        mm as u16
    } else {
        0
    }
}

/// Writes `map` as a 16-bit grayscale PNG of `value(pixel)`.
pub fn write_png16(
    path: impl AsRef<Path>,
    map: &FloatMap,
    value: impl Fn(f32) -> u16,
) -> Result<()> {
    let bytes = png16_samples(map, value);
    write_gray_png(path.as_ref(), map, &bytes, ExtendedColorType::L16)
}

/// The 16-bit samples of `value(pixel)` as PngEncoder takes them: native-endian bytes.
fn png16_samples(map: &FloatMap, value: impl Fn(f32) -> u16) -> Vec<u8> {
    map.data
        .iter()
        .flat_map(|&d| value(d).to_ne_bytes())
        .collect()
}

/// Writes `map` as an 8-bit grayscale PNG of `value(pixel)`.
pub fn write_png8(path: impl AsRef<Path>, map: &FloatMap, value: impl Fn(f32) -> u8) -> Result<()> {
    let bytes: Vec<u8> = map.data.iter().map(|&d| value(d)).collect();
    write_gray_png(path.as_ref(), map, &bytes, ExtendedColorType::L8)
}

/// Writes `image` as an 8-bit RGB PNG, each value rounded (ties to even)
/// and clamped to 0..=255: lossless for whole grey levels, which
/// rectification gives.
pub fn write_rgb_png(path: impl AsRef<Path>, image: &StereoImage) -> Result<()> {
    let path = path.as_ref();
    let plane = image.size.pixels().unwrap_or(0);
    if plane == 0 || image.data.len() != 3 * plane {
        return Err(Error::bug(format!(
            "a {} image holds {} values, not 3 per pixel",
            image.size,
            image.data.len()
        )));
    }
    let byte = |v: f32| v.round_ties_even().clamp(0.0, 255.0) as u8;
    let bytes: Vec<u8> = (0..plane)
        .flat_map(|i| (0..3).map(move |c| byte(image.data[c * plane + i])))
        .collect();
    let side = |n: usize| u32::try_from(n).map_err(|_| Error::format(path, "too large for a PNG"));
    let (w, h) = (side(image.size.width)?, side(image.size.height)?);
    write_atomic(path, |out| {
        PngEncoder::new(out)
            .write_image(&bytes, w, h, ExtendedColorType::Rgb8)
            .map_err(|e| Error::format(path, format!("cannot encode PNG: {e}")))
    })
}

fn write_gray_png(
    path: &Path,
    map: &FloatMap,
    bytes: &[u8],
    color: ExtendedColorType,
) -> Result<()> {
    let png = encode_gray_png(path, map, bytes, color)?;
    write_atomic(path, |out| super::write_all(out, &png, path))
}

fn encode_gray_png(
    path: &Path,
    map: &FloatMap,
    bytes: &[u8],
    color: ExtendedColorType,
) -> Result<Vec<u8>> {
    map.validate()?;
    let (w, h) = map.dims_u32()?;
    let mut png = Vec::new();
    PngEncoder::new(&mut png)
        .write_image(bytes, w, h, color)
        .map_err(|e| Error::format(path, format!("cannot encode PNG: {e}")))?;
    Ok(png)
}

/// Reads a KITTI disparity PNG; invalid (0) pixels become NaN.
pub fn read_kitti_png(path: impl AsRef<Path>) -> Result<FloatMap> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?;
    decode_kitti_png(&bytes, path)
}

/// Decodes KITTI PNG bytes, as [`read_kitti_png`] reads a file; `source`
/// names them in errors (a file name, or `<bytes>`).
pub fn decode_kitti_png(bytes: &[u8], source: impl AsRef<Path>) -> Result<FloatMap> {
    let path = source.as_ref();
    super::check_len(bytes.len() as u64, super::MAX_DATA_FILE_BYTES, path)?;
    let bad = |m: String| Error::format(path, m);
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    // The header is read under the image module's limits (sides, ICC
    // profiles), and the map's working set is checked as an image's is.
    reader.limits(super::image::header_limits());
    let Some(format) = reader.format() else {
        return Err(bad(
            "not an image (expected a 16-bit grayscale KITTI disparity PNG)".into(),
        ));
    };
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| bad(format!("cannot read image header: {e}")))?;
    let (w, h) = decoder.dimensions();
    let color = decoder.color_type();
    if color != ::image::ColorType::L16 {
        return Err(bad(format!(
            "expected a 16-bit grayscale KITTI disparity PNG, found {color:?} \
             (an 8-bit or colour image is not a disparity map)"
        )));
    }
    let size = Size::new(h as usize, w as usize);
    let header = super::ImageHeader {
        size,
        color,
        format,
    };
    header.check().map_err(bad)?;
    let limits = super::image::decode_limits(decoder.total_bytes());
    decoder
        .set_limits(limits)
        .map_err(|e| bad(format!("cannot decode image: {e}")))?;
    let image = DynamicImage::from_decoder(decoder)
        .map_err(|e| bad(format!("cannot decode image: {e}")))?;
    let DynamicImage::ImageLuma16(buf) = image else {
        return Err(bad("decoder did not return 16-bit grayscale data".into()));
    };
    let data = buf
        .into_raw()
        .into_iter()
        .map(|v| if v == 0 { f32::NAN } else { v as f32 / 256.0 })
        .collect();
    FloatMap::disparity(size, data).map_err(|e| bad(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::crc32;
    use crate::testing::{fuzz_iters, Rng, TempDir};

    fn decode(bytes: &[u8]) -> Result<FloatMap> {
        decode_kitti_png(bytes, Path::new("disp.png"))
    }

    fn encode_l16(values: &[u16], w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
        PngEncoder::new(&mut out)
            .write_image(&bytes, w, h, ExtendedColorType::L16)
            .unwrap();
        out
    }

    /// Recomputes every chunk CRC so mutated files get past the CRC check and
    /// exercise the decoder proper.
    fn fix_crcs(png: &mut [u8]) {
        let mut pos = 8;
        while pos + 12 <= png.len() {
            let len = u32::from_be_bytes(png[pos..pos + 4].try_into().unwrap()) as usize;
            let end = match (pos + 8).checked_add(len) {
                Some(e) if e + 4 <= png.len() => e,
                _ => return,
            };
            let crc = crc32(&png[pos + 4..end]);
            png[end..end + 4].copy_from_slice(&crc.to_be_bytes());
            pos = end + 4;
        }
    }

    #[test]
    fn value_encoding_rounds_and_marks_invalid() {
        assert_eq!(kitti_value(1.0), 256);
        assert_eq!(kitti_value(1.0 + 0.4 / 256.0), 256);
        assert_eq!(kitti_value(1.0 + 0.6 / 256.0), 257);
        assert_eq!(kitti_value(0.0001), 1);
        assert_eq!(kitti_value(300.0), 65535);
        for bad in [0.0, -2.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            assert_eq!(kitti_value(bad), 0, "{bad}");
        }
    }

    #[test]
    fn round_trip_with_invalid_pixels() {
        let dir = TempDir::new("png16");
        let path = dir.join("000000_10.png");
        let one_step = 100.0 + 1.0 / 256.0;
        let data = vec![12.5, 0.0, f32::NAN, one_step, 255.99, -1.0];
        let map = FloatMap::disparity(Size::new(2, 3), data).unwrap();
        write_kitti_png(&path, &map).unwrap();
        let back = read_kitti_png(&path).unwrap();
        assert_eq!(back.size, Size::new(2, 3));
        assert_eq!(back.data[0], 12.5);
        assert!(back.data[1].is_nan() && back.data[2].is_nan() && back.data[5].is_nan());
        assert_eq!(back.data[3], one_step);
        assert_eq!(back.data[4], (255.99f64 * 256.0).round() as f32 / 256.0);
        assert_eq!(dir.entries(), vec!["000000_10.png".to_string()]);
    }

    #[test]
    fn millimetre_values() {
        assert_eq!(millimetres(1000.4, 1.0), 1000);
        assert_eq!(millimetres(f32::INFINITY, 1.0), 0);
        assert_eq!(millimetres(70000.0, 1.0), 0); // too far for 16 bits
        assert_eq!(millimetres(1.5, 1000.0), 1500); // metres, as KITTI
    }

    #[test]
    fn depth_png_needs_a_depth_map() {
        let dir = TempDir::new("depth-png");
        let disparity = FloatMap::disparity(Size::new(1, 1), vec![2.0]).unwrap();
        let err = write_depth_png(dir.join("z.png"), &disparity).unwrap_err();
        assert!(err.to_string().contains("disparity map is not"), "{err}");
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn raw_values_are_divided_by_256() {
        let map = decode(&encode_l16(&[0, 1, 256, 65535], 2, 2)).unwrap();
        assert!(map.data[0].is_nan());
        assert_eq!(&map.data[1..], &[1.0 / 256.0, 1.0, 65535.0 / 256.0]);
    }

    #[test]
    fn eight_bit_and_colour_pngs_are_refused() {
        let mut out = Vec::new();
        PngEncoder::new(&mut out)
            .write_image(&[1, 2, 3, 4], 2, 2, ExtendedColorType::L8)
            .unwrap();
        let text = decode(&out).unwrap_err().to_string();
        assert!(
            text.contains("16-bit grayscale") && text.contains("disp.png"),
            "{text}"
        );
        let mut out = Vec::new();
        PngEncoder::new(&mut out)
            .write_image(&[0u8; 24], 2, 2, ExtendedColorType::Rgb16)
            .unwrap();
        assert!(decode(&out).is_err());
    }

    #[test]
    fn garbage_and_truncated_files_are_errors() {
        assert!(decode(b"").is_err());
        assert!(decode(b"not a png at all").is_err());
        let values: Vec<u16> = (0..64u32).map(|i| (i * 40503 % 65521) as u16).collect();
        let good = encode_l16(&values, 8, 8);
        // The last 16 bytes are the IDAT CRC and IEND; cut inside the pixel data
        // (a file missing only its IEND still decodes completely, and is accepted).
        for cut in [8, 20, 33, 45, good.len() - 26] {
            assert!(decode(&good[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn huge_dimensions_fail_without_allocating() {
        let mut png = encode_l16(&[256; 4], 2, 2);
        // IHDR data starts at byte 16: width, height as big-endian u32.
        png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        fix_crcs(&mut png);
        let err = decode(&png).unwrap_err();
        assert!(matches!(err, Error::Format { .. }), "{err}");
    }

    #[test]
    fn missing_file_is_io_error() {
        let err = read_kitti_png("/nonexistent/disp.png").unwrap_err();
        assert!(
            matches!(err, Error::Io { .. }) && err.to_string().contains("/nonexistent/disp.png")
        );
    }

    #[test]
    fn generated_inputs_never_panic() {
        let mut rng = Rng::new(0xC0FFEE);
        let values: Vec<u16> = (0..48).map(|i| (i * 997 % 3000) as u16).collect();
        let base = encode_l16(&values, 8, 6);
        let start = std::time::Instant::now();
        let iters = fuzz_iters(3000);
        for i in 0..iters {
            let mut bytes = rng.mutate(&base);
            if i % 2 == 0 {
                fix_crcs(&mut bytes);
            }
            if i % 7 == 0 {
                let n = rng.below(80);
                bytes = rng.bytes(n);
            }
            if let Ok(map) = decode(&bytes) {
                assert_eq!(Some(map.data.len()), map.size.pixels());
            }
        }
        // Generous bound, scaled for longer runs by hand; catches pathological slow paths.
        let budget = 20.0 * (iters as f64 / 3000.0).max(1.0);
        assert!(start.elapsed().as_secs_f64() < budget, "fuzz loop too slow");
    }
}
