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

//!
//! Every image is sized before any pixel is decoded: [`read_image_header`]
//! gives the dimensions and colour type from the header alone, and
//! [`load_image`] refuses, from the header, images whose working set (the
//! decoded buffer plus the 3-plane f32 copy) exceeds [`MAX_WORKING_BYTES`].
//! The decoders run under `image::Limits`: sides up to [`MAX_IMAGE_SIDE`],
//! and [`MAX_METADATA_BYTES`] for what the header carries (ICC profiles, text
//! chunks), then the image's own decoded size on top while decoding. JPEG is
//! decoded by zune-jpeg in lenient mode, which reads what libjpeg (and so
//! PIL) reads with a warning: stray bytes between segments, a bad Huffman
//! code. Lenient zune-jpeg also fills a truncated file's missing rows with
//! grey, so a JPEG whose last scan has no end-of-image marker is refused as
//! truncated, as a truncated PNG or TIFF is.

use std::io::{BufRead, BufReader, Read, Seek};
use std::path::Path;

use ::image::metadata::Orientation;
use ::image::{ColorType, DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits};
use candle_core::{Device, Tensor};
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;

use super::{bmp_header, png_chunks, tiff_layout, Size};
use crate::bounded_read::{self, MAX_IMAGE_FILE_BYTES};
use crate::error::{Error, Result};

/// Largest working set of one input image: its decoded buffer plus the
/// planar 3-channel f32 copy (12 bytes a pixel). 2 GiB is about 12000 x
/// 12000 RGB; a 1 MB gray PNG claiming 32768 x 32767 would need 13 GB.
pub const MAX_WORKING_BYTES: u64 = 2 << 30;

/// Largest width or height a decoder is allowed to start on.
pub const MAX_IMAGE_SIDE: u32 = 1 << 15;

/// What a decoder may allocate besides the image itself: ICC profiles, text
/// chunks, row buffers. Real ICC profiles are kilobytes, rarely 1 MB.
pub const MAX_METADATA_BYTES: u64 = 16 << 20;

/// The limits a decoder reads the header under: sides up to
/// [`MAX_IMAGE_SIDE`], allocations up to [`MAX_METADATA_BYTES`].
pub(crate) fn header_limits() -> Limits {
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_METADATA_BYTES);
    limits
}

/// The limits a decoder decodes under, once the header has been checked:
/// the image's own `decoded_bytes` on top of the header's allowance.
pub(crate) fn decode_limits(decoded_bytes: u64) -> Limits {
    let mut limits = header_limits();
    limits.max_alloc = Some(MAX_METADATA_BYTES + decoded_bytes);
    limits
}

/// An image's size and sample type, read from its header without decoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageHeader {
    pub size: Size,
    pub color: ColorType,
    pub format: ImageFormat,
}

impl ImageHeader {
    /// Bytes of the decoded buffer plus the planar RGB f32 copy.
    pub fn working_bytes(&self) -> u64 {
        let pixels = self.size.height as u64 * self.size.width as u64;
        pixels * (u64::from(self.color.bytes_per_pixel()) + 3 * 4)
    }

    /// Refuses, before decoding, an empty image, a sample type we do not
    /// convert and a working set over [`MAX_WORKING_BYTES`]. Float maps
    /// stored as images (KITTI PNGs) are held to the same limit.
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let size = self.size;
        if size.is_empty() {
            return Err(format!("image has zero size {size}"));
        }
        check_color_type(self.color)?;
        let bytes = self.working_bytes();
        if bytes > MAX_WORKING_BYTES {
            return Err(format!(
                "{size} {:?} image would need {bytes} bytes decoded and converted to 3 float planes, \
                 more than the {MAX_WORKING_BYTES} allowed",
                self.color
            ));
        }
        Ok(())
    }
}

/// An input image: `data` is planar RGB (all R, then all G, then all B, rows
/// top to bottom), `3 * height * width` values in 0..=255.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoImage {
    pub size: Size,
    pub data: Vec<f32>,
}

