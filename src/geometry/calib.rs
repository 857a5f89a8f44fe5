//! Rectified stereo calibration: what turns a disparity into depth, read from
//! a Middlebury 2014 `calib.txt`, a KITTI `calib_cam_to_cam.txt`, or given by
//! hand.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::io::image::MAX_IMAGE_SIDE;
use crate::io::Size;
use crate::io::MAX_TEXT_BYTES;

/// Pinhole intrinsics of the rectified left camera and the stereo baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Focal length in pixels.
    pub focal: f64,
    /// Principal point in pixels.
    pub cx: f64,
    pub cy: f64,
    /// Distance between the camera centres; depth comes out in this unit.
    pub baseline: f64,
    /// Millimetres per baseline unit (1 for Middlebury, 1000 for KITTI's
    /// metres), for outputs with a fixed unit such as the 16-bit depth PNG.
    pub millimetres_per_unit: f64,
    /// `cx_right - cx_left`, added to every disparity before dividing.
    pub doffs: f64,
}

/// A calibration as read from a file, with the image size it was made for
/// (Middlebury `width`/`height`, KITTI `S_rect_02`) when the file gives one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationFile {
    pub calibration: Calibration,
    pub image_size: Option<Size>,
}

/// The two layouts read, told apart by their lines: `key=value` or `key: value`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(in crate::geometry) enum Format {
    Middlebury,
    Kitti,
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::Middlebury => "a Middlebury calib.txt (key=value lines)",
            Format::Kitti => "a KITTI calib_cam_to_cam.txt (key: value lines)",
        }
    }

    fn separator(self) -> char {
        match self {
            Format::Middlebury => '=',
            Format::Kitti => ':',
        }
    }

    /// The format whose separator comes first on most lines; neither is an error.
    fn detect(text: &str, path: &Path) -> Result<Self> {
        let (mut equals, mut colons) = (0, 0);
        for line in text.lines() {
            match line.find(['=', ':']).map(|i| &line[i..i + 1]) {
                Some("=") => equals += 1,
                Some(_) => colons += 1,
                None => {}
            }
        }
        match (equals, colons) {
            (0, 0) => Err(Error::format(
                path,
                "not a calibration: neither a Middlebury calib.txt (key=value lines: cam0, \
                 doffs, baseline) nor a KITTI calib_cam_to_cam.txt (key: value lines: \
                 P_rect_02, P_rect_03)",
            )),
            (e, c) if e >= c => Ok(Format::Middlebury),
            _ => Ok(Format::Kitti),
        }
    }
}

/// The `key<sep>value` lines of a calibration, each key once.
/// Also the lines of a KITTI raw file, which `calib_formats` reads as a raw rig.
pub(in crate::geometry) struct Fields<'a> {
    values: HashMap<&'a str, &'a str>,
    format: Format,
    path: &'a Path,
}

impl<'a> Fields<'a> {
    pub(in crate::geometry) fn parse(
        text: &'a str,
        format: Format,
        path: &'a Path,
    ) -> Result<Self> {
        let mut values = HashMap::new();
        let mut lines: HashMap<&str, usize> = HashMap::new();
        for (n, line) in text.lines().enumerate() {
            let Some((key, value)) = line.split_once(format.separator()) else {
                continue;
            };
            let key = key.trim();
            if let Some(first) = lines.insert(key, n + 1) {
                return Err(Error::format(
                    path,
                    format!(
                        "read as {}: key '{key}' is given twice (lines {first} and {})",
                        format.name(),
                        n + 1
                    ),
                ));
            }
            values.insert(key, value.trim());
        }
        Ok(Fields {
            values,
            format,
            path,
        })
    }

