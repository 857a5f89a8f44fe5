//! Checks of a PNG's chunks that its decoder needs done first.
//!
//! The ICC profile (`iCCP`): the png decoder drops it without a word both
//! when it inflates past the metadata limit and when it is corrupt. The two
//! are told apart here: a profile too large to keep would leave the colours'
//! meaning silently lost, so the image is refused; a corrupt one carries no
//! meaning to lose, and is ignored, as PIL and libpng ignore it.
//!
//! The palette (`PLTE`): png 0.18.1 panics on one whose length is not a
//! multiple of 3 (found by the image fuzz target), which the PNG standard
//! makes an error; it is refused before decoding.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use ::image::ImageDecoder;
use flate2::read::ZlibDecoder;

use super::image::MAX_METADATA_BYTES;
use crate::error::{Error, Result};

/// What the checks need of a PNG's chunks before its image data, from one
/// walk over their headers.
pub(crate) struct Chunks {
    /// The length of the first `PLTE` chunk.
    palette: Option<u32>,
    /// Whether the first `iCCP` chunk's profile inflates past the limit.
    profile_too_large: bool,
}

impl Chunks {
    /// Walks the chunks of the PNG in `reader` (from its start) up to its
    /// image data or its end, skipping over their contents but the ICC
    /// profile's.
    pub(crate) fn read(reader: &mut (impl Read + Seek)) -> std::io::Result<Chunks> {
        let mut chunks = Chunks {
            palette: None,
            profile_too_large: false,
        };
        let mut profile_seen = false;
        reader.seek(SeekFrom::Start(8))?;
        let mut head = [0u8; 8];
        while reader.read_exact(&mut head).is_ok() {
            let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
            let mut skip = i64::from(len);
            match &head[4..] {
                b"IDAT" | b"IEND" => break,
                b"PLTE" if chunks.palette.is_none() => chunks.palette = Some(len),
                b"iCCP" if !profile_seen => {
                    profile_seen = true;
                    chunks.profile_too_large = profile_is_too_large(reader, len)?;
                    skip = 0;
                }
                _ => {}
            }
            reader.seek(SeekFrom::Current(skip + 4))?;
        }
        Ok(chunks)
    }

    /// Refuses a PNG whose declared ICC profile the decoder dropped because
    /// it inflates past [`MAX_METADATA_BYTES`].
    pub(crate) fn check_icc_profile(
        &self,
        decoder: &mut impl ImageDecoder,
        path: &Path,
    ) -> Result<()> {
        let kept = decoder
            .icc_profile()
            .map_err(|e| Error::image(path, format!("cannot read the ICC profile: {e}")))?;
        if kept.is_none() && self.profile_too_large {
            return Err(Error::image(
                path,
                format!("its ICC profile (iCCP) inflates past the {MAX_METADATA_BYTES}-byte limit for metadata"),
            ));
        }
        Ok(())
    }

    /// Refuses a palette that is not whole RGB triples or holds more than 256.
    pub(crate) fn check_palette(&self, path: &Path) -> Result<()> {
        match self.palette {
            Some(len) if len % 3 != 0 || len > 3 * 256 => Err(Error::image(
                path,
                format!(
                    "its palette (PLTE) is {len} bytes, not whole RGB triples of at most 256 \
                     colours (the PNG standard's rule; the PNG decoder fails on it): re-save the image"
                ),
            )),
            _ => Ok(()),
        }
    }
}

/// Whether the `iCCP` chunk of `len` bytes at the reader, inflated, holds
/// more than the limit; a chunk that does not inflate is not too large. The
/// reader is left at the chunk's end.
fn profile_is_too_large(reader: &mut (impl Read + Seek), len: u32) -> std::io::Result<bool> {
    // The compressed bytes alone past the limit: the profile is too.
    if u64::from(len) > MAX_METADATA_BYTES {
        reader.seek(SeekFrom::Current(i64::from(len)))?;
        return Ok(true);
    }
    let mut chunk = Vec::new();
    reader.take(u64::from(len)).read_to_end(&mut chunk)?;
    // Past the end of a cut file: the walk ends at the next header.
    reader.seek(SeekFrom::Current(i64::from(len) - chunk.len() as i64))?;
    // Profile name, NUL, compression method, then the zlib stream.
    let Some(name_end) = chunk.iter().position(|&b| b == 0) else {
        return Ok(false);
    };
    let stream = chunk.get(name_end + 2..).unwrap_or_default();
    // A corrupt stream stops early, keeping what it inflated until then.
    let mut inflated = Vec::new();
    let _ = ZlibDecoder::new(stream)
        .take(MAX_METADATA_BYTES + 1)
        .read_to_end(&mut inflated);
    Ok(inflated.len() as u64 > MAX_METADATA_BYTES)
}