impl StereoImage {
    /// The image as a (1, 3, H, W) f32 tensor, the network's input layout.
    pub fn to_tensor(&self, device: &Device) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.data,
            (1, 3, self.size.height, self.size.width),
            device,
        )?)
    }

    /// Channel `c` (0 = R) at row `y`, column `x`.
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        let Size { height, width } = self.size;
        self.data[(c * height + y) * width + x]
    }
}

/// The formats [`load_image`] decodes (it tells them by content).
pub const INPUT_FORMATS: [ImageFormat; 5] = [
    ImageFormat::Png,
    ImageFormat::Jpeg,
    ImageFormat::Bmp,
    ImageFormat::Tiff,
    ImageFormat::Pnm,
];

/// Whether `path`'s extension names one of [`INPUT_FORMATS`] (any case):
/// what a folder of inputs is filtered by.
pub fn is_input_image(path: impl AsRef<Path>) -> bool {
    ImageFormat::from_path(path).is_ok_and(|f| INPUT_FORMATS.contains(&f))
}

/// Reads and checks an image's header (format found from its contents)
/// without decoding any pixel: callers size their work from it first.
pub fn read_image_header(path: impl AsRef<Path>) -> Result<ImageHeader> {
    let path = path.as_ref();
    let (file, _) = bounded_read::open_regular_file(path)?;
    decode_image_header(file, path)
}

/// [`read_image_header`] of an image in `reader` (read from its start);
/// `source` names it in errors (a file name, or `<bytes>`).
pub fn decode_image_header(
    reader: impl Read + Seek,
    source: impl AsRef<Path>,
) -> Result<ImageHeader> {
    let path = source.as_ref();
    let mut reader = BufReader::new(reader);
    let format = guess_format(&mut reader, path)?;
    if format == ImageFormat::Jpeg {
        let bytes = bounded_read::read_stream(&mut reader, MAX_IMAGE_FILE_BYTES, path)?;
        return Ok(jpeg_decoder(&bytes, path)?.0);
    }
    let facts = Facts::read(&mut reader, format, path)?;
    let (header, _decoder) = open_decoder(&mut reader, format, &facts, path)?;
    Ok(header)
}

/// Reads an image file (format found from its contents, not its name),
/// checking its header before decoding (see the module notes).
pub fn load_image(path: impl AsRef<Path>) -> Result<StereoImage> {
    let path = path.as_ref();
    let (file, _) = bounded_read::open_regular_file(path)?;
    decode_image(file, path)
}

/// [`load_image`] of an image in `reader` (read from its start); `source`
/// names it in errors (a file name, or `<bytes>`).
pub fn decode_image(reader: impl Read + Seek, source: impl AsRef<Path>) -> Result<StereoImage> {
    let path = source.as_ref();
    let mut reader = BufReader::new(reader);
    let format = guess_format(&mut reader, path)?;
    if format == ImageFormat::Jpeg {
        let bytes = bounded_read::read_stream(&mut reader, MAX_IMAGE_FILE_BYTES, path)?;
        return decode_jpeg(&bytes, path);
    }
    let facts = Facts::read(&mut reader, format, path)?;
    let (header, mut decoder) = open_decoder(&mut reader, format, &facts, path)?;
    let decoded = decoder.total_bytes();
    decoder
        .set_limits(decode_limits(decoded))
        .map_err(|e| Error::image(path, format!("cannot decode: {e}")))?;
    let mut image = DynamicImage::from_decoder(decoder)
        .map_err(|e| facts.error(path, format!("cannot decode the {format:?} data: {e}")))?;
    if let Facts::Tiff(ifd) = &facts {
        if ifd.has_associated_alpha(path)? {
            tiff_layout::unpremultiply(&mut image);
        }
    }
    let data = planar_rgb(&image).map_err(|m| Error::image(path, m))?;
    Ok(StereoImage {
        size: header.size,
        data,
    })
}

