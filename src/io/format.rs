//! The float map file formats, told by their extension: the one place that
//! maps a path to its reader and writer, as `image::ImageFormat::from_path`
//! does for images.

use std::path::Path;

use super::{decode_kitti_png, decode_npy_map, decode_pfm, write_npy_map};
use super::{write_depth_png, write_kitti_png, write_pfm, write_png8, FloatMap, MapKind};
use crate::error::{Error, Result};

/// A float map's file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapFormat {
    /// NumPy float32 (H, W), values as they are.
    Npy,
    /// Middlebury / Scene Flow PFM, values as they are; inf = unknown.
    Pfm,
    /// Grayscale PNG, its scale set by the map's [`MapKind`]: KITTI 16-bit
    /// `d * 256` for a disparity, 16-bit millimetres for a depth, 8-bit
    /// `255 c` for a confidence; 0 = unknown.
    Png,
}

impl MapFormat {
    /// Every format, in the order messages list them.
    pub const ALL: [MapFormat; 3] = [MapFormat::Npy, MapFormat::Pfm, MapFormat::Png];

    /// The extension of each of [`MapFormat::ALL`], for argument parsers.
    pub const EXTENSIONS: [&'static str; 3] = ["npy", "pfm", "png"];

    /// The extension this format is written with (lower case, no dot).
    pub fn extension(self) -> &'static str {
        match self {
            MapFormat::Npy => "npy",
            MapFormat::Pfm => "pfm",
            MapFormat::Png => "png",
        }
    }

    /// The format an extension names (case-insensitive, no dot).
    pub fn from_extension(ext: &str) -> Option<MapFormat> {
        let ext = ext.to_ascii_lowercase();
        Self::ALL.into_iter().find(|f| f.extension() == ext)
    }

    /// The format a path's extension names; an error naming the path and the
    /// known extensions if it has none or another.
    pub fn from_path(path: impl AsRef<Path>) -> Result<MapFormat> {
        let path = path.as_ref();
        let Some(ext) = path.extension() else {
            return Err(Error::format(
                path,
                format!("no extension to pick the format: name it {}", known()),
            ));
        };
        let ext = ext.to_string_lossy();
        Self::from_extension(&ext).ok_or_else(|| {
            Error::format(
                path,
                format!("unknown extension '.{ext}': expected {}", known()),
            )
        })
    }

    /// The format `bytes` start as (the `.npy` magic, PFM's `Pf`/`PF`, the
    /// PNG signature), for bytes that come without a name; an error naming
    /// `source` and the known formats for any other start.
    pub fn from_bytes(bytes: &[u8], source: impl AsRef<Path>) -> Result<MapFormat> {
        let starts = |magic: &[u8]| bytes.starts_with(magic);
        if starts(b"\x93NUMPY") {
            Ok(MapFormat::Npy)
        } else if starts(b"Pf") || starts(b"PF") {
            Ok(MapFormat::Pfm)
        } else if starts(b"\x89PNG\r\n\x1a\n") {
            Ok(MapFormat::Png)
        } else {
            Err(Error::format(
                source,
                format!("does not start as a map file: expected {}", known()),
            ))
        }
    }

    /// Reads a map of `kind` in this format.
    pub fn read(self, path: &Path, kind: MapKind) -> Result<FloatMap> {
        self.decode(
            &super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?,
            path,
            kind,
        )
    }

    /// Decodes the bytes of a map of `kind` in this format; `source` names
    /// them in errors.
    pub fn decode(self, bytes: &[u8], source: impl AsRef<Path>, kind: MapKind) -> Result<FloatMap> {
        let path = source.as_ref();
        let map = match self {
            MapFormat::Npy => decode_npy_map(bytes, path)?,
            MapFormat::Pfm => decode_pfm(bytes, path)?,
            MapFormat::Png if kind == MapKind::Disparity => decode_kitti_png(bytes, path)?,
            MapFormat::Png => {
                return Err(Error::format(
                    path,
                    format!(
                        "a .png is read as a KITTI disparity only; read a {} map from .npy or .pfm",
                        kind.name()
                    ),
                ))
            }
        };
        Ok(FloatMap { kind, ..map })
    }

    /// Writes `map` in this format; a `.png` in the scale of its kind.
    pub fn write(self, path: &Path, map: &FloatMap) -> Result<()> {
        match (self, map.kind) {
            (MapFormat::Npy, _) => write_npy_map(path, map),
            (MapFormat::Pfm, _) => write_pfm(path, map),
            (MapFormat::Png, MapKind::Disparity) => write_kitti_png(path, map),
            (MapFormat::Png, MapKind::Depth { .. }) => write_depth_png(path, map),
            (MapFormat::Png, MapKind::Confidence) => write_png8(path, map, confidence_level),
        }
    }
}

/// The extensions as messages list them: `.npy, .pfm or .png`.
fn known() -> String {
    let names: Vec<String> = MapFormat::EXTENSIONS
        .iter()
        .map(|e| format!(".{e}"))
        .collect();
    let (last, rest) = names.split_last().expect("formats are listed");
    format!("{} or {last}", rest.join(", "))
}

