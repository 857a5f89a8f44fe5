//! The two lens models of `cv2` and `cv2.fisheye`: from a normalised ray
//! to a raw pixel (what the undistort maps hold), and back (what the
//! rectification's outline and `unrectify` need).

use crate::geometry::rig::{Camera, Distortion};

/// A camera's intrinsics and lens, in the form the maps evaluate. The skew
/// term of the camera matrix is not used, as `cv2.initUndistortRectifyMap`
/// does not use it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub model: Model,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Model {
    /// k1 k2 p1 p2 k3 k4 k5 k6 (zeros where the file has fewer).
    Pinhole([f64; 8]),
    /// k1 k2 k3 k4 of the equidistant model.
    Fisheye([f64; 4]),
}

impl Lens {
    pub fn new(camera: &Camera) -> Lens {
        let k = &camera.matrix;
        let model = match &camera.distortion {
            Distortion::None => Model::Pinhole([0.0; 8]),
            Distortion::RadialTangential(c) => {
                let mut all = [0.0; 8];
                all[..5].copy_from_slice(c);
                Model::Pinhole(all)
            }
            Distortion::Rational(c) => Model::Pinhole(*c),
            Distortion::Fisheye(c) => Model::Fisheye(*c),
        };
        Lens {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            model,
        }
    }

    pub fn is_fisheye(&self) -> bool {
        matches!(self.model, Model::Fisheye(_))
    }

    /// The raw pixel that sees the ray `(x, y, 1)`. Rays behind a fisheye
    /// camera (`w <= 0` before the division) go to infinity, as in
    /// `cv2.fisheye`; the pinhole model divides whatever the sign.
    pub fn project(&self, x: f64, y: f64, w: f64) -> (f64, f64) {
        match self.model {
            Model::Pinhole(k) => {
                let (x, y) = (x / w, y / w);
                let (dx, dy) = distort_pinhole(&k, x, y);
                (self.fx * dx + self.cx, self.fy * dy + self.cy)
            }
            Model::Fisheye(k) => {
                if w <= 0.0 {
                    let away = |v: f64| {
                        if v > 0.0 {
                            f64::NEG_INFINITY
                        } else {
                            f64::INFINITY
                        }
                    };
                    return (away(x), away(y));
                }
                let (x, y) = (x / w, y / w);
                let scale = fisheye_scale(&k, x, y);
                (self.fx * x * scale + self.cx, self.fy * y * scale + self.cy)
            }
        }
    }

    /// The normalised ray of a raw pixel, as `cv2.undistortPoints` finds it
    /// with its default criteria (5 fixed-point steps for the pinhole model,
    /// up to 10 Newton steps for fisheye): what `cv2.stereoRectify` uses.
    /// `None` where the fisheye solve does not converge.
    pub fn unproject_as_opencv(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x, y) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        match self.model {
            Model::Pinhole(k) => Some(undistort_pinhole(&k, x, y, 5)),
            Model::Fisheye(k) => undistort_fisheye(&k, x, y, 10),
        }
    }

    /// The normalised ray of a raw pixel, solved until it reprojects onto the
    /// pixel within 1e-4 px; `None` where it does not (far outside the
    /// region the lens model describes).
    pub fn unproject(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x0, y0) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let (x, y) = match self.model {
            Model::Pinhole(k) => undistort_pinhole(&k, x0, y0, 100),
            Model::Fisheye(k) => undistort_fisheye(&k, x0, y0, 50)?,
        };
        let (pu, pv) = self.project(x, y, 1.0);
        ((pu - u).hypot(pv - v) < 1e-4).then_some((x, y))
    }
}

/// The distorted normalised point of `(x, y)` under OpenCV's rational model.
fn distort_pinhole(k: &[f64; 8], x: f64, y: f64) -> (f64, f64) {
    let (x2, y2) = (x * x, y * y);
    let r2 = x2 + y2;
    let xy2 = 2.0 * x * y;
    let radial = (1.0 + ((k[4] * r2 + k[1]) * r2 + k[0]) * r2)
        / (1.0 + ((k[7] * r2 + k[6]) * r2 + k[5]) * r2);
    (
        x * radial + k[2] * xy2 + k[3] * (r2 + 2.0 * x2),
        y * radial + k[2] * (r2 + 2.0 * y2) + k[3] * xy2,
    )
}