/// The format of the image `reader` holds, from its first bytes (BigTIFF
/// too, which the image crate's guess misses); `reader` is left at its start.
fn guess_format<R: BufRead + Seek>(reader: &mut R, path: &Path) -> Result<ImageFormat> {
    let guessed = ImageReader::new(&mut *reader)
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .format();
    let format = match guessed {
        Some(format) => Some(format),
        None => tiff_layout::is_bigtiff(&mut *reader)
            .map_err(|e| Error::io(path, e))?
            .then_some(ImageFormat::Tiff),
    };
    reader.rewind().map_err(|e| Error::io(path, e))?;
    format.ok_or_else(|| {
        Error::image(
            path,
            "not an image in a supported format (PNG, JPEG, BMP, TIFF, PNM)",
        )
    })
}

/// What a format's own checks read from the file, once, before its decoder
/// runs: a TIFF's first IFD, a PNG's chunks before its image data, a BMP's
/// headers.
enum Facts {
    Tiff(tiff_layout::Ifd),
    Png(png_chunks::Chunks),
    /// What a BMP holds that the decoder cannot read, if its headers say.
    Bmp(Option<String>),
    Other,
}

impl Facts {
    fn read<R: Read + Seek>(reader: &mut R, format: ImageFormat, path: &Path) -> Result<Facts> {
        let facts = match format {
            ImageFormat::Tiff => Facts::Tiff(tiff_layout::Ifd::read(&mut *reader)),
            ImageFormat::Png => {
                Facts::Png(png_chunks::Chunks::read(&mut *reader).map_err(|e| Error::io(path, e))?)
            }
            ImageFormat::Bmp => Facts::Bmp(bmp_header::unsupported(&mut *reader)),
            _ => Facts::Other,
        };
        reader.rewind().map_err(|e| Error::io(path, e))?;
        Ok(facts)
    }

    /// A decoder's refusal of `path`, `message`; for a TIFF or a BMP, what
    /// it holds that the decoder cannot read instead, where its headers tell.
    fn error(&self, path: &Path, message: String) -> Error {
        let unsupported = match self {
            Facts::Tiff(ifd) => ifd.unsupported(),
            Facts::Bmp(unsupported) => unsupported.clone(),
            _ => None,
        };
        Error::image(path, unsupported.unwrap_or(message))
    }
}

/// The header of a non-JPEG image, checked, and its decoder, ready to decode.
fn open_decoder<'r, R: BufRead + Seek>(
    reader: &'r mut R,
    format: ImageFormat,
    facts: &Facts,
    path: &Path,
) -> Result<(ImageHeader, impl ImageDecoder + 'r)> {
    let mut image_reader = ImageReader::with_format(reader, format);
    image_reader.limits(header_limits());
    let mut decoder = image_reader
        .into_decoder()
        .map_err(|e| facts.error(path, format!("cannot read the {format:?} header: {e}")))?;
    match facts {
        Facts::Png(chunks) => {
            chunks.check_icc_profile(&mut decoder, path)?;
            chunks.check_palette(path)?;
        }
        Facts::Tiff(ifd) => ifd.check_layout(path)?,
        _ => {}
    }
    let orientation = decoder
        .orientation()
        .map_err(|e| Error::image(path, format!("cannot read its orientation: {e}")))?;
    check_orientation(orientation, path)?;
    let (width, height) = decoder.dimensions();
    let header = ImageHeader {
        size: Size::new(height as usize, width as usize),
        color: decoder.color_type(),
        format,
    };
    header.check().map_err(|m| Error::image(path, m))?;
    Ok((header, decoder))
}

/// Refuses an image whose orientation tag (TIFF, EXIF) turns or mirrors it.
/// A pair is matched along the rows as stored, and turning each image by its
/// own tag could turn one away from the other; ignoring the tag would run on
/// images that every viewer shows turned. So the user decides, once, for both.
fn check_orientation(orientation: Orientation, path: &Path) -> Result<()> {
    if orientation == Orientation::NoTransforms {
        return Ok(());
    }
    Err(Error::image(
        path,
        format!(
            "its orientation tag says {orientation:?}, and mcstereo does not turn one image \
             of a pair by its own tag: turn both images' pixels and drop the tags (e.g. \
             `exiftran -ai`, `magick mogrify -auto-orient`), or clear the tags if the pair \
             is stored as the cameras saw it"
        ),
    ))
}