    pub(in crate::geometry) fn get(&self, key: &str) -> Result<&'a str> {
        self.values.get(key).copied().ok_or_else(|| {
            Error::format(
                self.path,
                format!("read as {}: missing key '{key}'", self.format.name()),
            )
        })
    }

    pub(in crate::geometry) fn numbers(
        &self,
        key: &str,
        count: usize,
        shape: &str,
    ) -> Result<Vec<f64>> {
        let m = numbers(self.get(key)?.trim_matches(['[', ']']), key, self.path)?;
        if m.len() != count {
            return Err(Error::format(
                self.path,
                format!(
                    "key '{key}': expected {count} numbers ({shape}), got {}",
                    m.len()
                ),
            ));
        }
        Ok(m)
    }

    /// Two whole numbers `width height` from `width_key` (and `height_key`),
    /// each in 1..=[`MAX_IMAGE_SIDE`]; a refusal names the key and the text
    /// of the number it is about.
    pub(in crate::geometry) fn size(
        &self,
        width_key: &str,
        height_key: Option<&str>,
    ) -> Result<Option<Size>> {
        let mut parts = Vec::new();
        for key in std::iter::once(width_key).chain(height_key) {
            match self.values.get(key) {
                Some(v) => parts.extend(words(v).map(|t| (key, t))),
                None => return Ok(None),
            }
        }
        let [(wk, w), (hk, h)] = parts[..] else {
            return Err(Error::format(
                self.path,
                format!("key '{width_key}': expected the image size as width and height"),
            ));
        };
        Ok(Some(Size::new(
            self.side(hk, h, "height")?,
            self.side(wk, w, "width")?,
        )))
    }

    /// One side of the image size: a whole number (KITTI writes `1.242000e+03`).
    fn side(&self, key: &str, text: &str, what: &str) -> Result<usize> {
        let max = MAX_IMAGE_SIDE as usize;
        match number(text, key, self.path)? {
            v if v.fract() == 0.0 && (1.0..=max as f64).contains(&v) => Ok(v as usize),
            _ => Err(Error::format(
                self.path,
                format!(
                    "key '{key}': the image {what} '{text}' is not a whole number in 1..={max}"
                ),
            )),
        }
    }
}

impl Calibration {
    /// Reads a Middlebury 2014 `calib.txt` or a KITTI `calib_cam_to_cam.txt`
    /// (see [`CalibrationFile::read`]).
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        Ok(CalibrationFile::read(path)?.calibration)
    }

    /// [`Calibration::read`] of a file's bytes (see [`CalibrationFile::decode`]).
    pub fn decode(bytes: &[u8], source: impl AsRef<Path>) -> Result<Self> {
        Ok(CalibrationFile::decode(bytes, source)?.calibration)
    }

    /// Checks the values that divide or scale depth; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let positive = [("focal length", self.focal), ("baseline", self.baseline)];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(format!(
                    "{name} must be finite and > 0, got {v}"
                )));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy), ("doffs", self.doffs)] {
            if !v.is_finite() {
                return Err(Error::input(format!("{name} must be finite, got {v}")));
            }
        }
        Ok(())
    }

    /// `cam0=[f 0 cx; 0 f cy; 0 0 1]`, `doffs`, `baseline` (mm).
    fn from_middlebury(fields: &Fields) -> Result<Self> {
        let cam0 = fields.numbers("cam0", 9, "a 3x3 matrix [f 0 cx; 0 f cy; 0 0 1]")?;
        square_pixels(cam0[0], cam0[4], "cam0", fields.path)?;
        let number = |key: &str| number(fields.get(key)?, key, fields.path);
        Ok(Calibration {
            focal: cam0[0],
            cx: cam0[2],
            cy: cam0[5],
            baseline: number("baseline")?,
            millimetres_per_unit: 1.0,
            doffs: number("doffs")?,
        })
    }

    /// `P_rect_02` and `P_rect_03`, 3x4 row-major `[f 0 cx -f t; 0 f cy 0; 0 0 1 0]`:
    /// the baseline is the difference of the two `-f t` entries over f, in metres.
    fn from_kitti(fields: &Fields) -> Result<Self> {
        let matrix = |key: &str| fields.numbers(key, 12, "3x4");
        let (left, right) = (matrix("P_rect_02")?, matrix("P_rect_03")?);
        square_pixels(left[0], left[5], "P_rect_02", fields.path)?;
        let focal = left[0];
        Ok(Calibration {
            focal,
            cx: left[2],
            cy: left[6],
            baseline: (left[3] - right[3]) / focal,
            millimetres_per_unit: 1000.0,
            doffs: right[2] - left[2],
        })
    }

    /// The calibration of the same cameras for images scaled by `sx`, `sy`:
    /// the focal length, cx and doffs scale with x, cy with y.
    fn scaled(&self, sx: f64, sy: f64) -> Self {
        Calibration {
            focal: self.focal * sx,
            cx: self.cx * sx,
            cy: self.cy * sy,
            doffs: self.doffs * sx,
            ..*self
        }
    }
}