/// `theta_d / r` of the equidistant model at `(x, y)` (1 on the axis).
fn fisheye_scale(k: &[f64; 4], x: f64, y: f64) -> f64 {
    let r = (x * x + y * y).sqrt();
    if r == 0.0 {
        return 1.0;
    }
    let theta = r.atan();
    let t2 = theta * theta;
    let (t4, t6, t8) = (t2 * t2, t2 * t2 * t2, t2 * t2 * t2 * t2);
    theta * (1.0 + k[0] * t2 + k[1] * t4 + k[2] * t6 + k[3] * t8) / r
}

/// OpenCV's fixed-point inversion of [`distort_pinhole`]: `steps` rounds of
/// `x = (x0 - tangential(x)) / radial(x)`, stopping where the radial factor
/// turns negative (then the undistorted start is kept).
fn undistort_pinhole(k: &[f64; 8], x0: f64, y0: f64, steps: usize) -> (f64, f64) {
    let (mut x, mut y) = (x0, y0);
    for _ in 0..steps {
        let r2 = x * x + y * y;
        let inverse_radial = (1.0 + ((k[7] * r2 + k[6]) * r2 + k[5]) * r2)
            / (1.0 + ((k[4] * r2 + k[1]) * r2 + k[0]) * r2);
        if inverse_radial < 0.0 {
            return (x0, y0);
        }
        let dx = 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x);
        let dy = k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y;
        x = (x0 - dx) * inverse_radial;
        y = (y0 - dy) * inverse_radial;
    }
    (x, y)
}

/// `cv2.fisheye.undistortPoints`' Newton solve of `theta_d = theta (1 + k1
/// theta^2 + ...)` (stopping at a step under 1e-8), with `theta_d` clipped
/// to 90 degrees; `None` where it does not converge or `theta` flips sign.
fn undistort_fisheye(k: &[f64; 4], x0: f64, y0: f64, steps: usize) -> Option<(f64, f64)> {
    const EPSILON: f64 = 1e-8;
    let theta_d = (x0 * x0 + y0 * y0).sqrt().min(std::f64::consts::FRAC_PI_2);
    if theta_d <= EPSILON {
        return Some((x0, y0));
    }
    let mut theta = theta_d;
    let mut converged = false;
    for _ in 0..steps {
        let t2 = theta * theta;
        let (a, b, c, d) = (
            k[0] * t2,
            k[1] * t2 * t2,
            k[2] * t2 * t2 * t2,
            k[3] * t2 * t2 * t2 * t2,
        );
        let fix = (theta * (1.0 + a + b + c + d) - theta_d)
            / (1.0 + 3.0 * a + 5.0 * b + 7.0 * c + 9.0 * d);
        theta -= fix;
        if fix.abs() < EPSILON {
            converged = true;
            break;
        }
    }
    if !converged || theta < 0.0 {
        return None;
    }
    let scale = theta.tan() / theta_d;
    Some((x0 * scale, y0 * scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn lens(distortion: Distortion) -> Lens {
        let matrix = Matrix3::new(300.0, 0.0, 160.0, 0.0, 310.0, 120.0, 0.0, 0.0, 1.0);
        Lens::new(&Camera { matrix, distortion })
    }

    #[test]
    fn unproject_inverts_project() {
        for l in [
            lens(Distortion::RadialTangential([
                -0.2, 0.05, 0.001, -0.002, 0.01,
            ])),
            lens(Distortion::Rational([
                -0.2, 0.05, 0.001, -0.002, 0.01, 0.1, 0.02, 0.003,
            ])),
            lens(Distortion::Fisheye([0.05, -0.01, 0.002, -0.001])),
        ] {
            for (u, v) in [(0.0, 0.0), (319.0, 239.0), (160.0, 120.0), (40.0, 200.0)] {
                let (x, y) = l.unproject(u, v).expect("inside the lens' range");
                let (pu, pv) = l.project(x, y, 1.0);
                assert!(
                    (pu - u).abs() < 1e-4 && (pv - v).abs() < 1e-4,
                    "{u},{v} -> {pu},{pv}"
                );
            }
        }
    }
}