type ZuneJpeg<'a> = zune_jpeg::JpegDecoder<ZCursor<&'a [u8]>>;

/// A lenient zune-jpeg decoder over `bytes` with its header read and checked,
/// set to give 8-bit gray for gray JPEGs and 8-bit RGB for the others.
fn jpeg_decoder<'a>(bytes: &'a [u8], path: &Path) -> Result<(ImageHeader, ZuneJpeg<'a>)> {
    let bad = |e: zune_jpeg::errors::DecodeErrors| {
        Error::image(path, format!("cannot read the JPEG header: {e}"))
    };
    let side = MAX_IMAGE_SIDE as usize;
    let options = DecoderOptions::default()
        .set_strict_mode(false)
        .set_max_width(side)
        .set_max_height(side);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    decoder.decode_headers().map_err(bad)?;
    let orientation = decoder
        .exif()
        .and_then(|exif| Orientation::from_exif_chunk(exif));
    check_orientation(orientation.unwrap_or(Orientation::NoTransforms), path)?;
    let (width, height) = decoder.dimensions().unwrap_or((0, 0));
    let gray = decoder.input_colorspace() == Some(ColorSpace::Luma);
    let (out, color) = match gray {
        true => (ColorSpace::Luma, ColorType::L8),
        false => (ColorSpace::RGB, ColorType::Rgb8),
    };
    decoder.set_options(decoder.options().jpeg_set_out_colorspace(out));
    let header = ImageHeader {
        size: Size::new(height, width),
        color,
        format: ImageFormat::Jpeg,
    };
    header.check().map_err(|m| Error::image(path, m))?;
    if let Some(why) = super::jpeg_coded::too_short_for_its_size(bytes) {
        return Err(Error::image(path, why));
    }
    Ok((header, decoder))
}

fn decode_jpeg(bytes: &[u8], path: &Path) -> Result<StereoImage> {
    let (header, mut decoder) = jpeg_decoder(bytes, path)?;
    let raw = decoder
        .decode()
        .map_err(|e| Error::image(path, format!("cannot decode the JPEG data: {e}")))?;
    if !last_scan_is_ended(bytes) {
        return Err(Error::image(
            path,
            "the JPEG data is truncated: its last scan has no end-of-image marker",
        ));
    }
    let size = header.size;
    let pixels = size.height * size.width;
    let channels = usize::from(header.color.channel_count());
    if raw.len() != pixels * channels {
        return Err(Error::image(path, "the JPEG decoder gave a short image"));
    }
    Ok(StereoImage {
        size,
        data: to_planar(&raw, channels, pixels, |v: u8| v as f32)
            .map_err(|e| Error::image(path, e))?,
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
        DynamicImage::ImageLuma8(b) => to_planar(b.as_raw(), 1, n, eight)?,
        DynamicImage::ImageLumaA8(b) => to_planar(b.as_raw(), 2, n, eight)?,
        DynamicImage::ImageRgb8(b) => to_planar(b.as_raw(), 3, n, eight)?,
        DynamicImage::ImageRgba8(b) => to_planar(b.as_raw(), 4, n, eight)?,
        DynamicImage::ImageLuma16(b) => to_planar(b.as_raw(), 1, n, sixteen)?,
        DynamicImage::ImageLumaA16(b) => to_planar(b.as_raw(), 2, n, sixteen)?,
        DynamicImage::ImageRgb16(b) => to_planar(b.as_raw(), 3, n, sixteen)?,
        DynamicImage::ImageRgba16(b) => to_planar(b.as_raw(), 4, n, sixteen)?,
        other => return Err(format!("{:?} images are refused", other.color())),
    })
}

