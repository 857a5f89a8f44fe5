//! Rectified stereo calibration: what turns a disparity into depth, read from
//! a Middlebury 2014 `calib.txt`, a KITTI `calib_cam_to_cam.txt`, or given by
//! hand.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Result};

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

impl Calibration {
    /// Reads a KITTI `calib_cam_to_cam.txt` (recognised by its `P_rect_02`)
    /// or else a Middlebury 2014 `calib.txt`.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = crate::io::read_text(path, crate::io::MAX_TEXT_BYTES)?;
        let calib = if text.contains("P_rect_02") {
            Self::parse_kitti(&text, path)?
        } else {
            Self::parse_middlebury(&text, path)?
        };
        calib
            .validate()
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(calib)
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

    /// `cam0=[f 0 cx; 0 f cy; 0 0 1]`, `cam1` likewise, `doffs`, `baseline` (mm).
    fn parse_middlebury(text: &str, path: &Path) -> Result<Self> {
        let fields: HashMap<&str, &str> = text
            .lines()
            .filter_map(|l| l.split_once('='))
            .map(|(k, v)| (k.trim(), v.trim()))
            .collect();
        let get = |key: &str| {
            fields
                .get(key)
                .copied()
                .ok_or_else(|| Error::format(path, format!("missing key '{key}'")))
        };
        let cam0 = numbers(get("cam0")?.trim_matches(['[', ']']), "cam0", path)?;
        let [f, _, cx, _, _, cy, _, _, _] = cam0[..] else {
            return Err(Error::format(
                path,
                "key 'cam0': expected a 3x3 matrix [f 0 cx; 0 f cy; 0 0 1]",
            ));
        };
        Ok(Calibration {
            focal: f,
            cx,
            cy,
            baseline: number(get("baseline")?, "baseline", path)?,
            millimetres_per_unit: 1.0,
            doffs: number(get("doffs")?, "doffs", path)?,
        })
    }

    /// `P_rect_02` and `P_rect_03`, 3x4 row-major `[f 0 cx -f t; 0 f cy 0; 0 0 1 0]`:
    /// the baseline is the difference of the two `-f t` entries over f, in metres.
    fn parse_kitti(text: &str, path: &Path) -> Result<Self> {
        let matrix = |key: &str| -> Result<Vec<f64>> {
            let line = text
                .lines()
                .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
                .ok_or_else(|| Error::format(path, format!("missing key '{key}'")))?;
            let m = numbers(line, key, path)?;
            if m.len() != 12 {
                return Err(Error::format(
                    path,
                    format!("key '{key}': expected 12 numbers (3x4), got {}", m.len()),
                ));
            }
            Ok(m)
        };
        let (left, right) = (matrix("P_rect_02")?, matrix("P_rect_03")?);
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
}

fn number(text: &str, key: &str, path: &Path) -> Result<f64> {
    text.trim()
        .parse()
        .map_err(|_| Error::format(path, format!("key '{key}': '{text}' is not a number")))
}

/// Whitespace- or `;`-separated numbers.
fn numbers(text: &str, key: &str, path: &Path) -> Result<Vec<f64>> {
    text.split(|c: char| c.is_whitespace() || c == ';')
        .filter(|t| !t.is_empty())
        .map(|t| number(t, key, path))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::testutil::TempDir;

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
}
