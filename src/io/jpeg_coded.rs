//! A lower bound on the coded data a Huffman JPEG of its declared size must
//! hold, checked before decoding. Every 8x8 block of every component has its
//! DC coefficient coded in some scan, with a Huffman code of at least one bit,
//! so a file needs at least one bit per block. A file far shorter than that is
//! cut or corrupt; lenient decoding would allocate and fill the whole
//! declared size with grey (fuzz/crashes/image/slow-unit-1f7b6b...: 1.6 KB
//! declaring 10008x12304).

/// Why `bytes` cannot be a whole JPEG of the size its frame header declares,
/// or `None` when it may be (or when it is not a Huffman JPEG this can judge:
/// the decoder then says what it says).
pub(crate) fn too_short_for_its_size(bytes: &[u8]) -> Option<String> {
    let layout = Layout::read(bytes)?;
    let needed = layout.frame.blocks().div_ceil(8);
    (layout.coded_bytes < needed).then(|| {
        format!(
            "the JPEG holds {} bytes of coded data, too few for {}x{} pixels (at least {needed}: \
             one bit per 8x8 block); the file is cut or corrupt",
            layout.coded_bytes, layout.frame.width, layout.frame.height
        )
    })
}

/// What the frame header (SOF) declares.
#[derive(Debug, PartialEq)]
struct Frame {
    width: u64,
    height: u64,
    /// Horizontal and vertical sampling factors per component.
    sampling: Vec<(u64, u64)>,
}

impl Frame {
    /// The 8x8 blocks of every component, without the MCU padding of
    /// interleaved scans, so the count is a lower bound.
    fn blocks(&self) -> u64 {
        let h_max = self.sampling.iter().map(|s| s.0).max().unwrap_or(1);
        let v_max = self.sampling.iter().map(|s| s.1).max().unwrap_or(1);
        self.sampling
            .iter()
            .map(|&(h, v)| {
                let w = (self.width * h).div_ceil(h_max);
                let ht = (self.height * v).div_ceil(v_max);
                w.div_ceil(8) * ht.div_ceil(8)
            })
            .sum()
    }
}

/// The frame and the bytes of entropy-coded data after every scan header.
struct Layout {
    frame: Frame,
    coded_bytes: u64,
}

impl Layout {
    /// `None` for what this check leaves to the decoder: no SOI, a frame that
    /// is not Huffman-coded (arithmetic coding packs blocks below one bit),
    /// a height given later by a DNL marker, or headers it cannot walk.
    fn read(bytes: &[u8]) -> Option<Layout> {
        if !bytes.starts_with(&[0xFF, 0xD8]) {
            return None;
        }
        let (mut at, mut frame, mut coded_bytes) = (2, None, 0u64);
        // The walk ends at the end-of-image marker or at the file's end.
        while let Some((marker, body)) = segment(bytes, at) {
            at = body.end;
            match marker {
                0xC0..=0xC2 => frame = Some(read_frame(&bytes[body.clone()])?),
                0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => return None,
                0xDA => {
                    let data = entropy_coded_len(&bytes[at..]);
                    coded_bytes += data as u64;
                    at += data;
                }
                0xD9 => break,
                _ => {}
            }
        }
        let frame = frame.filter(|f| f.height > 0)?;
        Some(Layout { frame, coded_bytes })
    }
}

/// The next marker from `at` and the range of its segment's body; markers
/// without a body (RSTn, SOI, EOI, TEM) have an empty one. Stray bytes before
/// a marker (FF 00 among them) and fill bytes are passed over, as libjpeg
/// and the lenient decoder pass over them.
fn segment(bytes: &[u8], mut at: usize) -> Option<(u8, std::ops::Range<usize>)> {
    loop {
        at += bytes.get(at..)?.iter().position(|&b| b == 0xFF)?;
        while bytes.get(at + 1) == Some(&0xFF) {
            at += 1;
        }
        match bytes.get(at + 1)? {
            0x00 => at += 2,
            _ => break,
        }
    }
    let marker = *bytes.get(at + 1)?;
    if matches!(marker, 0x01 | 0xD0..=0xD9) {
        return Some((marker, at + 2..at + 2));
    }
    let len = u16::from_be_bytes([*bytes.get(at + 2)?, *bytes.get(at + 3)?]) as usize;
    let body = at + 4..(at + 2).checked_add(len)?;
    (len >= 2 && body.end <= bytes.len()).then_some((marker, body))
}

