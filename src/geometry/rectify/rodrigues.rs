//! Rotation vectors (axis times angle) to and from rotation matrices, as
//! `cv2.Rodrigues` computes them: the matrix is first replaced by the nearest
//! rotation, and an angle under about 1e-5 rad reads as no rotation at all.

use nalgebra::{Matrix3, Vector3};

/// The rotation of `angle = |v|` about `v`.
pub fn matrix(v: &Vector3<f64>) -> Matrix3<f64> {
    let angle = v.norm();
    if angle < f64::EPSILON {
        return Matrix3::identity();
    }
    let axis = v / angle;
    let (s, c) = angle.sin_cos();
    let cross = Matrix3::new(
        0.0, -axis.z, axis.y, //
        axis.z, 0.0, -axis.x, //
        -axis.y, axis.x, 0.0,
    );
    Matrix3::identity() * c + axis * axis.transpose() * (1.0 - c) + cross * s
}

/// The rotation vector of `r`, or `None` where `r` is too far from a
/// rotation for its nearest rotation to be found.
pub fn vector(r: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let svd = r.svd(true, true);
    let r = svd.u? * svd.v_t?;
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let s = (v.norm_squared() * 0.25).sqrt();
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let angle = c.acos();
    if s >= 1e-5 {
        return Some(v * (angle / (2.0 * s)));
    }
    if c > 0.0 {
        return Some(Vector3::zeros());
    }
    Some(half_turn(&r, angle))
}

/// The vector of a rotation by about 180 degrees, where the skew part is
/// too small to give the axis: the axis from the diagonal, signed by the
/// off-diagonal terms.
fn half_turn(r: &Matrix3<f64>, angle: f64) -> Vector3<f64> {
    let axis = |i: usize| ((r[(i, i)] + 1.0) * 0.5).max(0.0).sqrt();
    let sign = |negative: bool| if negative { -1.0 } else { 1.0 };
    let mut v = Vector3::new(
        axis(0),
        axis(1) * sign(r[(0, 1)] < 0.0),
        axis(2) * sign(r[(0, 2)] < 0.0),
    );
    if v.x.abs() < v.y.abs() && v.x.abs() < v.z.abs() && (r[(1, 2)] > 0.0) != (v.y * v.z > 0.0) {
        v.z = -v.z;
    }
    v * (angle / v.norm())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_inverts_matrix() {
        for v in [
            Vector3::new(0.02, -0.03, 0.015),
            Vector3::new(1.0, 2.0, -0.5),
            Vector3::new(0.0, 0.0, 3.0),
        ] {
            let back = vector(&matrix(&v)).unwrap();
            assert!((back - v).norm() < 1e-9, "{v} came back as {back}");
        }
        assert_eq!(vector(&Matrix3::identity()), Some(Vector3::zeros()));
        let half = vector(&matrix(&Vector3::new(0.0, std::f64::consts::PI, 0.0))).unwrap();
        assert!((half.norm() - std::f64::consts::PI).abs() < 1e-9 && half.y.abs() > 3.0);
    }
}
