//! Left-right consistency: a left pixel's match is kept when the right view's
//! disparity at the matched position points back to it. Occluded pixels (seen
//! by one camera only) and most mismatches fail the check.

use crate::error::{Error, Result};
use crate::io::FloatMap;

/// True where left pixel x with disparity d satisfies `|d - d_R(x - d)| <=
/// max_diff`, `d_R` read by linear interpolation between the two nearest
/// right pixels. A match outside the right image, or a non-finite value, is
/// inconsistent.
pub fn consistency_mask(left: &FloatMap, right: &FloatMap, max_diff: f32) -> Result<Vec<bool>> {
    if !(max_diff.is_finite() && max_diff >= 0.0) {
        return Err(Error::input(format!(
            "the left-right tolerance must be a finite number of pixels >= 0, got {max_diff}"
        )));
    }
    if left.size != right.size {
        return Err(Error::input(format!(
            "left disparity is {} but right disparity is {}",
            left.size, right.size
        )));
    }
    let mut mask = Vec::with_capacity(left.data.len());
    for y in 0..left.size.height {
        let right_row = right.row(y);
        for (x, &d) in left.row(y).iter().enumerate() {
            let back = interpolate(right_row, x as f32 - d);
            mask.push(back.is_some_and(|b| (d - b).abs() <= max_diff));
        }
    }
    Ok(mask)
}

/// `row` at fractional position `x`, linear between neighbours; `None`
/// outside `0..=len-1` or where a value used is not finite.
fn interpolate(row: &[f32], x: f32) -> Option<f32> {
    if !(x >= 0.0 && x <= (row.len() - 1) as f32) {
        return None;
    }
    let i = (x.floor() as usize).min(row.len() - 1);
    let t = x - i as f32;
    let value = if t == 0.0 {
        row[i]
    } else {
        row[i] * (1.0 - t) + row[i + 1] * t
    };
    value.is_finite().then_some(value)
}

/// `map` with the pixels where `valid` is false set to `inf` (the Middlebury
/// "unknown"; the KITTI PNG writer turns it into 0).
pub fn invalidate(map: &mut FloatMap, valid: &[bool]) {
    for (d, &ok) in map.data.iter_mut().zip(valid) {
        if !ok {
            *d = f32::INFINITY;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::Size;

    fn row(values: &[f32]) -> FloatMap {
        FloatMap::disparity(Size::new(1, values.len()), values.to_vec()).unwrap()
    }

    #[test]
    fn a_consistent_shift_passes_except_at_the_border() {
        // Constant disparity 2: left x matches right x - 2, whose disparity
        // is 2 again. Left pixels 0 and 1 would match outside the image.
        let left = row(&[2.0; 6]);
        let right = row(&[2.0; 6]);
        let mask = consistency_mask(&left, &right, 1.0).unwrap();
        assert_eq!(mask, [false, false, true, true, true, true]);
    }

    #[test]
    fn occlusion_fails_the_check() {
        // Background at d = 1, a foreground object at d = 3 on left x = 5, 6
        // (right x = 2, 3). Left x = 3, 4 are background the object hides
        // from the right camera: they land on it and read 3, not 1.
        let left = row(&[1.0, 1.0, 1.0, 1.0, 1.0, 3.0, 3.0, 1.0]);
        let right = row(&[1.0, 1.0, 3.0, 3.0, 1.0, 1.0, 1.0, 1.0]);
        let mask = consistency_mask(&left, &right, 1.0).unwrap();
        assert_eq!(mask, [false, true, true, false, false, true, true, true]);
    }

    #[test]
    fn subpixel_matches_are_interpolated() {
        // Left x = 3, d = 1.5 -> right x = 1.5, halfway between 1.0 and 2.0:
        // d_R = 1.5 exactly. With tolerance 0.4: 1.5 vs 1.5 passes.
        // Left x = 4, d = 2.25 -> right x = 1.75 -> d_R = 1.75, |diff| = 0.5 fails.
        let right = row(&[0.0, 1.0, 2.0, 0.0, 0.0]);
        let left = row(&[0.0, 5.0, 9.0, 1.5, 2.25]);
        let mask = consistency_mask(&left, &right, 0.4).unwrap();
        assert_eq!(mask, [true, false, false, true, false]);
        // The tolerance is inclusive: |2.25 - 1.75| = 0.5 <= 0.5.
        assert!(consistency_mask(&left, &right, 0.5).unwrap()[4]);
    }

    #[test]
    fn non_finite_and_bad_tolerances() {
        let left = row(&[0.0, f32::NAN, 1.0]);
        let right = row(&[f32::INFINITY, 0.0, 0.0]);
        // x = 0 reads inf, x = 1 has no disparity, x = 2 reads 0 != 1.
        assert_eq!(
            consistency_mask(&left, &right, 0.5).unwrap(),
            [false, false, false]
        );
        for bad in [-1.0, f32::NAN, f32::INFINITY] {
            assert!(consistency_mask(&left, &right, bad).is_err());
        }
        assert!(consistency_mask(&left, &row(&[0.0; 2]), 1.0).is_err());
    }

    #[test]
    fn invalidate_sets_inf() {
        let mut map = row(&[1.0, 2.0, 3.0]);
        invalidate(&mut map, &[true, false, true]);
        assert_eq!(map.data, [1.0, f32::INFINITY, 3.0]);
    }
}