impl CalibrationFile {
    /// Reads a Middlebury 2014 `calib.txt` (`key=value` lines) or a KITTI
    /// `calib_cam_to_cam.txt` (`key: value` lines), told apart by the lines'
    /// separator. A missing key is named with the format it was read as; a
    /// key given twice, and a focal length that differs between x and y, are
    /// refused.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        Self::decode(&crate::io::read_bytes(path, MAX_TEXT_BYTES)?, path)
    }

    /// [`CalibrationFile::read`] of a file's bytes, UTF-8 text of at most
    /// [`MAX_TEXT_BYTES`]; `source` names them in errors (a file name, or
    /// `<bytes>`).
    pub fn decode(bytes: &[u8], source: impl AsRef<Path>) -> Result<Self> {
        let path = source.as_ref();
        crate::io::check_len(bytes.len() as u64, MAX_TEXT_BYTES, path)?;
        let text = crate::bounded_read::utf8(bytes, path)?;
        // Editors on Windows start a UTF-8 file with a byte-order mark, which
        // would otherwise become part of the first key.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        if super::calib_formats::is_rig_file(text) {
            return super::calib_formats::rectified_calibration(bytes, path);
        }
        let format = Format::detect(text, path)?;
        let fields = Fields::parse(text, format, path)?;
        let (calibration, image_size) = match format {
            Format::Middlebury => (
                Calibration::from_middlebury(&fields)?,
                fields.size("width", Some("height"))?,
            ),
            Format::Kitti => (
                Calibration::from_kitti(&fields)?,
                fields.size("S_rect_02", None)?,
            ),
        };
        calibration
            .validate()
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(CalibrationFile {
            calibration,
            image_size,
        })
    }

    /// The calibration for an image of `size`. One of another size than
    /// the file's is refused unless `rescale`, which scales it by the ratio
    /// of the sizes (the aspect ratio must agree within 1 %).
    pub fn for_image(&self, size: Size, rescale: bool) -> Result<Calibration> {
        let Some(file) = self.image_size else {
            return Ok(self.calibration);
        };
        if file == size {
            return Ok(self.calibration);
        }
        if !rescale {
            return Err(Error::input(format!(
                "the calibration is for {file} images but this one is {size}: \
                 every depth would be off by the scale"
            )));
        }
        let sx = size.width as f64 / file.width as f64;
        let sy = size.height as f64 / file.height as f64;
        if (sx / sy - 1.0).abs() > 0.01 {
            return Err(Error::input(format!(
                "the calibration is for {file} images but this one is {size}, \
                 another aspect ratio: not a rescaled image"
            )));
        }
        Ok(self.calibration.scaled(sx, sy))
    }
}

/// Refuses a camera matrix whose focal lengths in x and y differ.
fn square_pixels(fx: f64, fy: f64, key: &str, path: &Path) -> Result<()> {
    if (fx - fy).abs() > 1e-9 * fx.abs().max(1.0) {
        return Err(Error::format(
            path,
            format!(
                "key '{key}': fx = {fx} and fy = {fy} differ: only square pixels are supported"
            ),
        ));
    }
    Ok(())
}

