//! The disparity file formats, told by their extension: one place that maps
//! a path to its reader and writer.

use std::path::Path;

use super::{decode_kitti_png, decode_pfm, read_npy_disparity, write_disparity_npy};
use super::{write_kitti_png, write_pfm, DisparityMap};
use crate::error::{Error, Result};

/// A float map's file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapFormat {
    /// NumPy float32 (H, W).
    Npy,
    /// Middlebury / Scene Flow PFM; inf = unknown.
    Pfm,
    /// KITTI 16-bit PNG, `d * 256`, 0 = unknown (read back as NaN).
    KittiPng,
}

impl MapFormat {
    /// Every format with its extension.
    pub const ALL: [(MapFormat, &'static str); 3] = [
        (MapFormat::Npy, "npy"),
        (MapFormat::Pfm, "pfm"),
        (MapFormat::KittiPng, "png"),
    ];

    /// The format a path's extension names (case-insensitive).
    pub fn from_path(path: &Path) -> Result<MapFormat> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        Self::ALL
            .into_iter()
            .find(|(_, e)| *e == ext)
            .map(|(f, _)| f)
            .ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "unknown extension '.{ext}': expected .npy, .pfm or .png (KITTI 16-bit)"
                    ),
                )
            })
    }

    pub fn read(self, path: &Path) -> Result<DisparityMap> {
        let bytes = || super::read_bytes(path, super::MAX_DATA_FILE_BYTES);
        match self {
            MapFormat::Npy => read_npy_disparity(path),
            MapFormat::Pfm => decode_pfm(&bytes()?, path),
            MapFormat::KittiPng => decode_kitti_png(&bytes()?, path),
        }
    }

    pub fn write(self, path: &Path, map: &DisparityMap) -> Result<()> {
        match self {
            MapFormat::Npy => write_disparity_npy(path, map),
            MapFormat::Pfm => write_pfm(path, map),
            MapFormat::KittiPng => write_kitti_png(path, map),
        }
    }
}

/// Reads a disparity map in the format its extension names.
pub fn read_disparity(path: impl AsRef<Path>) -> Result<DisparityMap> {
    let path = path.as_ref();
    MapFormat::from_path(path)?.read(path)
}

/// Writes a disparity map in the format its extension names.
pub fn write_disparity(path: impl AsRef<Path>, map: &DisparityMap) -> Result<()> {
    let path = path.as_ref();
    MapFormat::from_path(path)?.write(path, map)
}

#[cfg(test)]
mod tests {
    use super::super::testutil::TempDir;
    use super::*;

    #[test]
    fn each_format_round_trips_through_its_extension() {
        let dir = TempDir::new("map-format");
        let map = DisparityMap::new(3, 2, vec![0.5, 1.0, 2.25, 3.0, 64.5, 100.0]).unwrap();
        for (format, ext) in MapFormat::ALL {
            let path = dir.join(&format!("d.{}", ext.to_ascii_uppercase()));
            assert_eq!(MapFormat::from_path(&path).unwrap(), format);
            write_disparity(&path, &map).unwrap();
            assert_eq!(read_disparity(&path).unwrap(), map, "{ext}");
        }
        let e = write_disparity(dir.join("d.tif"), &map).unwrap_err();
        assert!(e.to_string().contains("unknown extension '.tif'"), "{e}");
    }
}
