//! Reading and writing the files a stereo run touches: input images, float
//! maps (disparity, depth, confidence as PFM, PNG or NumPy `.npy`, picked by
//! [`MapFormat::from_path`]), ground-truth masks and colour-mapped previews.
//!
//! Every writer goes through [`write_atomic`] (from the leaf module
//! `atomic`), so an interrupted run leaves either the old file or the
//! complete new one, never a truncated one.
//! Every reader returns a typed [`Error`] naming the file on malformed input.

#[cfg(feature = "bag")]
pub mod bag;
mod bmp_header;
pub mod colormap;
mod format;
mod ground_truth;
pub mod image;
mod jpeg_coded;
mod map;
pub mod npy;
pub mod pairing;
pub mod pfm;
pub mod png;
mod png_chunks;
mod samples;
mod size;
mod tiff_layout;

pub use self::image::{
    decode_image, decode_image_header, is_input_image, load_image, read_image_header, ImageHeader,
    StereoImage,
};
pub(crate) use crate::bounded_read::check_len;
pub use crate::bounded_read::{
    check_regular_file, read_bytes, read_text, MAX_DATA_FILE_BYTES, MAX_IMAGE_FILE_BYTES,
    MAX_TEXT_BYTES,
};
pub use colormap::{colorize, write_colormap_png, Colormap};
pub use format::{decode_disparity, read_disparity, read_map, write_map, MapFormat};
pub use ground_truth::read_nocc_mask;
pub use map::{FloatMap, MapKind};
pub use npy::{
    decode_npy_f32, decode_npy_i64, decode_npy_map, encode_npy_map, read_npy_f32, read_npy_i64,
    read_npy_map, write_npy_f32, write_npy_map,
};
pub use pfm::{decode_pfm, read_pfm, write_pfm};
pub use png::{
    decode_kitti_png, encode_kitti_png, read_kitti_png, write_depth_png, write_kitti_png,
    write_png16, write_png8, write_rgb_png,
};
pub use samples::{ChannelOrder, Sample};
pub use size::Size;

use std::io::{self, Write};
use std::path::Path;

pub use crate::atomic::{in_place, write_atomic};
use crate::error::{Error, Result};

/// Maps an I/O error inside a `write_atomic` closure to an error naming `path`.
pub(crate) fn io_err(path: &Path) -> impl Fn(io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

/// Writes all of `bytes`, naming `path` on failure.
pub(crate) fn write_all(w: &mut impl Write, bytes: &[u8], path: &Path) -> Result<()> {
    w.write_all(bytes).map_err(io_err(path))
}
