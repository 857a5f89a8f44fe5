//! The size of an image or map, in the (height, width) order of the tensors.

use std::fmt;

/// Rows and columns of an image or map. Named fields, so that no caller has
/// to remember whether a pair is (width, height) or (height, width).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Size {
    pub height: usize,
    pub width: usize,
}

impl Size {
    pub const fn new(height: usize, width: usize) -> Self {
        Size { height, width }
    }

    /// `height * width`, or `None` on overflow.
    pub fn pixels(self) -> Option<usize> {
        self.height.checked_mul(self.width)
    }

    /// Whether either side is 0.
    pub fn is_empty(self) -> bool {
        self.height == 0 || self.width == 0
    }
}

/// `WIDTHxHEIGHT`, the way image sizes are written.
impl fmt::Display for Size {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_and_display() {
        let size = Size::new(2, 3);
        assert_eq!(size.pixels(), Some(6));
        assert_eq!(size.to_string(), "3x2");
        assert!(!size.is_empty() && Size::new(0, 3).is_empty());
        assert_eq!(Size::new(usize::MAX, 2).pixels(), None);
    }
}
