//! What the image crate's TIFF path needs settled before it is handed a file:
//! BigTIFF, which its format guess does not recognise though its TIFF decoder
//! reads it, and the layouts its decoder is known to mishandle.

use std::io::{BufReader, Read, Seek};
use std::path::Path;

use ::image::DynamicImage;
use ::tiff::decoder::{ChunkType, Decoder, Limits};
use ::tiff::tags::{PlanarConfiguration, Tag};

use super::image::MAX_METADATA_BYTES;
use crate::error::{Error, Result};

/// The first bytes of a BigTIFF file, little- and big-endian (version 43
/// where classic TIFF has 42).
const BIGTIFF_MAGIC: [[u8; 4]; 2] = [*b"II\x2b\x00", *b"MM\x00\x2b"];

/// Whether `reader` starts with a BigTIFF header.
pub(crate) fn is_bigtiff(reader: &mut (impl Read + Seek)) -> std::io::Result<bool> {
    reader.rewind()?;
    let mut head = [0u8; 4];
    let read = reader.take(4).read(&mut head)?;
    Ok(read == 4 && BIGTIFF_MAGIC.contains(&head))
}

/// What the checks need of a TIFF's first IFD, read once per load.
pub(crate) struct Ifd {
    /// Whether it holds tiles with separate colour planes, or why its
    /// header could not be read.
    tiled_planes: std::result::Result<bool, String>,
    /// Whether its extra sample is associated alpha, or why not known.
    associated_alpha: std::result::Result<bool, String>,
    /// What it holds that the decoder cannot read, in words a user can act on.
    unsupported: Option<String>,
}

impl Ifd {
    /// Reads the first IFD of the TIFF in `reader` (from its start), its
    /// values up to [`MAX_METADATA_BYTES`].
    pub(crate) fn read(reader: &mut (impl Read + Seek)) -> Ifd {
        let header_error = |e| format!("cannot read the Tiff header: {e}");
        let mut limits = Limits::default();
        limits.ifd_value_size = MAX_METADATA_BYTES as usize;
        let decoder = reader
            .rewind()
            .map_err(::tiff::TiffError::from)
            .and_then(|()| Decoder::new(BufReader::new(reader)));
        let mut decoder = match decoder {
            Ok(decoder) => decoder.with_limits(limits),
            Err(e) => {
                let e = header_error(e);
                return Ifd {
                    tiled_planes: Err(e.clone()),
                    associated_alpha: Err(e),
                    unsupported: None,
                };
            }
        };
        let planar = decoder.find_tag_unsigned::<u16>(Tag::PlanarConfiguration);
        let tiled = decoder.get_chunk_type() == ChunkType::Tile;
        let tiled_planes = planar
            .map(|p| tiled && p == Some(PlanarConfiguration::Planar.to_u16()))
            .map_err(header_error);
        let extra = decoder.find_tag_unsigned_vec::<u16>(Tag::ExtraSamples);
        let associated_alpha = extra
            .map(|e| e.is_some_and(|e| e.first() == Some(&1)))
            .map_err(header_error);
        Ifd {
            tiled_planes,
            associated_alpha,
            unsupported: unsupported(&mut decoder),
        }
    }

    /// Refuses the TIFF layouts that the decoder panics on instead of
    /// decoding or refusing: tiles with separate colour planes
    /// (image-tiff#403, open in tiff 0.11.3: an assertion on the tile
    /// buffer's length). Strips with separate planes decode.
    pub(crate) fn check_layout(&self, path: &Path) -> Result<()> {
        match &self.tiled_planes {
            Err(e) => Err(Error::image(path, e.clone())),
            Ok(true) => Err(Error::image(
                path,
                "a tiled TIFF with separate colour planes (PlanarConfiguration 2) is not \
                 supported: the TIFF decoder fails on it (image-tiff#403); rewrite it with \
                 contiguous planes or in strips (e.g. `tiffcp -p contig -s IN OUT`)",
            )),
            Ok(false) => Ok(()),
        }
    }

