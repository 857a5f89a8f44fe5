//! How well a confidence map ranks the errors: the sparsification curve.
//!
//! Remove the least confident fraction `i / S` of the scored pixels (i = 0 ..
//! S-1) and take the EPE of the rest; the area under that curve (AUC, the
//! mean of its S values) is low when the pixels with large errors are the
//! ones the confidence puts last. The optimal AUC ranks by the true error
//! instead: no confidence can do better, so the gap between the two is what
//! the confidence leaves to gain.

use serde::{Deserialize, Serialize};

use super::metrics::scored_pixels;
use crate::error::{Error, Result};
use crate::io::FloatMap;

/// Points on the curve: 0 %, 5 %, ..., 95 % of the pixels removed.
pub const STEPS: usize = 20;

/// The sparsification AUC of a confidence and the optimal one, in px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sparsification {
    pub auc: f64,
    pub optimal_auc: f64,
}

/// The AUC of `confidence` (higher = more trusted) against the errors of
/// `pred`, over the pixels [`super::error_counts`] scores; `None` when there
/// are none. Ties keep pixel order; a NaN confidence counts as the lowest.
pub fn sparsification(
    pred: &FloatMap,
    gt: &FloatMap,
    confidence: &FloatMap,
    mask: Option<&[bool]>,
    steps: usize,
) -> Result<Option<Sparsification>> {
    if confidence.size != pred.size || steps == 0 {
        return Err(Error::input(format!(
            "confidence is {} but the prediction is {} ({steps} steps)",
            confidence.size, pred.size
        )));
    }
    let mut pixels: Vec<(f32, f64)> = scored_pixels(pred, gt, mask)?
        .map(|(i, err)| (confidence.data[i], err as f64))
        .collect();
    if pixels.is_empty() {
        return Ok(None);
    }
    let key = |c: f32| if c.is_nan() { f32::NEG_INFINITY } else { c };
    pixels.sort_by(|a, b| key(b.0).total_cmp(&key(a.0)));
    let by_confidence: Vec<f64> = pixels.iter().map(|p| p.1).collect();
    let mut by_error = by_confidence.clone();
    by_error.sort_by(f64::total_cmp);
    Ok(Some(Sparsification {
        auc: area(&by_confidence, steps),
        optimal_auc: area(&by_error, steps),
    }))
}

/// The mean over `steps` of the mean of the first `ceil(n (steps - i) / steps)`
/// errors (the ones kept after removing `i / steps` from the end).
fn area(errors: &[f64], steps: usize) -> f64 {
    let n = errors.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for e in errors {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + e);
    }
    let total: f64 = (0..steps)
        .map(|i| {
            let keep = (n * (steps - i)).div_ceil(steps);
            prefix[keep] / keep as f64
        })
        .sum();
    total / steps as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::Size;

    fn map(data: &[f32]) -> FloatMap {
        FloatMap::disparity(Size::new(1, data.len()), data.to_vec()).unwrap()
    }

    #[test]
    fn four_pixels_by_hand() {
        // Errors 4, 3, 2, 1 (gt 10, pred 14, 13, 12, 11). Four steps keep 4, 3, 2, 1 pixels.
        let gt = map(&[10.0; 4]);
        let pred = map(&[14.0, 13.0, 12.0, 11.0]);
        // Confidence ranks the errors perfectly: kept errors {1,2,3,4}, {1,2,3}, {1,2}, {1}:
        // EPE 2.5, 2, 1.5, 1 -> AUC 7 / 4 = 1.75 = optimal.
        let good = map(&[0.1, 0.2, 0.3, 0.4]);
        let s = sparsification(&pred, &gt, &good, None, 4).unwrap().unwrap();
        assert_eq!((s.auc, s.optimal_auc), (1.75, 1.75));
        // Backwards: kept {4,3,2,1}, {4,3,2}, {4,3}, {4}: 2.5, 3, 3.5, 4 -> 13 / 4.
        let bad = map(&[0.9, 0.8, 0.7, 0.6]);
        let s = sparsification(&pred, &gt, &bad, None, 4).unwrap().unwrap();
        assert_eq!((s.auc, s.optimal_auc), (3.25, 1.75));
        // A constant confidence keeps pixel order: {4,3,2,1}, {4,3,2}, ... as above.
        let flat = map(&[0.5; 4]);
        assert_eq!(
            sparsification(&pred, &gt, &flat, None, 4)
                .unwrap()
                .unwrap()
                .auc,
            3.25
        );
    }

    #[test]
    fn uneven_steps_and_unscored_pixels() {
        // Errors 3, -, 1, 2 (pixel 1 has no ground truth). Two steps keep
        // ceil(3 * 2 / 2) = 3 and ceil(3 / 2) = 2 pixels.
        let gt = map(&[10.0, f32::INFINITY, 10.0, 10.0]);
        let pred = map(&[13.0, 0.0, 11.0, 12.0]);
        // Confidence order: pixel 2 (err 1), NaN at 0 last, pixel 3 (err 2) between.
        let conf = map(&[f32::NAN, 1.0, 0.9, 0.5]);
        let s = sparsification(&pred, &gt, &conf, None, 2).unwrap().unwrap();
        // Kept {1, 2, 3} -> 2, {1, 2} -> 1.5: AUC 1.75, here also optimal.
        assert_eq!((s.auc, s.optimal_auc), (1.75, 1.75));
        let none = map(&[f32::INFINITY; 4]);
        assert_eq!(sparsification(&pred, &none, &conf, None, 2).unwrap(), None);
        assert!(sparsification(&pred, &gt, &map(&[1.0]), None, 2).is_err());
        assert!(sparsification(&pred, &gt, &conf, None, 0).is_err());
    }
}
