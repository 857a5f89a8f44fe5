//! The quarter or half turn that shows the network a rectified pair as it
//! needs it: the first camera on the left, the epipolar lines on rows. A
//! vertical rig (baseline along y) turns by 90 degrees, a rig whose "right"
//! camera sits on the left of the other turns by 180.

use nalgebra::{Matrix3, Matrix3x4, Matrix4};

use crate::error::{Error, Result};
use crate::geometry::rig::Rectification;
use crate::io::Size;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    None,
    /// Counter-clockwise: the top row becomes the left column.
    Left,
    /// Clockwise: the bottom row becomes the left column.
    Right,
    Half,
}

impl Turn {
    /// The turn that puts the second camera of `rectification` at the right
    /// of the first, from the sign and the axis of `P2`'s translation.
    pub fn of(rectification: &Rectification) -> Result<Turn> {
        let offset = rectification.p2.column(3) - rectification.p1.column(3);
        let (along_x, along_y) = (offset.x, offset.y);
        if !(along_x.is_finite() && along_y.is_finite()) || (along_x == 0.0 && along_y == 0.0) {
            return Err(Error::input(format!(
                "P2's translation ({along_x}, {along_y}) gives no baseline"
            )));
        }
        Ok(if along_x.abs() >= along_y.abs() {
            if along_x < 0.0 {
                Turn::None
            } else {
                Turn::Half
            }
        } else if along_y < 0.0 {
            Turn::Left
        } else {
            Turn::Right
        })
    }

    /// The size of a `size` image once turned.
    pub fn size(self, size: Size) -> Size {
        match self {
            Turn::None | Turn::Half => size,
            Turn::Left | Turn::Right => Size::new(size.width, size.height),
        }
    }

    /// The turn that undoes this one.
    pub fn inverse(self) -> Turn {
        match self {
            Turn::Left => Turn::Right,
            Turn::Right => Turn::Left,
            same => same,
        }
    }

    /// For each pixel of the turned `size` image (rows top to bottom), the
    /// index of the pixel it shows in the unturned one.
    pub fn layout(self, size: Size) -> Vec<usize> {
        let turned = self.size(size);
        let (w, h) = (size.width, size.height);
        let mut layout = Vec::with_capacity(w * h);
        for y in 0..turned.height {
            for x in 0..turned.width {
                let (sx, sy) = match self {
                    Turn::None => (x, y),
                    Turn::Left => (w - 1 - y, x),
                    Turn::Right => (y, h - 1 - x),
                    Turn::Half => (w - 1 - x, h - 1 - y),
                };
                layout.push(sy * w + sx);
            }
        }
        layout
    }

    /// `values` of a `size` image (one per pixel), turned.
    pub fn apply<T: Copy>(self, size: Size, values: &[T]) -> Vec<T> {
        self.layout(size).into_iter().map(|i| values[i]).collect()
    }

    /// The pixel coordinates of the turned image from the unturned ones.
    fn pixels(self, size: Size) -> Matrix3<f64> {
        let (w, h) = ((size.width - 1) as f64, (size.height - 1) as f64);
        match self {
            Turn::None => Matrix3::identity(),
            Turn::Left => Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, w, 0.0, 0.0, 1.0),
            Turn::Right => Matrix3::new(0.0, -1.0, h, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            Turn::Half => Matrix3::new(-1.0, 0.0, w, 0.0, -1.0, h, 0.0, 0.0, 1.0),
        }
    }

    /// The rectification of the turned images: the rectified frames turned
    /// about their optical axis, the projections in the turned pixels.
    pub fn rectification(self, r: &Rectification, size: Size) -> Rectification {
        let pixels = self.pixels(size);
        let mut spin = pixels;
        spin[(0, 2)] = 0.0;
        spin[(1, 2)] = 0.0;
        let mut unspin = Matrix4::identity();
        unspin
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&spin.transpose());
        let project = |p: &Matrix3x4<f64>| pixels * p * unspin;
        Rectification {
            r1: spin * r.r1,
            r2: spin * r.r2,
            p1: project(&r.p1),
            p2: project(&r.p2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turns_undo_and_move_pixels_as_their_matrices_say() {
        let size = Size::new(2, 3);
        let values: Vec<usize> = (0..6).collect();
        for turn in [Turn::None, Turn::Left, Turn::Right, Turn::Half] {
            let turned = turn.apply(size, &values);
            assert_eq!(
                turn.inverse().apply(turn.size(size), &turned),
                values,
                "{turn:?}"
            );
            let m = turn.pixels(size);
            for (i, &source) in turned.iter().enumerate() {
                let w = turn.size(size).width;
                let (x, y) = ((source % 3) as f64, (source / 3) as f64);
                let p = m * nalgebra::Vector3::new(x, y, 1.0);
                assert_eq!((p.x, p.y), ((i % w) as f64, (i / w) as f64), "{turn:?}");
            }
        }
        assert_eq!(Turn::Left.apply(size, &values), [2, 5, 1, 4, 0, 3]);
    }
}