/// Interleaved samples with `channels` per pixel to planar RGB: one or two
/// channels (gray, gray + alpha) replicate the gray, three or four keep RGB.
/// The planes are allocated fallibly: an image the memory check let through
/// can still meet a tighter limit here, and must be refused, not abort.
pub(crate) fn to_planar<T: Copy>(
    raw: &[T],
    channels: usize,
    n: usize,
    conv: impl Fn(T) -> f32,
) -> std::result::Result<Vec<f32>, String> {
    let len = n.saturating_mul(3);
    let mut out = Vec::new();
    out.try_reserve_exact(len).map_err(|_| {
        format!(
            "cannot allocate the {:.2} GiB of its 3 float planes",
            (len as f64 * 4.0) / (1u64 << 30) as f64
        )
    })?;
    out.resize(len, 0.0f32);
    for (i, px) in raw.chunks_exact(channels).take(n).enumerate() {
        for c in 0..3 {
            let src = if channels < 3 { 0 } else { c };
            out[c * n + i] = conv(px[src]);
        }
    }
    Ok(out)
}

/// Whether an end-of-image marker (FF D9) follows the last start-of-scan
/// (FF DA). zune-jpeg, strict or not, fills the rows of a cut file with grey
/// when the cut falls inside an MCU row; a cut file lacks the marker. Inside
/// the entropy-coded data an FF byte is always followed by 00 or a restart
/// marker, so neither pair can occur there by chance; an EXIF thumbnail's
/// own scan comes before the main image's.
fn last_scan_is_ended(bytes: &[u8]) -> bool {
    let marker = |m: u8| move |w: &[u8]| w == [0xFF, m];
    match bytes.windows(2).rposition(marker(0xDA)) {
        Some(sos) => bytes[sos..].windows(2).any(marker(0xD9)),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;
    use ::image::{ImageBuffer, Luma, LumaA, Rgb, Rgba};

    #[test]
    fn rgb8_is_planar() {
        let dir = TempDir::new("img-rgb");
        let path = dir.join("a.png");
        let img = ImageBuffer::from_fn(3, 2, |x, y| Rgb([x as u8, y as u8, 200]));
        img.save(&path).unwrap();
        let s = load_image(&path).unwrap();
        assert_eq!((s.size, s.data.len()), (Size::new(2, 3), 18));
        assert_eq!(&s.data[..6], &[0.0, 1.0, 2.0, 0.0, 1.0, 2.0]);
        assert_eq!(&s.data[6..12], &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        assert!(s.data[12..].iter().all(|&v| v == 200.0));
        let t = s.to_tensor(&Device::Cpu).unwrap();
        assert_eq!(t.dims(), &[1, 3, 2, 3]);
        assert_eq!(t.flatten_all().unwrap().to_vec1::<f32>().unwrap(), s.data);
    }

    #[test]
    fn input_images_are_told_by_extension() {
        for name in [
            "a.png", "a.JPG", "a.jpeg", "a.bmp", "a.tif", "a.TIFF", "a.ppm", "a.pgm",
        ] {
            assert!(is_input_image(name), "{name}");
        }
        for name in ["a.gif", "a.webp", "a.npy", "a.pfm", "png", "a."] {
            assert!(!is_input_image(name), "{name}");
        }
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
            assert_eq!(s.at(c, 1, 1), 110.0);
            assert_eq!(s.at(c, 0, 1), 10.0);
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
        assert_eq!(load_image(&path).unwrap().at(2, 1, 1), 9.0);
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
        let mut rng = crate::testing::Rng::new(99);
        let path = dir.join("fuzz.img");
        for i in 0..crate::testing::fuzz_iters(600) {
            std::fs::write(&path, rng.mutate(&bases[i % bases.len()])).unwrap();
            if let Ok(img) = load_image(&path) {
                assert_eq!(Some(img.data.len() / 3), img.size.pixels());
            }
        }
    }

    #[test]
    fn real_middlebury_image() {
        let data = crate::testing::data_dir();
        let path = crate::testing::fixture(data, "middlebury/Motorcycle/im0.png").unwrap();
        let s = load_image(&path).unwrap();
        assert_eq!(s.size, Size::new(500, 741));
        assert!(s.data.iter().all(|&v| (0.0..=255.0).contains(&v)));
    }

    /// zlib-compressed `bytes` (what IDAT and iCCP hold).
    fn zlib(bytes: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
        z.write_all(bytes).unwrap();
        z.finish().unwrap()
    }

    /// A PNG made by hand: IHDR for `width` x `height` of `color_type` (0 gray,
    /// 2 RGB) at 8 bits, the `extra` chunks, one IDAT holding `idat`, IEND.
    fn crafted_png(
        width: u32,
        height: u32,
        color_type: u8,
        extra: &[(&[u8; 4], Vec<u8>)],
        idat: &[u8],
    ) -> Vec<u8> {
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let start = out.len();
            out.extend(kind);
            out.extend(data);
            let crc = crc32fast::hash(&out[start..]);
            out.extend(crc.to_be_bytes());
        }
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend(width.to_be_bytes());
        ihdr.extend(height.to_be_bytes());
        ihdr.extend([8, color_type, 0, 0, 0]);
        chunk(&mut png, b"IHDR", &ihdr);
        for (kind, data) in extra {
            chunk(&mut png, kind, data);
        }
        chunk(&mut png, b"IDAT", idat);
        chunk(&mut png, b"IEND", &[]);
        png
    }

    #[test]
    fn decompression_bomb_is_refused_from_its_header() {
        // 32768 x 32767 gray: 1 GiB decoded, 12.9 GB as 3 float planes. The IDAT holds only the first rows, so
        // a refusal that came from decoding would say so instead.
        let dir = TempDir::new("img-bomb");
        let path = dir.join("bomb.png");
        let rows = zlib(&vec![0u8; 4 * (32768 + 1)]);
        std::fs::write(&path, crafted_png(32768, 32767, 0, &[], &rows)).unwrap();
        let started = std::time::Instant::now();
        for result in [
            read_image_header(&path).map(|_| ()),
            load_image(&path).map(|_| ()),
        ] {
            let e = result.unwrap_err().to_string();
            assert!(
                e.contains("bomb.png") && e.contains("32768x32767") && e.contains("3 float planes"),
                "{e}"
            );
        }
        assert!(
            started.elapsed().as_secs_f64() < 1.0,
            "{:?}",
            started.elapsed()
        );
        // Sides past MAX_IMAGE_SIDE are refused by the decoder's limits.
        std::fs::write(&path, crafted_png(MAX_IMAGE_SIDE + 1, 1, 0, &[], &rows)).unwrap();
        let e = load_image(&path).unwrap_err().to_string();
        assert!(e.contains("bomb.png") && e.contains("limit"), "{e}");
    }

    #[test]
    fn header_gives_size_without_decoding() {
        // 8192 x 8192 RGB with one row of data: the header reads, decoding fails.
        let dir = TempDir::new("img-header");
        let path = dir.join("big.png");
        let row = zlib(&vec![0u8; 3 * 8192 + 1]);
        std::fs::write(&path, crafted_png(8192, 8192, 2, &[], &row)).unwrap();
        let header = read_image_header(&path).unwrap();
        assert_eq!(
            (header.size, header.color),
            (Size::new(8192, 8192), ColorType::Rgb8)
        );
        assert_eq!(header.working_bytes(), 8192 * 8192 * 15);
        let e = load_image(&path).unwrap_err().to_string();
        assert!(e.contains("big.png") && e.contains("cannot decode"), "{e}");
    }

    /// zlib data that inflates to `len` zeros, made a megabyte at a time.
    fn zlib_zeros(len: usize) -> Vec<u8> {
        use std::io::Write;
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
        let block = vec![0u8; 1 << 20];
        for _ in 0..len / block.len() {
            z.write_all(&block).unwrap();
        }
        z.finish().unwrap()
    }

    #[cfg(unix)]
    #[test]
    fn icc_profile_inflating_to_1_gib_is_refused_unallocated() {
        // The child half: load the crafted file within a 1 GiB address space,
        // where inflating the profile would abort the process.
        const CHILD: &str = "MCSTEREO_TEST_ICC_BOMB";
        if let Ok(path) = std::env::var(CHILD) {
            let e = load_image(&path).unwrap_err().to_string();
            assert!(e.contains("icc.png") && e.contains("ICC profile"), "{e}");
            let e = read_image_header(&path).unwrap_err().to_string();
            assert!(e.contains("ICC profile"), "{e}");
            return;
        }
        let dir = TempDir::new("img-icc");
        let path = dir.join("icc.png");
        let mut iccp = b"bomb\0\0".to_vec();
        iccp.extend(zlib_zeros(1 << 30));
        let pixels = zlib(&[0, 1, 2, 0, 3, 4]);
        std::fs::write(&path, crafted_png(2, 2, 0, &[(b"iCCP", iccp)], &pixels)).unwrap();
        let name = "io::image::tests::icc_profile_inflating_to_1_gib_is_refused_unallocated";
        let out = std::process::Command::new("sh")
            .args(["-c", "ulimit -v 1048576 && exec \"$0\" \"$@\""])
            .arg(std::env::current_exe().unwrap())
            .args(["--exact", name, "--test-threads=1"])
            .env(CHILD, &path)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("1 passed"),
            "{:?}\n{stdout}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        // A small profile is kept: the limits leave real ones alone.
        let mut iccp = b"ok\0\0".to_vec();
        iccp.extend(zlib(&[7u8; 3000]));
        std::fs::write(&path, crafted_png(2, 2, 0, &[(b"iCCP", iccp)], &pixels)).unwrap();
        assert_eq!(load_image(&path).unwrap().at(0, 1, 1), 4.0);
    }

    /// A palette of 49 bytes, as the image fuzz target wrote it: png 0.18.1
    /// panics on it (a slice of 3 from the 1 byte left over).
    #[test]
    fn a_palette_of_partial_triples_is_refused_not_a_panic() {
        let dir = TempDir::new("img-plte");
        let path = dir.join("plte.png");
        let plte: Vec<u8> = (0..49).collect();
        // 2x2, 8-bit palette indices 0..3.
        let pixels = zlib(&[0, 0, 1, 0, 2, 3]);
        std::fs::write(&path, crafted_png(2, 2, 3, &[(b"PLTE", plte)], &pixels)).unwrap();
        let e = load_image(&path).unwrap_err().to_string();
        assert!(
            e.contains("plte.png") && e.contains("palette (PLTE) is 49 bytes"),
            "{e}"
        );
        let whole: Vec<u8> = (0..48).collect();
        std::fs::write(&path, crafted_png(2, 2, 3, &[(b"PLTE", whole)], &pixels)).unwrap();
        assert_eq!(load_image(&path).unwrap().at(0, 1, 1), 9.0);
    }

    /// A profile that does not inflate (PIL and libpng ignore it) is ignored.
    #[test]
    fn a_corrupt_icc_profile_is_ignored() {
        let dir = TempDir::new("img-icc-corrupt");
        let pixels = zlib(&[0, 1, 2, 0, 3, 4]);
        let mut garbage = b"broken\0\0".to_vec();
        garbage.extend([0x78, 0x9c, 0xff, 0xff, 0x13, 0x37]);
        for (name, iccp) in [
            ("garbage.png", garbage),
            ("no-name.png", b"no name".to_vec()),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, crafted_png(2, 2, 0, &[(b"iCCP", iccp)], &pixels)).unwrap();
            let image = load_image(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((image.at(0, 0, 0), image.at(0, 1, 1)), (1.0, 4.0));
        }
    }

    /// An image of noise, so that every cut lands in entropy-coded data.
    fn noise(width: u32, height: u32) -> DynamicImage {
        let mut rng = crate::testing::Rng::new(7);
        let bytes = rng.mutate(&vec![0u8; (3 * width * height) as usize]);
        let mut img = ImageBuffer::from_fn(width, height, |x, y| {
            Rgb([(x * 7 + y * 3) as u8, (x * y) as u8, (x ^ y) as u8])
        });
        for (px, b) in img.pixels_mut().zip(bytes.chunks(3)) {
            px.0[0] = px.0[0].wrapping_add(b[0]);
        }
        DynamicImage::ImageRgb8(img)
    }

    #[test]
    fn truncated_jpeg_png_and_tiff_are_errors_naming_the_file() {
        let dir = TempDir::new("img-cut");
        let img = noise(96, 64);
        for (name, format) in [
            ("a.jpg", ::image::ImageFormat::Jpeg),
            ("a.png", ::image::ImageFormat::Png),
            ("a.tiff", ::image::ImageFormat::Tiff),
        ] {
            let path = dir.join(name);
            img.save_with_format(&path, format).unwrap();
            let whole = load_image(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(whole.size, Size::new(64, 96));
            let bytes = std::fs::read(&path).unwrap();
            for keep in [bytes.len() / 3, bytes.len() * 2 / 3] {
                let cut = dir.join(format!("cut-{keep}-{name}"));
                std::fs::write(&cut, &bytes[..keep]).unwrap();
                let e = load_image(&cut)
                    .map(|_| ())
                    .expect_err(&format!("{name} cut to {keep} bytes loaded"));
                assert!(
                    matches!(e, Error::Image { .. })
                        && e.to_string().contains(&format!("cut-{keep}-{name}")),
                    "{e}"
                );
            }
        }
    }

    /// libjpeg reads a JPEG with stray bytes between two header segments
    /// (with a warning), and so does PIL: the same pixels as without them.
    #[test]
    fn stray_bytes_between_jpeg_headers_are_passed_over() {
        let dir = TempDir::new("img-stray");
        let clean = dir.join("clean.jpg");
        noise(96, 64)
            .save_with_format(&clean, ImageFormat::Jpeg)
            .unwrap();
        let bytes = std::fs::read(&clean).unwrap();
        // The first segment after SOI (FF D8) ends at 4 + its length.
        assert_eq!(bytes[2], 0xFF);
        let end = 4 + usize::from(u16::from_be_bytes([bytes[4], bytes[5]]));
        let stray = dir.join("stray.jpg");
        let junk = [0x00, 0x13, 0x37, 0xFF, 0x00];
        std::fs::write(&stray, [&bytes[..end], &junk, &bytes[end..]].concat()).unwrap();
        let (a, b) = (load_image(&clean).unwrap(), load_image(&stray).unwrap());
        assert_eq!((a.size, a.data), (b.size, b.data));
    }

    /// A JPEG with an EXIF APP1 segment (after SOI) whose one IFD entry is
    /// the orientation tag (274) with `value`.
    fn jpeg_with_orientation(value: u8) -> Vec<u8> {
        let mut clean = Vec::new();
        noise(32, 16)
            .write_to(&mut std::io::Cursor::new(&mut clean), ImageFormat::Jpeg)
            .unwrap();
        let mut exif = b"Exif\0\0II\x2a\0\x08\0\0\0\x01\0".to_vec();
        exif.extend_from_slice(&[0x12, 0x01, 3, 0, 1, 0, 0, 0, value, 0, 0, 0, 0, 0, 0, 0]);
        let len = (exif.len() + 2) as u16;
        let app1 = [&[0xFF, 0xE1][..], &len.to_be_bytes(), &exif].concat();
        [&clean[..2], &app1, &clean[2..]].concat()
    }

    #[test]
    fn a_turned_jpeg_is_refused_naming_its_orientation() {
        let dir = TempDir::new("img-orientation");
        let upright = dir.join("o1.jpg");
        std::fs::write(&upright, jpeg_with_orientation(1)).unwrap();
        assert_eq!(load_image(&upright).unwrap().size, Size::new(16, 32));
        for value in [3, 6] {
            let path = dir.join(format!("o{value}.jpg"));
            std::fs::write(&path, jpeg_with_orientation(value)).unwrap();
            let e = load_image(&path).unwrap_err().to_string();
            assert!(
                e.contains("orientation") && e.contains(&format!("o{value}.jpg")),
                "{e}"
            );
            assert!(
                read_image_header(&path).is_err(),
                "the header alone is refused too"
            );
        }
    }

    #[cfg(unix)]
    #[test]
    fn fifos_and_devices_are_refused_without_blocking() {
        let dir = TempDir::new("img-fifo");
        let fifo = dir.join("left.png");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let e = load_image(&fifo).unwrap_err().to_string();
        assert!(e.contains("left.png: is a FIFO"), "{e}");
        let e = read_image_header("/dev/zero").unwrap_err().to_string();
        assert!(e.contains("/dev/zero: is a device"), "{e}");
    }
}
