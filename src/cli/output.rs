//! Writing the maps `infer` produces in the format their file extension names.

use std::path::Path;

use anyhow::{bail, Result};
use mcstereo::io::{self, Colormap, DisparityMap};

/// How `.png` outputs are written: KITTI 16-bit, or a colour picture.
#[derive(Debug, Clone, Copy)]
pub struct PngStyle {
    pub color: Option<Colormap>,
    pub max_disp: Option<f32>,
}

/// The extensions a float map (disparity, confidence, depth) is written as.
pub const MAP_EXTENSIONS: &[&str] = &["npy", "pfm", "png"];

/// Refuses an output whose extension is not one of `allowed`, before any work.
pub fn check_extension(flag: &str, path: &Path, allowed: &[&str]) -> Result<()> {
    let ext = extension(path);
    if !allowed.contains(&ext.as_str()) {
        let names: Vec<String> = allowed.iter().map(|e| format!(".{e}")).collect();
        if ext.is_empty() {
            bail!(
                "{flag} {}: no extension to pick the format: name it {}",
                path.display(),
                names.join(", ")
            );
        }
        bail!(
            "{flag} {}: unknown extension '.{ext}': write {}",
            path.display(),
            names.join(", ")
        );
    }
    Ok(())
}

/// Whether `path` is written as a PNG.
pub fn is_png(path: &Path) -> bool {
    extension(path) == "png"
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Writes a float map atomically: `.npy` float32, `.pfm`, or `.png` through
/// `png` (each map has its own picture).
pub fn write_map(
    path: &Path,
    map: &DisparityMap,
    png: impl FnOnce(&Path, &DisparityMap) -> mcstereo::Result<()>,
) -> Result<()> {
    match extension(path).as_str() {
        "npy" => io::write_disparity_npy(path, map)?,
        "pfm" => io::write_pfm(path, map)?,
        "png" => png(path, map)?,
        _ => check_extension("output", path, MAP_EXTENSIONS)?,
    }
    Ok(())
}

/// A disparity: `.png` is KITTI 16-bit, or a colour picture with `--color`.
pub fn write_disparity(path: &Path, map: &DisparityMap, style: PngStyle) -> Result<()> {
    write_map(path, map, |p, m| match style.color {
        None => io::write_kitti_png(p, m),
        Some(colormap) => io::write_colormap_png(p, m, colormap, style.max_disp),
    })
}

/// A confidence in [0, 1]: `.png` is 8-bit gray `round(255 c)`, or a colour
/// picture of 0..1 with `--color`.
pub fn write_confidence(path: &Path, map: &DisparityMap, color: Option<Colormap>) -> Result<()> {
    write_map(path, map, |p, m| match color {
        None => io::write_png8(p, m, |c| (c.clamp(0.0, 1.0) * 255.0).round() as u8),
        Some(colormap) => io::write_colormap_png(p, m, colormap, Some(1.0)),
    })
}
