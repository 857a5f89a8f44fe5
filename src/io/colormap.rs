//! 8-bit colour previews of disparity maps.
//!
//! Turbo is evaluated from the degree-5 polynomial fit that Google published
//! with the colormap (A. Mikhailov, "Turbo, An Improved Rainbow Colormap for
//! Visualization", 2019); only the coefficients are taken from there.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use ::image::codecs::png::PngEncoder;
use ::image::{ExtendedColorType, ImageEncoder};

use super::{write_atomic, FloatMap};
use crate::error::{Error, Result};

/// How disparities become colours. `Turbo` (the default) runs from dark blue
/// (small disparity, far) through green to dark red (large disparity, near);
/// `Gray` runs from black to white.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Colormap {
    #[default]
    Turbo,
    Gray,
}

impl Colormap {
    pub const NAMES: [&'static str; 2] = ["turbo", "gray"];

    /// The colour of `t` in 0..=1 (clamped; NaN gives black).
    pub fn rgb(self, t: f32) -> [u8; 3] {
        if t.is_nan() {
            return [0, 0, 0];
        }
        let t = t.clamp(0.0, 1.0) as f64;
        match self {
            Colormap::Turbo => turbo(t),
            Colormap::Gray => [to_u8(t); 3],
        }
    }
}

impl FromStr for Colormap {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "turbo" => Ok(Colormap::Turbo),
            "gray" | "grey" => Ok(Colormap::Gray),
            _ => Err(Error::input(format!(
                "unknown colormap {s:?}; choose one of {}",
                Colormap::NAMES.join(", ")
            ))),
        }
    }
}

impl fmt::Display for Colormap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Colormap::Turbo => "turbo",
            Colormap::Gray => "gray",
        })
    }
}

/// Polynomial coefficients c0..c5 per channel of the published Turbo fit.
const TURBO_R: [f64; 6] = [
    0.13572138,
    4.61539260,
    -42.66032258,
    132.13108234,
    -152.94239396,
    59.28637943,
];
const TURBO_G: [f64; 6] = [
    0.09140261,
    2.19418839,
    4.84296658,
    -14.18503333,
    4.27729857,
    2.82956604,
];
const TURBO_B: [f64; 6] = [
    0.10667330,
    12.64194608,
    -60.58204836,
    110.36276771,
    -89.90310912,
    27.34824973,
];

fn turbo(t: f64) -> [u8; 3] {
    let poly = |c: &[f64; 6]| c.iter().rev().fold(0.0, |acc, &k| acc * t + k);
    [
        to_u8(poly(&TURBO_R)),
        to_u8(poly(&TURBO_G)),
        to_u8(poly(&TURBO_B)),
    ]
}

/// 0..=1 to 0..=255; the fit overshoots slightly at the ends, hence the clamp.
fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The map as interleaved RGB bytes. Disparities are scaled by 0..`max_disp`
/// if given, else by the map's own finite min..max; non-finite pixels are black.
pub fn colorize(map: &FloatMap, colormap: Colormap, max_disp: Option<f32>) -> Result<Vec<u8>> {
    map.validate()?;
    let (lo, hi) = match max_disp {
        Some(m) if m.is_finite() && m > 0.0 => (0.0, m),
        Some(m) => {
            return Err(Error::input(format!(
                "colormap max disparity must be finite and > 0, got {m}"
            )))
        }
        None => map.finite_range().unwrap_or((0.0, 1.0)),
    };
    // A constant map has no range; show it at the low end rather than divide by 0.
    let span = if hi > lo { hi - lo } else { f32::INFINITY };
    let mut out = Vec::with_capacity(map.data.len() * 3);
    for &d in &map.data {
        let rgb = if d.is_finite() {
            colormap.rgb((d - lo) / span)
        } else {
            [0, 0, 0]
        };
        out.extend_from_slice(&rgb);
    }
    Ok(out)
}

/// Writes the colour-mapped preview as an 8-bit RGB PNG.
pub fn write_colormap_png(
    path: impl AsRef<Path>,
    map: &FloatMap,
    colormap: Colormap,
    max_disp: Option<f32>,
) -> Result<()> {
    let path = path.as_ref();
    let rgb = colorize(map, colormap, max_disp)?;
    let (w, h) = map.dims_u32()?;
    write_atomic(path, |out| {
        PngEncoder::new(out)
            .write_image(&rgb, w, h, ExtendedColorType::Rgb8)
            .map_err(|e| Error::format(path, format!("cannot encode PNG: {e}")))
    })
}

