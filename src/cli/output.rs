//! Writing the maps `infer` produces in the format their file extension
//! names (`mcstereo::io::MapFormat`), or as colour pictures with `--color`.

use std::path::Path;

use anyhow::{bail, Context, Result};
use mcstereo::io::{self, Colormap, FloatMap, MapFormat};

/// How `.png` outputs are written: in the scale of their kind, or as a
/// colour picture.
#[derive(Debug, Clone, Copy)]
pub struct PngStyle {
    pub color: Option<Colormap>,
    pub max_disp: Option<f32>,
}

/// The format of a map output, refusing before any work a path whose
/// extension names none (the error lists the known ones).
pub fn map_format(flag: &str, path: &Path) -> Result<MapFormat> {
    MapFormat::from_path(path).with_context(|| flag.to_string())
}

/// Refuses an output of another kind than a map (`--mask`, `--ply`) whose
/// extension is not `ext`, before any work.
pub fn check_extension(flag: &str, path: &Path, ext: &str) -> Result<()> {
    let actual = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match actual {
        Some(actual) if actual == ext => Ok(()),
        Some(actual) => bail!(
            "{flag} {}: unknown extension '.{actual}': write .{ext}",
            path.display()
        ),
        None => bail!(
            "{flag} {}: no extension to pick the format: name it .{ext}",
            path.display()
        ),
    }
}

/// Whether `path` is written as a PNG.
pub fn is_png(path: &Path) -> bool {
    MapFormat::from_path(path).is_ok_and(|f| f == MapFormat::Png)
}

/// Writes a float map atomically in the format of its extension; a `.png`
/// with `picture` (a colormap, and the value at its top or the map's own
/// range) is a colour picture instead of a map in the scale of its kind.
pub fn write_map(
    path: &Path,
    map: &FloatMap,
    picture: Option<(Colormap, Option<f32>)>,
) -> Result<()> {
    match (MapFormat::from_path(path)?, picture) {
        (MapFormat::Png, Some((colormap, top))) => {
            io::write_colormap_png(path, map, colormap, top)?
        }
        (format, _) => format.write(path, map)?,
    }
    Ok(())
}

/// A disparity: `.png` is KITTI 16-bit, or a colour picture with `--color`.
pub fn write_disparity(path: &Path, map: &FloatMap, style: PngStyle) -> Result<()> {
    write_map(path, map, style.color.map(|c| (c, style.max_disp)))
}

/// A confidence in [0, 1]: `.png` is 8-bit gray `round(255 c)`, or a colour
/// picture of 0..1 with `--color`.
pub fn write_confidence(path: &Path, map: &FloatMap, color: Option<Colormap>) -> Result<()> {
    write_map(path, map, color.map(|c| (c, Some(1.0))))
}