    /// Whether the TIFF's extra sample is associated (premultiplied) alpha
    /// (`ExtraSamples` 1), whose colour the decoder leaves multiplied by it.
    pub(crate) fn has_associated_alpha(&self, path: &Path) -> Result<bool> {
        self.associated_alpha
            .clone()
            .map_err(|e| Error::image(path, e))
    }

    /// What a TIFF the decoder refused holds that it cannot read; `None`
    /// when the tags show nothing unsupported (the decoder's own message
    /// then stands).
    pub(crate) fn unsupported(&self) -> Option<String> {
        self.unsupported.clone()
    }
}

/// Divides associated alpha out of RGBA colour as PIL does (`unpackRGBa`):
/// c * max / a, clipped, and 0 where a is 0; 16-bit samples the same way
/// against 65535 (PIL keeps only their high bytes).
pub(crate) fn unpremultiply(image: &mut DynamicImage) {
    fn divide<T: Copy + Into<u32> + TryFrom<u32>>(samples: &mut [T], max: u32) {
        for px in samples.chunks_exact_mut(4) {
            let a: u32 = px[3].into();
            for c in &mut px[..3] {
                let v = ((*c).into() * max).checked_div(a).map_or(0, |v| v.min(max));
                *c = T::try_from(v).unwrap_or(*c);
            }
        }
    }
    match image {
        DynamicImage::ImageRgba8(b) => divide(b, 255),
        DynamicImage::ImageRgba16(b) => divide(b, 65535),
        _ => {}
    }
}