#[cfg(test)]
mod tests {
    use super::super::Size;
    use super::*;
    use crate::testing::TempDir;

    #[test]
    fn turbo_endpoints_and_middle() {
        // Dark blue-violet at 0, dark red at 1, bright green-yellow in the middle.
        let [r, g, b] = Colormap::Turbo.rgb(0.0);
        assert!(r < 50 && g < 40 && b < 40 && b > 10, "{r} {g} {b}");
        let [r, g, b] = Colormap::Turbo.rgb(1.0);
        assert!(r > 120 && r < 160 && g < 30 && b < 10, "{r} {g} {b}");
        let [r, g, b] = Colormap::Turbo.rgb(0.5);
        assert!(g > 200 && g > r && g > b, "{r} {g} {b}");
        assert!(Colormap::Turbo.rgb(0.2)[2] > 200, "blue peak near 0.2");
        assert_eq!(Colormap::Turbo.rgb(-5.0), Colormap::Turbo.rgb(0.0));
        assert_eq!(Colormap::Turbo.rgb(5.0), Colormap::Turbo.rgb(1.0));
    }

    #[test]
    fn gray_endpoints() {
        assert_eq!(Colormap::Gray.rgb(0.0), [0, 0, 0]);
        assert_eq!(Colormap::Gray.rgb(1.0), [255, 255, 255]);
        assert_eq!(Colormap::Gray.rgb(0.5), [128, 128, 128]);
        assert_eq!(Colormap::Gray.rgb(f32::NAN), [0, 0, 0]);
    }

    #[test]
    fn from_str_and_display() {
        assert_eq!("turbo".parse::<Colormap>().unwrap(), Colormap::Turbo);
        assert_eq!("Grey".parse::<Colormap>().unwrap(), Colormap::Gray);
        assert!("jet"
            .parse::<Colormap>()
            .unwrap_err()
            .to_string()
            .contains("turbo, gray"));
        for name in Colormap::NAMES {
            assert_eq!(name.parse::<Colormap>().unwrap().to_string(), name);
        }
    }

    #[test]
    fn scaling_uses_max_or_own_range() {
        let map =
            FloatMap::disparity(Size::new(1, 4), vec![10.0, 20.0, f32::INFINITY, 30.0]).unwrap();
        let own = colorize(&map, Colormap::Gray, None).unwrap();
        assert_eq!(own, vec![0, 0, 0, 128, 128, 128, 0, 0, 0, 255, 255, 255]);
        let fixed = colorize(&map, Colormap::Gray, Some(40.0)).unwrap();
        assert_eq!(&fixed[..3], &[64, 64, 64]);
        assert_eq!(&fixed[9..], &[191, 191, 191]);
        assert!(colorize(&map, Colormap::Gray, Some(0.0)).is_err());
        assert!(colorize(&map, Colormap::Gray, Some(f32::NAN)).is_err());
    }

    #[test]
    fn constant_and_all_invalid_maps() {
        let constant = FloatMap::disparity(Size::new(1, 2), vec![5.0, 5.0]).unwrap();
        assert_eq!(
            colorize(&constant, Colormap::Gray, None).unwrap(),
            vec![0; 6]
        );
        let invalid = FloatMap::disparity(Size::new(1, 2), vec![f32::NAN, f32::INFINITY]).unwrap();
        assert_eq!(
            colorize(&invalid, Colormap::Turbo, None).unwrap(),
            vec![0; 6]
        );
    }

    #[test]
    fn writes_rgb_png() {
        let dir = TempDir::new("cmap");
        let path = dir.join("disp.png");
        let map =
            FloatMap::disparity(Size::new(2, 3), vec![1.0, 2.0, 3.0, 4.0, 5.0, f32::NAN]).unwrap();
        write_colormap_png(&path, &map, Colormap::Turbo, None).unwrap();
        let img = ::image::open(&path).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(img.get_pixel(0, 0).0, Colormap::Turbo.rgb(0.0));
        assert_eq!(img.get_pixel(1, 1).0, Colormap::Turbo.rgb(1.0));
        assert_eq!(img.get_pixel(2, 1).0, [0, 0, 0]);
    }
}
