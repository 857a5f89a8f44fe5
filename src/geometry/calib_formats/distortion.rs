//! Distortion models by the names calibration tools write.

use crate::geometry::rig::Distortion;

impl Distortion {
    /// The model `name` (ROS `plumb_bob`, `rational_polynomial`,
    /// `equidistant`; Kalibr `radtan`, `equidistant`; OpenCV `fisheye`;
    /// `none` or `""` for none) with its coefficients in the tool's order.
    /// Radial-tangential and rational coefficients that are all zero are
    /// [`Distortion::None`]; a fisheye lens stays one. The error is the
    /// message, for the reader to put behind the file and the key.
    pub fn from_model(name: &str, coeffs: &[f64]) -> Result<Distortion, String> {
        let all_zero = coeffs.iter().all(|&c| c == 0.0);
        let wrong = |expected: &str| {
            format!(
                "the {name} distortion model takes {expected} coefficients, got {}",
                coeffs.len()
            )
        };
        match name.to_ascii_lowercase().as_str() {
            "plumb_bob" | "radtan" | "radial-tangential" => match *coeffs {
                _ if !(4..=5).contains(&coeffs.len()) => Err(wrong("4 or 5 (k1 k2 p1 p2 [k3])")),
                _ if all_zero => Ok(Distortion::None),
                [k1, k2, p1, p2] => Ok(Distortion::RadialTangential([k1, k2, p1, p2, 0.0])),
                _ => Ok(Distortion::RadialTangential(fixed(coeffs))),
            },
            "rational_polynomial" => match coeffs.len() {
                8 if all_zero => Ok(Distortion::None),
                8 => Ok(Distortion::Rational(fixed(coeffs))),
                _ => Err(wrong("8 (k1 k2 p1 p2 k3 k4 k5 k6)")),
            },
            "equidistant" | "fisheye" => match coeffs.len() {
                4 => Ok(Distortion::Fisheye(fixed(coeffs))),
                _ => Err(wrong("4 (k1 k2 k3 k4)")),
            },
            "none" | "" if all_zero => Ok(Distortion::None),
            "none" | "" => Err(format!(
                "no distortion model is named, but the coefficients {coeffs:?} are not zero"
            )),
            _ => Err(format!(
                "unknown distortion model '{name}' (known: plumb_bob, radtan, \
                 rational_polynomial, equidistant, fisheye, none)"
            )),
        }
    }

    /// OpenCV's own reading of a coefficient vector, by its length: 4 or 5
    /// radial-tangential, 8 rational. OpenCV's 12 and 14 (thin prism,
    /// tilted sensor) are not modelled.
    pub(super) fn from_opencv(coeffs: &[f64]) -> Result<Distortion, String> {
        match coeffs.len() {
            0 => Distortion::from_model("none", coeffs),
            4 | 5 => Distortion::from_model("plumb_bob", coeffs),
            8 => Distortion::from_model("rational_polynomial", coeffs),
            n => Err(format!(
                "{n} distortion coefficients: OpenCV's models with 4, 5 or 8 are \
                 read (12 and 14, thin prism and tilted sensor, are not)"
            )),
        }
    }

    /// The coefficients in OpenCV's order, as many as the model has.
    pub fn coefficients(&self) -> &[f64] {
        match self {
            Distortion::None => &[],
            Distortion::RadialTangential(c) => c,
            Distortion::Rational(c) => c,
            Distortion::Fisheye(c) => c,
        }
    }
}

/// The first `N` coefficients; the caller has checked the length.
fn fixed<const N: usize>(coeffs: &[f64]) -> [f64; N] {
    let mut out = [0.0; N];
    out.copy_from_slice(&coeffs[..N]);
    out
}
