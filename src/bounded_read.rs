//! Reading whole files with a size cap, refusing what is not a regular file.
//!
//! A path given by a user can name a FIFO (opening it blocks until a writer
//! comes), a device such as `/dev/zero` (endless, and its size reads as 0), a
//! folder, or a file of any size. Every whole-file read of the library goes
//! through here: the file type is checked before the file is opened, the size
//! from its metadata is checked against the cap before anything is read, and
//! the read itself stops one byte past the cap, in case the size lied.
//!
//! This sits below every other module (checkpoint included), so that all of
//! them can use it; `crate::io` re-exports it.

use std::fs::{self, File};
use std::io::{self, Read, Seek, SeekFrom};
use std::path::Path;

use crate::error::{Error, Result};

/// Cap on text inputs: pairs lists, `eval --merge` files, calibration files,
/// config.json. Real ones are kilobytes; a list of a million pairs is ~100 MB
/// only with very long paths.
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

/// Cap on binary data files read whole: disparity maps and ground truth in
/// `.npy`, `.pfm` and 16-bit `.png`. A float32 map of 16384 x 16384 is 1 GiB;
/// the largest dataset maps (Middlebury full size, 3000 x 2000) are 24 MB.
pub const MAX_DATA_FILE_BYTES: u64 = 1 << 30;

/// Cap on a compressed image file read whole (JPEG). Far above any camera's
/// JPEG; decoded sizes are bounded separately (`io::image`).
pub const MAX_IMAGE_FILE_BYTES: u64 = 1 << 30;

/// Refuses `path` unless it is a regular file (symlinks followed), without
/// opening it: opening a FIFO would block.
pub fn check_regular_file(path: &Path) -> Result<u64> {
    let meta = fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_file() {
        return Ok(meta.len());
    }
    let what = describe(&meta.file_type());
    Err(invalid(path, format!("is {what}, not a regular file")))
}

/// Opens a regular file for reading and gives its size, refusing FIFOs,
/// devices, sockets and folders before they are opened.
pub fn open_regular_file(path: &Path) -> Result<(File, u64)> {
    check_regular_file(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    // The path may have been swapped between the check and the open.
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        let what = describe(&meta.file_type());
        return Err(invalid(path, format!("is {what}, not a regular file")));
    }
    Ok((file, meta.len()))
}

/// The whole of a regular file of at most `cap` bytes.
pub fn read_bytes(path: &Path, cap: u64) -> Result<Vec<u8>> {
    let (file, _) = open_regular_file(path)?;
    read_stream(file, cap, path)
}

/// The whole of a UTF-8 text file of at most `cap` bytes.
pub fn read_text(path: &Path, cap: u64) -> Result<String> {
    utf8(&read_bytes(path, cap)?, path).map(str::to_owned)
}

/// The whole of `reader` from its start, of at most `cap` bytes: its length
/// (from seeking to its end) is checked against the cap before anything is
/// read, and the read stops one byte past the cap, in case the length lied.
/// `source` names it in errors.
pub fn read_stream(mut reader: impl Read + Seek, cap: u64, source: &Path) -> Result<Vec<u8>> {
    let len = reader
        .seek(SeekFrom::End(0))
        .and_then(|len| reader.rewind().map(|()| len))
        .map_err(|e| Error::io(source, e))?;
    check_len(len, cap, source)?;
    // `len <= cap`, so this reserves no more than the cap.
    let mut bytes = Vec::with_capacity(len as usize);
    reader
        .take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(source, e))?;
    if bytes.len() as u64 > cap {
        return Err(too_big(source, "grew while read and is", cap));
    }
    Ok(bytes)
}

/// Refuses `len` bytes of `source` over `cap`: what a byte reader given
/// bytes in memory checks, so that it refuses what the file reader refuses.
pub fn check_len(len: u64, cap: u64, source: &Path) -> Result<()> {
    match len > cap {
        true => Err(too_big(source, &format!("{len} bytes"), cap)),
        false => Ok(()),
    }
}

/// `bytes` of `source` as UTF-8 text.
pub fn utf8<'a>(bytes: &'a [u8], source: &Path) -> Result<&'a str> {
    std::str::from_utf8(bytes).map_err(|e| {
        let at = e.valid_up_to();
        invalid(source, format!("is not UTF-8 text (byte {at})"))
    })
}

fn too_big(path: &Path, size: &str, cap: u64) -> Error {
    invalid(
        path,
        format!("{size}, over the limit of {cap} bytes ({})", mib(cap)),
    )
}