/// A confidence in [0, 1] as an 8-bit gray level.
fn confidence_level(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Reads a map of `kind` in the format its extension names.
pub fn read_map(path: impl AsRef<Path>, kind: MapKind) -> Result<FloatMap> {
    let path = path.as_ref();
    MapFormat::from_path(path)?.read(path, kind)
}

/// Writes a map in the format its extension names.
pub fn write_map(path: impl AsRef<Path>, map: &FloatMap) -> Result<()> {
    let path = path.as_ref();
    MapFormat::from_path(path)?.write(path, map)
}

/// Reads a disparity map (or ground truth) in the format its extension
/// names: `.pfm` (inf = unknown, kept as inf), `.png` (KITTI 16-bit,
/// 0 = unknown, read as NaN) or `.npy` (H, W) float.
pub fn read_disparity(path: impl AsRef<Path>) -> Result<FloatMap> {
    read_map(path, MapKind::Disparity)
}

/// [`read_disparity`] of a file's bytes, its format told by its first bytes
/// ([`MapFormat::from_bytes`]); `source` names them in errors (a file name,
/// or `<bytes>`).
pub fn decode_disparity(bytes: &[u8], source: impl AsRef<Path>) -> Result<FloatMap> {
    let source = source.as_ref();
    MapFormat::from_bytes(bytes, source)?.decode(bytes, source, MapKind::Disparity)
}

#[cfg(test)]
mod tests {
    use super::super::Size;
    use super::*;
    use crate::testing::TempDir;

    fn map(kind: MapKind, data: &[f32]) -> FloatMap {
        FloatMap::new(kind, Size::new(2, 3), data.to_vec()).unwrap()
    }

    #[test]
    fn extensions_match_the_formats() {
        assert_eq!(
            MapFormat::ALL.map(MapFormat::extension),
            MapFormat::EXTENSIONS
        );
    }

    #[test]
    fn from_path_knows_every_extension_in_any_case() {
        for format in MapFormat::ALL {
            let ext = format.extension();
            for name in [
                format!("d.{ext}"),
                format!("D.{}", ext.to_ascii_uppercase()),
            ] {
                assert_eq!(MapFormat::from_path(&name).unwrap(), format, "{name}");
            }
            assert_eq!(
                MapFormat::from_path(format!("a.b/c.{ext}")).unwrap(),
                format
            );
        }
        assert_eq!(MapFormat::from_path("d.Pfm").unwrap(), MapFormat::Pfm);
    }

    #[test]
    fn from_path_names_the_file_and_the_known_extensions() {
        let e = MapFormat::from_path("out/d.tif").unwrap_err();
        assert!(matches!(e, Error::Format { .. }), "{e:?}");
        let text = e.to_string();
        assert!(
            text.contains("out/d.tif")
                && text.contains("unknown extension '.tif'")
                && text.contains(".npy, .pfm or .png"),
            "{text}"
        );
        for none in ["out/disparity", "out/.npy", "out/d."] {
            let text = MapFormat::from_path(none).unwrap_err().to_string();
            let expected = if none.ends_with('.') {
                "unknown extension '.'"
            } else {
                "no extension"
            };
            assert!(
                text.contains(expected) && text.contains(".npy, .pfm or .png"),
                "{text}"
            );
        }
    }

    #[test]
    fn disparity_round_trips_through_every_format() {
        let dir = TempDir::new("map-format");
        let disparity = map(MapKind::Disparity, &[0.5, 1.0, 2.25, 3.0, 64.5, 100.0]);
        for format in MapFormat::ALL {
            let path = dir.join(format!("d.{}", format.extension().to_ascii_uppercase()));
            write_map(&path, &disparity).unwrap();
            assert_eq!(read_disparity(&path).unwrap(), disparity, "{format:?}");
        }
        assert_eq!(dir.entries(), ["d.NPY", "d.PFM", "d.PNG"]);
    }

    #[test]
    fn float_formats_keep_every_kind_and_value() {
        let dir = TempDir::new("map-kinds");
        let data = [-1.5, 0.0, f32::INFINITY, 1e-7, 3.25, 1e30];
        let depth = MapKind::Depth {
            millimetres_per_unit: 1000.0,
        };
        for kind in [MapKind::Disparity, depth, MapKind::Confidence] {
            for ext in ["npy", "pfm"] {
                let path = dir.join(format!("m.{ext}"));
                write_map(&path, &map(kind, &data)).unwrap();
                assert_eq!(read_map(&path, kind).unwrap(), map(kind, &data), "{ext}");
            }
        }
    }

    #[test]
    fn png_scale_follows_the_kind() {
        let dir = TempDir::new("map-png");
        let path = dir.join("m.png");
        let gray = |path: &Path| ::image::open(path).unwrap();
        write_map(
            &path,
            &map(MapKind::Confidence, &[0.0, 0.5, 1.0, 2.0, -1.0, 0.2]),
        )
        .unwrap();
        let levels = gray(&path).into_luma8().into_raw();
        assert_eq!(levels, [0, 128, 255, 255, 0, 51]);
        let metres = MapKind::Depth {
            millimetres_per_unit: 1000.0,
        };
        write_map(
            &path,
            &map(metres, &[1.5, 0.001, f32::INFINITY, 70.0, 0.0, 2.0]),
        )
        .unwrap();
        let mm = gray(&path).into_luma16().into_raw();
        assert_eq!(mm, [1500, 1, 0, 0, 0, 2000]);
        let e = read_map(&path, metres).unwrap_err().to_string();
        assert!(
            e.contains("KITTI disparity only") && e.contains("m.png"),
            "{e}"
        );
    }

    #[test]
    fn unknown_extensions_are_refused_before_touching_the_file() {
        let dir = TempDir::new("map-unknown");
        let disparity = map(MapKind::Disparity, &[1.0; 6]);
        let e = write_map(dir.join("d.tif"), &disparity).unwrap_err();
        assert!(e.to_string().contains("unknown extension '.tif'"), "{e}");
        let e = read_disparity(dir.join("d")).unwrap_err();
        assert!(e.to_string().contains("no extension"), "{e}");
        assert!(dir.entries().is_empty());
    }
}