/// Sizes and sampling factors from an SOF body.
fn read_frame(body: &[u8]) -> Option<Frame> {
    let height = u16::from_be_bytes([*body.get(1)?, *body.get(2)?]) as u64;
    let width = u16::from_be_bytes([*body.get(3)?, *body.get(4)?]) as u64;
    let count = *body.get(5)? as usize;
    let sampling = (0..count)
        .map(|i| {
            let factors = *body.get(6 + 3 * i + 1)?;
            let (h, v) = (u64::from(factors >> 4), u64::from(factors & 15));
            (h > 0 && v > 0).then_some((h, v))
        })
        .collect::<Option<Vec<_>>>()?;
    (!sampling.is_empty()).then_some(Frame {
        width,
        height,
        sampling,
    })
}

/// How many bytes of entropy-coded data start `data`: up to the first marker
/// that is neither a stuffed zero (FF 00) nor a restart (FF D0..D7).
fn entropy_coded_len(data: &[u8]) -> usize {
    let mut i = 0;
    while i + 1 < data.len() {
        if data[i] == 0xFF && !matches!(data[i + 1], 0x00 | 0xD0..=0xD7 | 0xFF) {
            return i;
        }
        i += 1;
    }
    data.len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::image::codecs::jpeg::JpegEncoder;
    use ::image::{ExtendedColorType, ImageEncoder};

    fn jpeg(width: u32, height: u32, pixel: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
        let rgb: Vec<u8> = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .flat_map(|(x, y)| pixel(x, y))
            .collect();
        let mut out = Vec::new();
        JpegEncoder::new_with_quality(&mut out, 90)
            .write_image(&rgb, width, height, ExtendedColorType::Rgb8)
            .expect("the encoder writes the JPEG");
        out
    }

    /// The file with its baseline frame header claiming `width` x `height`.
    fn claiming(mut file: Vec<u8>, width: u16, height: u16) -> Vec<u8> {
        let sof = file
            .windows(2)
            .position(|w| w == [0xFF, 0xC0])
            .expect("a baseline frame header");
        file[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
        file[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
        file
    }

    #[test]
    fn whole_jpegs_pass_even_when_they_compress_to_almost_nothing() {
        let noise = jpeg(67, 45, |x, y| {
            [(x * 37 + y * 11) as u8, (x ^ y) as u8, (y * 7) as u8]
        });
        assert_eq!(too_short_for_its_size(&noise), None);
        // One flat colour: the least coded data per block an encoder writes.
        let flat = jpeg(2048, 1536, |_, _| [0, 0, 0]);
        assert_eq!(too_short_for_its_size(&flat), None);
    }

    #[test]
    fn a_file_far_too_short_for_its_declared_size_is_refused() {
        let small = jpeg(64, 48, |x, y| [x as u8, y as u8, 0]);
        let why = too_short_for_its_size(&claiming(small, 10008, 12304)).expect("refused");
        assert!(why.contains("too few for 10008x12304 pixels"), "{why}");
        assert!(why.contains("cut or corrupt"), "{why}");
    }

    /// `bytes` with two stray bytes, FF 00 among them, before its first scan.
    fn with_stray_bytes(file: &[u8]) -> Vec<u8> {
        let sos = file
            .windows(2)
            .position(|w| w == [0xFF, 0xDA])
            .expect("a scan");
        [&file[..sos], b"\x32\xFF\x00", &file[sos..]].concat()
    }

    /// libjpeg passes over stray bytes between segments, and so does the walk:
    /// a whole file with them passes, a relabelled one is still refused.
    #[test]
    fn stray_bytes_between_segments_are_passed_over() {
        let small = jpeg(64, 48, |x, y| [x as u8, y as u8, 0]);
        assert_eq!(too_short_for_its_size(&with_stray_bytes(&small)), None);
        let big = with_stray_bytes(&claiming(small, 10008, 12304));
        assert!(too_short_for_its_size(&big).is_some());
    }

    /// The image fuzz target's finding, as committed.
    #[test]
    fn the_fuzzers_slow_unit_is_refused() {
        let file = include_bytes!(
            "../../fuzz/crashes/image/slow-unit-1f7b6bf07a4fc89101c9ecd076604f2f90dd4463"
        );
        let why = too_short_for_its_size(file).expect("refused");
        assert!(why.contains("too few for 10008x12304 pixels"), "{why}");
    }

    #[test]
    fn what_it_cannot_judge_is_left_to_the_decoder() {
        let small = jpeg(64, 48, |x, y| [x as u8, y as u8, 0]);
        // A height from a later DNL marker.
        assert_eq!(
            too_short_for_its_size(&claiming(small.clone(), 64, 0)),
            None
        );
        // Not a JPEG, or one cut inside its headers.
        assert_eq!(too_short_for_its_size(b"\x89PNG\r\n"), None);
        assert_eq!(too_short_for_its_size(&small[..20]), None);
    }
}