fn number(text: &str, key: &str, path: &Path) -> Result<f64> {
    text.trim()
        .parse()
        .map_err(|_| Error::format(path, format!("key '{key}': '{text}' is not a number")))
}

/// Whitespace- or `;`-separated numbers.
fn numbers(text: &str, key: &str, path: &Path) -> Result<Vec<f64>> {
    words(text).map(|t| number(t, key, path)).collect()
}

/// The whitespace- or `;`-separated words of a value.
fn words(text: &str) -> impl Iterator<Item = &str> {
    text.split(|c: char| c.is_whitespace() || c == ';')
        .filter(|t| !t.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    fn read(text: &str) -> Result<Calibration> {
        let dir = TempDir::new("calib");
        let path = dir.join("calib.txt");
        std::fs::write(&path, text).unwrap();
        Calibration::read(&path)
    }

    const MIDDLEBURY: &str = "cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]\n\
        cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]\n\
        doffs=124.343\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=270\n";

    #[test]
    fn middlebury_calib() {
        let c = read(MIDDLEBURY).unwrap();
        assert_eq!(
            c,
            Calibration {
                focal: 3979.911,
                cx: 1244.772,
                cy: 1019.507,
                baseline: 193.001,
                millimetres_per_unit: 1.0,
                doffs: 124.343,
            }
        );
    }

    #[test]
    fn kitti_calib() {
        // KITTI 2015's P_rect_02 / P_rect_03 rows (calib_cam_to_cam.txt).
        let text = "calib_time: 09-Jan-2012 13:57:47\n\
            P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n\
            P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n";
        let c = read(text).unwrap();
        assert_eq!(
            (c.focal, c.cx, c.cy, c.doffs),
            (721.5377, 609.5593, 172.854, 0.0)
        );
        // (44.85728 + 339.5242) / 721.5377 = 0.5327 m, KITTI's 54 cm rig.
        assert!((c.baseline - 384.38148 / 721.5377).abs() < 1e-12);
        assert_eq!(c.millimetres_per_unit, 1000.0);
    }

    #[test]
    fn missing_and_bad_fields_are_named() {
        let without = MIDDLEBURY.replace("baseline=193.001\n", "");
        let err = read(&without).unwrap_err().to_string();
        assert!(
            err.contains("calib.txt") && err.contains("'baseline'"),
            "{err}"
        );
        let bad = MIDDLEBURY.replace("doffs=124.343", "doffs=abc");
        assert!(read(&bad).unwrap_err().to_string().contains("'doffs'"));
        let short = MIDDLEBURY.replace(
            "cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]",
            "cam0=[1 0]",
        );
        assert!(read(&short).unwrap_err().to_string().contains("'cam0'"));
        let zero = MIDDLEBURY.replace("baseline=193.001", "baseline=0");
        assert!(read(&zero)
            .unwrap_err()
            .to_string()
            .contains("baseline must be"));
        let kitti = "P_rect_02: 1 0 0 0 0 1 0 0 0 0 1 0\n";
        assert!(read(kitti).unwrap_err().to_string().contains("'P_rect_03'"));
        let kitti = "P_rect_02: 1 0 0\nP_rect_03: 1 0 0 0 0 1 0 0 0 0 1 0\n";
        assert!(read(kitti).unwrap_err().to_string().contains("12 numbers"));
        assert!(matches!(
            Calibration::read("/no/such/calib.txt"),
            Err(Error::Io { .. })
        ));
    }

    #[test]
    fn the_format_read_is_named_with_the_missing_key() {
        let kitti = "calib_time: 09-Jan-2012\nP_rect_03: 1 0 0 0 0 1 0 0 0 0 1 0\n";
        let err = read(kitti).unwrap_err().to_string();
        assert!(
            err.contains("KITTI") && err.contains("'P_rect_02'"),
            "{err}"
        );
        let err = read(&MIDDLEBURY.replace("cam0=", "cam9="))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("Middlebury") && err.contains("'cam0'"),
            "{err}"
        );
        for garbage in ["", "hello world\n\x01\x02\n"] {
            let err = read(garbage).unwrap_err().to_string();
            assert!(err.contains("not a calibration"), "{err}");
        }
    }

    #[test]
    fn duplicated_keys_and_non_square_pixels_are_refused() {
        let twice = format!("{MIDDLEBURY}baseline=100\n");
        let err = read(&twice).unwrap_err().to_string();
        assert!(
            err.contains("'baseline' is given twice (lines 4 and 8)"),
            "{err}"
        );
        let fy = MIDDLEBURY.replacen("0 3979.911 1019.507", "0 3000 1019.507", 1);
        let err = read(&fy).unwrap_err().to_string();
        assert!(err.contains("fx = 3979.911 and fy = 3000"), "{err}");
    }

    #[test]
    fn the_image_size_is_checked_and_rescaled_on_request() {
        let dir = TempDir::new("calib-size");
        let path = dir.join("calib.txt");
        std::fs::write(&path, MIDDLEBURY).unwrap();
        let file = CalibrationFile::read(&path).unwrap();
        assert_eq!(file.image_size, Some(Size::new(1988, 2964)));
        assert_eq!(
            file.for_image(Size::new(1988, 2964), false).unwrap(),
            file.calibration
        );
        let err = file
            .for_image(Size::new(497, 741), false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("2964x1988") && err.contains("741x497"),
            "{err}"
        );
        let quarter = file.for_image(Size::new(497, 741), true).unwrap();
        let c = file.calibration;
        assert_eq!(quarter.focal, c.focal * 0.25);
        assert_eq!((quarter.cx, quarter.cy), (c.cx * 0.25, c.cy * 0.25));
        assert_eq!(
            (quarter.doffs, quarter.baseline),
            (c.doffs * 0.25, c.baseline)
        );
        assert!(
            file.for_image(Size::new(900, 741), true).is_err(),
            "another aspect ratio"
        );
        let none = MIDDLEBURY.replace("width=2964\nheight=1988\n", "");
        std::fs::write(&path, none).unwrap();
        let file = CalibrationFile::read(&path).unwrap();
        assert_eq!(
            file.for_image(Size::new(5, 7), false).unwrap(),
            file.calibration
        );
    }

    #[test]
    fn a_byte_order_mark_is_not_part_of_the_first_key() {
        let c = read(&format!("\u{feff}{MIDDLEBURY}")).unwrap();
        assert_eq!(c.focal, 3979.911);
    }

    /// Each side is named under its own key, with the text as written and the range.
    #[test]
    fn image_sides_out_of_range_are_refused_as_written() {
        let size = |width: &str, height: &str| {
            let text = MIDDLEBURY
                .replace("width=2964", &format!("width={width}"))
                .replace("height=1988", &format!("height={height}"));
            let dir = TempDir::new("calib-size");
            let path = dir.join("calib.txt");
            std::fs::write(&path, text).unwrap();
            CalibrationFile::read(&path).map(|f| f.image_size)
        };
        let refusals = [
            ("2964", "-96", "key 'height': the image height '-96' is not a whole number in 1..=32768"),
            (
                "99999999999999999999",
                "1988",
                "key 'width': the image width '99999999999999999999' is not a whole number in 1..=32768",
            ),
            ("2964.5", "1988", "key 'width': the image width '2964.5'"),
            ("32769", "1988", "key 'width': the image width '32769'"),
        ];
        for (width, height, message) in refusals {
            let e = size(width, height).unwrap_err().to_string();
            assert!(e.contains(message), "{width} x {height}: {e}");
        }
        assert_eq!(size("32768", "1").unwrap(), Some(Size::new(1, 32768)));
    }
}
