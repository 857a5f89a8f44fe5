//! Reading and writing the files a stereo run touches: input images, float
//! maps (disparity, depth, confidence as PFM, PNG or NumPy `.npy`, picked by
//! [`MapFormat::from_path`]), ground-truth masks and colour-mapped previews.
//!
//! Every writer goes through [`write_atomic`], so an interrupted run leaves
//! either the old file or the complete new one, never a truncated one.
//! Every reader returns a typed [`Error`] naming the file on malformed input.

mod bmp_header;
pub mod colormap;
mod format;
mod ground_truth;
pub mod image;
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
pub use crate::bounded_read::{
    check_len, check_regular_file, read_bytes, read_stream, read_text, MAX_DATA_FILE_BYTES,
    MAX_IMAGE_FILE_BYTES, MAX_TEXT_BYTES,
};
pub use colormap::{colorize, write_colormap_png, Colormap};
pub use format::{decode_disparity, read_disparity, read_map, write_map, MapFormat};
pub use ground_truth::read_nocc_mask;
pub use map::{FloatMap, MapKind};
pub use npy::{
    decode_npy_f32, decode_npy_i64, decode_npy_map, read_npy_f32, read_npy_i64, read_npy_map,
    write_npy_f32, write_npy_map,
};
pub use pfm::{decode_pfm, read_pfm, write_pfm};
pub use png::{
    decode_kitti_png, read_kitti_png, write_depth_png, write_kitti_png, write_png16, write_png8,
};
pub use samples::{ChannelOrder, Sample};
pub use size::Size;

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Distinguishes temp files of concurrent writers within one process (the pid
/// alone only separates processes).
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `path` atomically: `write` fills a temporary file in the same folder
/// (`.{name}.tmp-{pid}-{n}`, the name cut to 200 bytes to fit NAME_MAX), which
/// is flushed, synced and renamed over `path`.
/// On any error (or a panic in `write`) the temporary file is removed and
/// `path` is left untouched.
///
/// A missing output folder, or one that cannot be written, is reported as
/// [`Error::Io`] naming that folder or the output path.
pub fn write_atomic<F>(path: impl AsRef<Path>, write: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    let path = path.as_ref();
    let tmp = temp_path_for(path)?;
    let file = File::create(&tmp).map_err(|e| {
        // The output, not its hidden temporary, is what the user can act on.
        let message = format!("cannot create a temporary file beside it: {e}");
        Error::io(path, io::Error::new(e.kind(), message))
    })?;
    // Created: from here on the guard removes it unless the rename succeeds.
    let guard = TempGuard(Some(tmp.clone()));
    let mut writer = BufWriter::new(file);
    write(&mut writer)?;
    let file = writer
        .into_inner()
        .map_err(|e| Error::io(path, e.into_error()))?;
    // Sync before the rename so a crash cannot leave a renamed but empty file.
    file.sync_all().map_err(|e| Error::io(path, e))?;
    drop(file);
    fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    guard.disarm();
    Ok(())
}

/// Checks the output folder and picks the temporary name next to `path`.
fn temp_path_for(path: &Path) -> Result<PathBuf> {
    let invalid =
        |message: &str| Error::io(path, io::Error::new(io::ErrorKind::InvalidInput, message));
    let name = path
        .file_name()
        .ok_or_else(|| invalid("output path has no file name"))?;
    if path.is_dir() {
        return Err(invalid("output path is a folder, not a file"));
    }
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !folder.is_dir() {
        let (kind, message) = if folder.exists() {
            (io::ErrorKind::InvalidInput, "output folder is not a folder")
        } else {
            (io::ErrorKind::NotFound, "output folder does not exist")
        };
        return Err(Error::io(folder, io::Error::new(kind, message)));
    }
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp_name = format!(
        ".{}.tmp-{}-{n}",
        name_prefix(&name.to_string_lossy(), TEMP_NAME_KEEP),
        std::process::id()
    );
    Ok(folder.join(tmp_name))
}

/// Bytes of the output's name kept in its temporary's name: with the dot and
/// the `.tmp-PID-N` suffix (at most 1 + 5 + 10 + 1 + 20 bytes) it stays
/// within NAME_MAX, 255 bytes, however long the output's name is.
const TEMP_NAME_KEEP: usize = 200;

/// The longest prefix of `name` of at most `max` bytes that ends on a character.
fn name_prefix(name: &str, max: usize) -> &str {
    let mut end = name.len().min(max);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    &name[..end]
}

/// Removes the temporary file when dropped, unless disarmed after the rename.
struct TempGuard(Option<PathBuf>);

impl TempGuard {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(tmp) = self.0.take() {
            // Best effort: the original error is the one worth reporting.
            let _ = fs::remove_file(tmp);
        }
    }
}

/// Maps an I/O error inside a `write_atomic` closure to an error naming `path`.
pub(crate) fn io_err(path: &Path) -> impl Fn(io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

/// Writes all of `bytes`, naming `path` on failure.
pub(crate) fn write_all(w: &mut impl Write, bytes: &[u8], path: &Path) -> Result<()> {
    w.write_all(bytes).map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    #[test]
    fn write_atomic_replaces_file_and_leaves_no_temp() {
        let dir = TempDir::new("atomic");
        let path = dir.join("out.txt");
        std::fs::write(&path, b"old").unwrap();
        write_atomic(&path, |w| write_all(w, b"new contents", &path)).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
        assert_eq!(dir.entries(), vec!["out.txt".to_string()]);
    }

    #[test]
    fn write_atomic_keeps_old_file_on_error() {
        let dir = TempDir::new("atomic-err");
        let path = dir.join("out.txt");
        std::fs::write(&path, b"old").unwrap();
        let result = write_atomic(&path, |w| {
            write_all(w, b"partial", &path)?;
            Err(Error::input("simulated failure"))
        });
        assert!(matches!(result, Err(Error::Input(_))));
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(dir.entries(), vec!["out.txt".to_string()]);
    }

    #[test]
    fn write_atomic_cleans_up_after_panic() {
        let dir = TempDir::new("atomic-panic");
        let path = dir.join("out.txt");
        let result = std::panic::catch_unwind(|| {
            let _ = write_atomic(&path, |_| panic!("writer panicked"));
        });
        assert!(result.is_err());
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn write_atomic_names_missing_folder() {
        let dir = TempDir::new("atomic-missing");
        let folder = dir.join("no-such-folder");
        let path = folder.join("out.txt");
        let err = write_atomic(&path, |_| Ok(())).unwrap_err();
        match &err {
            Error::Io { path: p, error } => {
                assert_eq!(p, &folder);
                assert_eq!(error.kind(), io::ErrorKind::NotFound);
            }
            other => panic!("unexpected error {other:?}"),
        }
        assert!(err.to_string().contains("no-such-folder"));
    }

    #[test]
    fn write_atomic_takes_a_name_of_name_max_bytes() {
        let dir = TempDir::new("atomic-long");
        let name = format!("{}é.txt", "x".repeat(248)); // 255 bytes
        let path = dir.join(&name);
        write_atomic(&path, |w| write_all(w, b"long", &path)).unwrap();
        assert_eq!(dir.entries(), vec![name]);
    }

    #[test]
    fn write_atomic_refuses_folder_as_output() {
        let dir = TempDir::new("atomic-dir");
        let err = write_atomic(dir.path(), |_| Ok(())).unwrap_err();
        assert!(err.to_string().contains("is a folder"), "{err}");
    }
}
