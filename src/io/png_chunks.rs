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

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use ::image::ImageDecoder;
use flate2::read::ZlibDecoder;

use super::image::MAX_METADATA_BYTES;
use crate::bounded_read;
use crate::error::{Error, Result};

/// Refuses a PNG whose declared ICC profile the decoder dropped because it
/// inflates past [`MAX_METADATA_BYTES`].
pub(crate) fn check_icc_profile(decoder: &mut impl ImageDecoder, path: &Path) -> Result<()> {
    let kept = decoder
        .icc_profile()
        .map_err(|e| Error::image(path, format!("cannot read the ICC profile: {e}")))?;
    if kept.is_none() && profile_is_too_large(path)? {
        return Err(Error::image(
            path,
            format!("its ICC profile (iCCP) inflates past the {MAX_METADATA_BYTES}-byte limit for metadata"),
        ));
    }
    Ok(())
}

/// Refuses a palette that is not whole RGB triples or holds more than 256.
pub(crate) fn check_palette(path: &Path) -> Result<()> {
    let (mut file, _) = bounded_read::open_regular_file(path)?;
    let found = find_chunk(&mut file, b"PLTE").map_err(|e| Error::io(path, e))?;
    match found {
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

/// Whether the file's `iCCP` chunk (before its image data), inflated, holds
/// more than the limit; a chunk that does not inflate is not too large.
fn profile_is_too_large(path: &Path) -> Result<bool> {
    let (mut file, _) = bounded_read::open_regular_file(path)?;
    let Some(len) = find_chunk(&mut file, b"iCCP").map_err(|e| Error::io(path, e))? else {
        return Ok(false);
    };
    // The compressed bytes alone past the limit: the profile is too.
    if u64::from(len) > MAX_METADATA_BYTES {
        return Ok(true);
    }
    let mut chunk = Vec::new();
    (&mut file)
        .take(u64::from(len))
        .read_to_end(&mut chunk)
        .map_err(|e| Error::io(path, e))?;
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

/// Moves `file` to the data of its first `kind` chunk and gives its length,
/// from the chunk headers alone (length, type), skipping over the contents;
/// `None` when image data or the end comes first.
fn find_chunk(file: &mut File, kind: &[u8; 4]) -> std::io::Result<Option<u32>> {
    file.seek(SeekFrom::Start(8))?;
    let mut head = [0u8; 8];
    loop {
        if file.read_exact(&mut head).is_err() {
            return Ok(None);
        }
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
        match &head[4..] {
            found if found == kind => return Ok(Some(len)),
            b"IDAT" | b"IEND" => return Ok(None),
            _ => file.seek(SeekFrom::Current(i64::from(len) + 4))?,
        };
    }
}