/// What the first IFD's tags name that the decoder cannot read, in words a
/// user can act on; `None` when they show nothing unsupported.
fn unsupported<R: Read + Seek>(decoder: &mut Decoder<R>) -> Option<String> {
    let mut tag = |t| decoder.find_tag_unsigned_vec::<u32>(t).ok().flatten();
    let photometric = tag(Tag::PhotometricInterpretation).and_then(|v| v.first().copied());
    let bits = tag(Tag::BitsPerSample).unwrap_or_default();
    let format = tag(Tag::SampleFormat).and_then(|v| v.first().copied());
    let compression = tag(Tag::Compression).and_then(|v| v.first().copied());
    const TO_RGB: &str =
        "convert it to 8- or 16-bit RGB or gray (e.g. `magick IN -type TrueColor OUT.png`)";
    let colour = match photometric {
        Some(3) => Some("palette (indexed-colour) TIFFs"),
        Some(6) => Some("YCbCr TIFFs (as JPEG-in-TIFF writes them)"),
        Some(8..=10) => Some("CIELab TIFFs"),
        _ => None,
    };
    if let Some(colour) = colour {
        return Some(format!("{colour} are not supported; {TO_RGB}"));
    }
    if let Some(&b) = bits.iter().find(|&&b| ![1, 8, 16, 32].contains(&b)) {
        return Some(format!(
            "{b}-bit TIFF samples are not supported; convert to 8 or 16 bits"
        ));
    }
    if format == Some(2) {
        return Some(format!(
            "signed-integer TIFF samples are not supported; {TO_RGB}"
        ));
    }
    let method = match compression? {
        2 => "CCITT Huffman (RLE)",
        3 => "CCITT Group 3 fax",
        6 => "old-style JPEG",
        34925 => "LZMA",
        50001 => "WebP",
        _ => return None,
    };
    Some(format!(
        "its {method} compression is not supported; rewrite it uncompressed or with LZW or \
         Deflate (e.g. `tiffcp -c lzw IN OUT`)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image::load_image;
    use crate::testing::TempDir;

    const SIDE: u32 = 24;
    const TILE: u32 = 16;
    const SHORT: u16 = 3;
    const LONG: u16 = 4;

    /// A 24x24 8-bit RGB TIFF, uncompressed, in one strip or in 16x16 tiles
    /// (the right and bottom ones partly padding), colour planes together (1)
    /// or separate (2); `big` writes BigTIFF. Pixel (x, y) is (x, y, x + y).
    struct Layout {
        tiled: bool,
        planar: u16,
        big: bool,
        /// A fourth sample, associated (premultiplied) alpha; planes together.
        alpha: bool,
    }

    /// The plainest layout: one strip, colour planes together.
    const CHUNKY_STRIPS: Layout = Layout {
        tiled: false,
        planar: 1,
        big: false,
        alpha: false,
    };

    /// Pixel (x, y) is (x, y, x + y), with alpha 0 on every fifth diagonal and
    /// 64 + 8x elsewhere.
    fn pixel(x: u32, y: u32, c: u32) -> u8 {
        let alpha = if (x + y).is_multiple_of(5) {
            0
        } else {
            64 + 8 * x
        };
        [x, y, x + y, alpha][c as usize] as u8
    }

    /// A sample as stored: colour multiplied by alpha where there is one.
    fn stored(x: u32, y: u32, c: u32, premultiplied: bool) -> u8 {
        match premultiplied && c < 3 {
            true => (u32::from(pixel(x, y, c)) * u32::from(pixel(x, y, 3)) / 255) as u8,
            false => pixel(x, y, c),
        }
    }

    /// The samples of a `side`-wide square chunk at (x0, y0) for `planes`,
    /// padding past the image's edge as zeros.
    fn chunk(x0: u32, y0: u32, side: u32, planes: &[u32]) -> Vec<u8> {
        let premultiplied = planes.contains(&3);
        let at = move |x: u32, y: u32, c: u32| {
            if x < SIDE && y < SIDE {
                stored(x, y, c, premultiplied)
            } else {
                0
            }
        };
        (0..side * side)
            .flat_map(|i| {
                planes
                    .iter()
                    .map(move |&c| at(x0 + i % side, y0 + i / side, c))
            })
            .collect()
    }

    /// The chunks in file order: per plane when planes are separate, then
    /// tiles row by row.
    fn chunks(layout: &Layout) -> Vec<Vec<u8>> {
        let planes: Vec<Vec<u32>> = match (layout.planar, layout.alpha) {
            (2, _) => vec![vec![0], vec![1], vec![2]],
            (_, true) => vec![vec![0, 1, 2, 3]],
            _ => vec![vec![0, 1, 2]],
        };
        let origins: Vec<(u32, u32)> = match layout.tiled {
            true => [0, TILE]
                .iter()
                .flat_map(|&y| [(0, y), (TILE, y)])
                .collect(),
            false => vec![(0, 0)],
        };
        let side = if layout.tiled { TILE } else { SIDE };
        planes
            .iter()
            .flat_map(|p| origins.iter().map(move |&(x, y)| chunk(x, y, side, p)))
            .collect()
    }

    fn write_tiff(layout: &Layout) -> Vec<u8> {
        write_tiff_with(layout, &[])
    }

    /// [`write_tiff`] with `extra_entries` (tag, type, values) in its IFD, in
    /// place of its own entries of the same tags.
    fn write_tiff_with(layout: &Layout, extra_entries: &[(u16, u16, Vec<u64>)]) -> Vec<u8> {
        let (word, header_len) = if layout.big { (8, 16) } else { (4, 8) };
        let chunks = chunks(layout);
        let chunk_len = chunks[0].len() as u64;
        let offsets: Vec<u64> = (0..chunks.len() as u64)
            .map(|i| header_len + i * chunk_len)
            .collect();
        let (offset_tag, count_tag) = if layout.tiled { (324, 325) } else { (273, 279) };
        let samples = if layout.alpha { 4 } else { 3 };
        let mut entries: Vec<(u16, u16, Vec<u64>)> = vec![
            (256, SHORT, vec![SIDE.into()]),
            (257, SHORT, vec![SIDE.into()]),
            (258, SHORT, vec![8; samples]),
            (259, SHORT, vec![1]),
            (262, SHORT, vec![2]),
            (offset_tag, LONG, offsets),
            (277, SHORT, vec![samples as u64]),
            (count_tag, LONG, vec![chunk_len; chunks.len()]),
            (284, SHORT, vec![layout.planar.into()]),
        ];
        if layout.tiled {
            entries.extend([
                (322, SHORT, vec![TILE.into()]),
                (323, SHORT, vec![TILE.into()]),
            ]);
        } else {
            entries.push((278, SHORT, vec![SIDE.into()]));
        }
        if layout.alpha {
            entries.push((338, SHORT, vec![1])); // ExtraSamples: associated alpha
        }
        entries.retain(|e| extra_entries.iter().all(|x| x.0 != e.0));
        entries.extend_from_slice(extra_entries);
        entries.sort_by_key(|e| e.0);

        let mut out = Vec::new();
        let put =
            |out: &mut Vec<u8>, v: u64, n: usize| out.extend_from_slice(&v.to_le_bytes()[..n]);
        if layout.big {
            out.extend_from_slice(&BIGTIFF_MAGIC[0]);
            put(&mut out, 8, 2);
            put(&mut out, 0, 2);
        } else {
            out.extend_from_slice(b"II\x2a\x00");
        }
        let data_end = header_len + chunk_len * chunks.len() as u64;
        // Values too long for their entry go between the pixel data and the IFD.
        let mut extra = Vec::new();
        let mut fields = Vec::new();
        for (tag, kind, values) in &entries {
            let size = if *kind == SHORT { 2 } else { 4 };
            let mut bytes = Vec::new();
            values.iter().for_each(|&v| put(&mut bytes, v, size));
            if bytes.len() > word {
                let at = data_end + extra.len() as u64;
                extra.extend_from_slice(&bytes);
                bytes = at.to_le_bytes()[..word].to_vec();
            }
            bytes.resize(word, 0);
            fields.push((*tag, *kind, values.len() as u64, bytes));
        }
        let ifd_at = data_end + extra.len() as u64;
        put(&mut out, ifd_at, word);
        chunks.iter().for_each(|c| out.extend_from_slice(c));
        out.extend_from_slice(&extra);
        put(
            &mut out,
            fields.len() as u64,
            if layout.big { 8 } else { 2 },
        );
        for (tag, kind, count, bytes) in fields {
            put(&mut out, tag.into(), 2);
            put(&mut out, kind.into(), 2);
            put(&mut out, count, word);
            out.extend_from_slice(&bytes);
        }
        put(&mut out, 0, word); // no next IFD
        out
    }

    fn load(layout: Layout, name: &str) -> Result<crate::io::image::StereoImage> {
        let dir = TempDir::new("tiff-layout");
        let path = dir.join(name);
        std::fs::write(&path, write_tiff(&layout)).unwrap();
        load_image(&path)
    }

    fn assert_pixels(image: &crate::io::image::StereoImage) {
        for (c, y, x) in [
            (0, 3, 5),
            (1, 3, 5),
            (2, 15, 15),
            (0, 23, 17),
            (1, 20, 3),
            (2, 23, 23),
        ] {
            assert_eq!(
                image.at(c, y, x),
                f32::from(pixel(x as u32, y as u32, c as u32)),
                "({c}, {y}, {x})"
            );
        }
    }

    #[test]
    fn tiles_with_separate_planes_are_refused_naming_the_upstream_bug() {
        let layout = Layout {
            tiled: true,
            planar: 2,
            big: false,
            alpha: false,
        };
        let err = load(layout, "tiled-planar.tif").unwrap_err().to_string();
        assert!(
            err.contains("tiled-planar.tif") && err.contains("image-tiff#403"),
            "{err}"
        );
    }

    #[test]
    fn strips_with_separate_planes_and_tiles_with_contiguous_planes_decode() {
        assert_pixels(
            &load(
                Layout {
                    tiled: false,
                    planar: 2,
                    big: false,
                    alpha: false,
                },
                "s.tif",
            )
            .unwrap(),
        );
        assert_pixels(
            &load(
                Layout {
                    tiled: true,
                    planar: 1,
                    big: false,
                    alpha: false,
                },
                "t.tif",
            )
            .unwrap(),
        );
    }

    #[test]
    fn bigtiff_decodes() {
        let image = load(
            Layout {
                tiled: false,
                planar: 1,
                big: true,
                alpha: false,
            },
            "big.tif",
        )
        .unwrap();
        assert_pixels(&image);
        let err = load(
            Layout {
                tiled: true,
                planar: 2,
                big: true,
                alpha: false,
            },
            "big-tp.tif",
        )
        .unwrap_err();
        assert!(err.to_string().contains("image-tiff#403"), "{err}");
    }

    #[test]
    fn a_turned_tiff_is_refused_naming_its_orientation() {
        let layout = CHUNKY_STRIPS;
        let dir = TempDir::new("tiff-orientation");
        for (value, loads) in [(1, true), (6, false), (8, false)] {
            let path = dir.join(format!("o{value}.tif"));
            std::fs::write(
                &path,
                write_tiff_with(&layout, &[(274, SHORT, vec![value])]),
            )
            .unwrap();
            match load_image(&path) {
                Ok(image) => {
                    assert!(loads, "orientation {value} loaded");
                    assert_pixels(&image);
                }
                Err(e) => assert!(!loads && e.to_string().contains("orientation"), "{e}"),
            }
        }
    }

    #[test]
    fn what_the_decoder_cannot_read_is_named_with_what_to_do() {
        let layout = CHUNKY_STRIPS;
        let dir = TempDir::new("tiff-unsupported");
        let cases: [(u16, Vec<u64>, &str); 5] = [
            (
                262,
                vec![3],
                "palette (indexed-colour) TIFFs are not supported; convert it",
            ),
            (262, vec![8], "CIELab TIFFs are not supported"),
            (
                258,
                vec![4; 3],
                "4-bit TIFF samples are not supported; convert to 8 or 16 bits",
            ),
            (
                339,
                vec![2; 3],
                "signed-integer TIFF samples are not supported",
            ),
            (
                259,
                vec![34925],
                "its LZMA compression is not supported; rewrite it",
            ),
        ];
        for (n, (tag, values, expected)) in cases.into_iter().enumerate() {
            let path = dir.join(format!("u{n}.tif"));
            std::fs::write(&path, write_tiff_with(&layout, &[(tag, SHORT, values)])).unwrap();
            let e = load_image(&path).unwrap_err().to_string();
            assert!(
                e.contains(expected) && e.contains(&format!("u{n}.tif")),
                "{e}"
            );
        }
    }

    /// Associated alpha is divided out as PIL does (`unpackRGBa`: c * 255 / a,
    /// clipped, 0 where a is 0), so the colour is the one PIL shows.
    #[test]
    fn premultiplied_alpha_is_divided_out_as_pil_does() {
        let layout = Layout {
            alpha: true,
            ..CHUNKY_STRIPS
        };
        let image = load(layout, "rgba.tif").unwrap();
        for (y, x) in [(3, 5), (4, 1), (23, 17), (20, 3), (0, 0)] {
            let a = u32::from(pixel(x, y, 3));
            for c in 0..3 {
                let s = u32::from(stored(x, y, c, true));
                let pil = match a {
                    0 => 0,
                    a => (s * 255 / a).min(255),
                };
                let at = image.at(c as usize, y as usize, x as usize);
                assert_eq!(at, pil as f32, "({c}, {y}, {x})");
            }
        }
    }
}