fn mib(bytes: u64) -> String {
    format!("{} MiB", bytes >> 20)
}

fn invalid(path: &Path, message: String) -> Error {
    Error::io(path, io::Error::new(io::ErrorKind::InvalidInput, message))
}

#[cfg(unix)]
fn describe(kind: &fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if kind.is_dir() {
        "a folder"
    } else if kind.is_fifo() {
        "a FIFO (named pipe)"
    } else if kind.is_char_device() || kind.is_block_device() {
        "a device"
    } else if kind.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

#[cfg(not(unix))]
fn describe(kind: &fs::FileType) -> &'static str {
    if kind.is_dir() {
        "a folder"
    } else {
        "not a file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    #[test]
    fn reads_small_files() {
        let dir = TempDir::new("bounded-ok");
        let path = dir.join("a.txt");
        std::fs::write(&path, "left right\n").unwrap();
        assert_eq!(read_text(&path, 100).unwrap(), "left right\n");
        assert_eq!(read_bytes(&path, 11).unwrap().len(), 11);
    }

    #[test]
    fn refuses_files_over_the_cap_with_size_and_cap() {
        let dir = TempDir::new("bounded-big");
        let path = dir.join("big.txt");
        std::fs::write(&path, vec![b'x'; 2000]).unwrap();
        let e = read_text(&path, 1999).unwrap_err().to_string();
        assert!(
            e.contains("big.txt") && e.contains("2000 bytes") && e.contains("1999"),
            "{e}"
        );
        // A sparse file is refused from its size, without reading it.
        let sparse = dir.join("sparse.bin");
        File::create(&sparse)
            .unwrap()
            .set_len(MAX_TEXT_BYTES + 1)
            .unwrap();
        let e = read_text(&sparse, MAX_TEXT_BYTES).unwrap_err().to_string();
        assert!(e.contains("over the limit") && e.contains("64 MiB"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn refuses_devices_folders_and_fifos() {
        // /dev/zero reports size 0 and never ends.
        let e = read_text(Path::new("/dev/zero"), MAX_TEXT_BYTES).unwrap_err();
        assert!(e.to_string().contains("/dev/zero: is a device"), "{e}");
        let dir = TempDir::new("bounded-kinds");
        let e = read_bytes(dir.path(), 10).unwrap_err().to_string();
        assert!(e.contains("is a folder, not a regular file"), "{e}");
        let fifo = dir.join("fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs");
        assert!(made.success());
        // Would block forever if it were opened.
        let e = read_text(&fifo, 10).unwrap_err().to_string();
        assert!(e.contains("fifo: is a FIFO"), "{e}");
        let missing = dir.join("missing");
        let e = read_text(&missing, 10).unwrap_err();
        assert!(
            matches!(&e, Error::Io { error, .. } if error.kind() == io::ErrorKind::NotFound),
            "{e:?}"
        );
    }

    #[test]
    fn refuses_invalid_utf8_naming_the_file() {
        let dir = TempDir::new("bounded-utf8");
        let path = dir.join("bin.txt");
        std::fs::write(&path, b"ok\xff").unwrap();
        let e = read_text(&path, 10).unwrap_err().to_string();
        assert!(e.contains("bin.txt: is not UTF-8 text (byte 2)"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn every_whole_file_reader_refuses_dev_zero() {
        // A link named like a ground-truth file, to /dev/zero (size 0, endless).
        let dir = TempDir::new("bounded-readers");
        let zero = &dir.join("zero.pfm");
        std::os::unix::fs::symlink("/dev/zero", zero).unwrap();
        let errors: Vec<(&str, Error)> = vec![
            ("pfm", crate::io::read_pfm(zero).unwrap_err()),
            ("npy f32", crate::io::read_npy_f32(zero).unwrap_err()),
            ("npy i64", crate::io::read_npy_i64(zero).unwrap_err()),
            ("kitti png", crate::io::read_kitti_png(zero).unwrap_err()),
            ("float map", crate::io::read_disparity(zero).unwrap_err()),
            (
                "calibration",
                crate::geometry::Calibration::read(zero).unwrap_err(),
            ),
            (
                "config",
                crate::checkpoint::pretrained::read_config(zero).unwrap_err(),
            ),
            ("image", crate::io::load_image(zero).unwrap_err()),
        ];
        for (what, e) in errors {
            let e = e.to_string();
            assert!(e.contains("zero.pfm: is a device"), "{what}: {e}");
        }
    }
}
