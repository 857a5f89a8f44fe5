//! Error counts per image, the metrics derived from them, and dataset averages.
//!
//! The bad-N metrics are indexed by [`THRESHOLDS`]: one array entry per
//! threshold in [`ErrorCounts::over`], [`Metrics::bad`] and the per-image
//! sums, so that adding a threshold is one edit. In JSON each entry is its own
//! field, named from its threshold (`over_1px`, `bad1`), as it always was.

use std::fmt;
use std::marker::PhantomData;

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::FloatMap;

/// Thresholds of the bad-N metrics, in pixels (error strictly greater counts).
pub const THRESHOLDS: [f32; 4] = [1.0, 2.0, 3.0, 4.0];

/// The JSON name of the count of pixels over `threshold`: `over_1px`.
pub fn over_name(threshold: f32) -> String {
    format!("over_{threshold}px")
}

/// The JSON name of the bad-N metric of `threshold`: `bad1`.
pub fn bad_name(threshold: f32) -> String {
    format!("bad{threshold}")
}

/// One value per entry of [`THRESHOLDS`].
pub type PerThreshold<T> = [T; THRESHOLDS.len()];

/// Raw counts for one image (or many, merged): what every metric derives from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorCounts {
    /// Pixels scored.
    pub valid_pixels: u64,
    /// Pixels with valid ground truth whose prediction was NaN or infinite.
    pub non_finite_predictions: u64,
    /// Sum of |prediction - ground truth| over scored pixels.
    pub abs_error_sum: f64,
    /// Scored pixels with error > `THRESHOLDS[i]`; JSON `over_1px`..
    #[serde(flatten, with = "over_fields")]
    pub over: PerThreshold<u64>,
    /// KITTI D1 outliers: error > 3 px and > 5 % of the ground truth.
    pub d1_outliers: u64,
}

impl ErrorCounts {
    /// Adds `other`'s counts (pooling pixels of several images).
    pub fn merge(&mut self, other: &ErrorCounts) {
        self.valid_pixels += other.valid_pixels;
        self.non_finite_predictions += other.non_finite_predictions;
        self.abs_error_sum += other.abs_error_sum;
        for (mine, theirs) in self.over.iter_mut().zip(other.over) {
            *mine += theirs;
        }
        self.d1_outliers += other.d1_outliers;
    }

    /// Metrics over these pixels; all NaN when no pixel was scored.
    pub fn metrics(&self) -> Metrics {
        let n = self.valid_pixels as f64;
        let pct = |k: u64| 100.0 * k as f64 / n;
        Metrics {
            valid_pixels: self.valid_pixels,
            epe: self.abs_error_sum / n,
            bad: self.over.map(pct),
            d1_all: pct(self.d1_outliers),
        }
    }

    fn add_pixel(&mut self, pred: f32, gt: f32) {
        let err = (pred - gt).abs();
        self.valid_pixels += 1;
        self.abs_error_sum += err as f64;
        for (count, threshold) in self.over.iter_mut().zip(THRESHOLDS) {
            *count += (err > threshold) as u64;
        }
        self.d1_outliers += (err > 3.0 && err > 0.05 * gt) as u64;
    }
}

/// End-point error in px and bad-N / D1-all in percent of scored pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    pub valid_pixels: u64,
    pub epe: f64,
    /// Percent of scored pixels with error > `THRESHOLDS[i]`; JSON `bad1`..
    #[serde(flatten, serialize_with = "bad_fields")]
    pub bad: PerThreshold<f64>,
    pub d1_all: f64,
}

impl Metrics {
    /// Every metric with its JSON name, in the JSON's order (valid_pixels aside).
    pub fn named(&self) -> Vec<(String, f64)> {
        let bad = THRESHOLDS.iter().zip(self.bad);
        std::iter::once(("epe".to_string(), self.epe))
            .chain(bad.map(|(&t, v)| (bad_name(t), v)))
            .chain([("d1_all".to_string(), self.d1_all)])
            .collect()
    }
}

/// (De)serializes a [`PerThreshold`] as one field per threshold, named by `name`.
mod keyed {
    use super::*;

    pub fn serialize<T: Serialize, S: Serializer>(
        values: &PerThreshold<T>,
        name: fn(f32) -> String,
        s: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(values.len()))?;
        for (&t, v) in THRESHOLDS.iter().zip(values) {
            map.serialize_entry(&name(t), v)?;
        }
        map.end()
    }

    pub fn deserialize<'de, T, D>(
        name: fn(f32) -> String,
        d: D,
    ) -> std::result::Result<PerThreshold<T>, D::Error>
    where
        T: Deserialize<'de> + Copy + Default,
        D: Deserializer<'de>,
    {
        d.deserialize_map(Fields(name, PhantomData))
    }

    struct Fields<T>(fn(f32) -> String, PhantomData<T>);

    impl<'de, T: Deserialize<'de> + Copy + Default> Visitor<'de> for Fields<T> {
        type Value = PerThreshold<T>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            let names: Vec<String> = THRESHOLDS.map(self.0).into();
            write!(f, "the fields {}", names.join(", "))
        }

        fn visit_map<A: MapAccess<'de>>(
            self,
            mut map: A,
        ) -> std::result::Result<Self::Value, A::Error> {
            let names = THRESHOLDS.map(self.0);
            let mut values: [Option<T>; THRESHOLDS.len()] = [None; THRESHOLDS.len()];
            while let Some(key) = map.next_key::<String>()? {
                match names.iter().position(|n| *n == key) {
                    Some(i) => values[i] = Some(map.next_value()?),
                    None => {
                        map.next_value::<de::IgnoredAny>()?;
                    }
                }
            }
            let mut out = [T::default(); THRESHOLDS.len()];
            for ((slot, value), name) in out.iter_mut().zip(values).zip(&names) {
                *slot =
                    value.ok_or_else(|| de::Error::custom(format!("missing field `{name}`")))?;
            }
            Ok(out)
        }
    }
}

mod over_fields {
    use super::*;

    pub fn serialize<S: Serializer>(
        v: &PerThreshold<u64>,
        s: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        keyed::serialize(v, over_name, s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> std::result::Result<PerThreshold<u64>, D::Error> {
        keyed::deserialize(over_name, d)
    }
}

fn bad_fields<S: Serializer>(v: &PerThreshold<f64>, s: S) -> std::result::Result<S::Ok, S::Error> {
    keyed::serialize(v, bad_name, s)
}

/// Counts the errors of `pred` against `gt` (same size). `mask`, if given,
/// has one entry per pixel; false excludes the pixel.
pub fn error_counts(pred: &FloatMap, gt: &FloatMap, mask: Option<&[bool]>) -> Result<ErrorCounts> {
    check_sizes(pred, gt, mask)?;
    let mut counts = ErrorCounts::default();
    for (i, (&p, &g)) in pred.data.iter().zip(&gt.data).enumerate() {
        if !gt_valid(g, mask, i) {
            continue;
        }
        if p.is_finite() {
            counts.add_pixel(p, g);
        } else {
            counts.non_finite_predictions += 1;
        }
    }
    Ok(counts)
}

/// The pixels [`error_counts`] scores, as (index, |pred - gt|).
pub(crate) fn scored_pixels<'a>(
    pred: &'a FloatMap,
    gt: &'a FloatMap,
    mask: Option<&'a [bool]>,
) -> Result<impl Iterator<Item = (usize, f32)> + 'a> {
    check_sizes(pred, gt, mask)?;
    Ok(pred
        .data
        .iter()
        .zip(&gt.data)
        .enumerate()
        .filter(move |&(i, (p, &g))| gt_valid(g, mask, i) && p.is_finite())
        .map(|(i, (p, g))| (i, (p - g).abs())))
}

fn gt_valid(g: f32, mask: Option<&[bool]>, i: usize) -> bool {
    g.is_finite() && g > 0.0 && mask.is_none_or(|m| m[i])
}

fn check_sizes(pred: &FloatMap, gt: &FloatMap, mask: Option<&[bool]>) -> Result<()> {
    if pred.size != gt.size {
        return Err(Error::input(format!(
            "prediction is {} but ground truth is {}",
            pred.size, gt.size
        )));
    }
    pred.validate()?;
    gt.validate()?;
    if let Some(m) = mask {
        if m.len() != gt.data.len() {
            return Err(Error::input(format!(
                "validity mask has {} entries for {} pixels",
                m.len(),
                gt.data.len()
            )));
        }
    }
    Ok(())
}

/// A validity mask keeping ground truth below `max` (the original scores
/// Scene Flow with `max` 192, ETH3D 512, Middlebury 1000).
pub fn max_disparity_mask(gt: &FloatMap, max: f32) -> Vec<bool> {
    gt.data.iter().map(|&g| g < max).collect()
}

/// Sums of each per-image metric over the scored images.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct MetricSums {
    epe: f64,
    bad: PerThreshold<f64>,
    d1_all: f64,
}

impl MetricSums {
    fn add(&mut self, epe: f64, bad: &PerThreshold<f64>, d1_all: f64) {
        self.epe += epe;
        for (sum, v) in self.bad.iter_mut().zip(bad) {
            *sum += v;
        }
        self.d1_all += d1_all;
    }

    fn mean(&self, images: u64, valid_pixels: u64) -> Metrics {
        let n = images as f64;
        Metrics {
            valid_pixels,
            epe: self.epe / n,
            bad: self.bad.map(|s| s / n),
            d1_all: self.d1_all / n,
        }
    }
}

/// Running dataset averages; feed it one [`ErrorCounts`] per image.
/// Serializes as its [`DatasetSummary`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DatasetMetrics {
    images: u64,
    scored_images: u64,
    sums: MetricSums,
    totals: ErrorCounts,
}

/// What a dataset evaluation reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DatasetSummary {
    pub images: u64,
    /// Images without a single scored pixel: left out of the per-image mean
    /// (the original would have averaged in a NaN).
    pub images_without_valid_pixels: u64,
    /// Mean over images of each image's metric (the original's convention).
    pub per_image_mean: Metrics,
    /// Metrics over all scored pixels of all images pooled.
    pub per_pixel: Metrics,
    pub totals: ErrorCounts,
}

impl DatasetMetrics {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one image.
    pub fn accumulate(&mut self, image: &ErrorCounts) {
        self.images += 1;
        self.totals.merge(image);
        if image.valid_pixels > 0 {
            self.scored_images += 1;
            let m = image.metrics();
            self.sums.add(m.epe, &m.bad, m.d1_all);
        }
    }

    /// Adds another partial result (e.g. from a parallel worker).
    pub fn merge(&mut self, other: &DatasetMetrics) {
        self.images += other.images;
        self.scored_images += other.scored_images;
        let o = &other.sums;
        self.sums.add(o.epe, &o.bad, o.d1_all);
        self.totals.merge(&other.totals);
    }

    pub fn images(&self) -> u64 {
        self.images
    }

    pub fn totals(&self) -> &ErrorCounts {
        &self.totals
    }

    /// Mean of the per-image metrics over images with scored pixels (NaN if none).
    pub fn per_image_mean(&self) -> Metrics {
        self.sums.mean(self.scored_images, self.totals.valid_pixels)
    }

    /// Metrics over all scored pixels pooled.
    pub fn per_pixel(&self) -> Metrics {
        self.totals.metrics()
    }

    pub fn summary(&self) -> DatasetSummary {
        DatasetSummary {
            images: self.images,
            images_without_valid_pixels: self.images - self.scored_images,
            per_image_mean: self.per_image_mean(),
            per_pixel: self.per_pixel(),
            totals: self.totals,
        }
    }
}

impl Serialize for DatasetMetrics {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.summary().serialize(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::{FloatMap, Size};

    fn map(w: usize, h: usize, data: &[f32]) -> FloatMap {
        FloatMap::disparity(Size::new(h, w), data.to_vec()).unwrap()
    }
    #[test]
    fn hand_computed_metrics() {
        // gt:   10   100  inf   5   0    20   40
        // pred: 10.5 104  3     NaN 1    23.5 41.5
        // err:  0.5  4    -     -   -    3.5  1.5   (inf, 0 gt invalid; NaN pred counted)
        let gt = map(7, 1, &[10.0, 100.0, f32::INFINITY, 5.0, 0.0, 20.0, 40.0]);
        let pred = map(7, 1, &[10.5, 104.0, 3.0, f32::NAN, 1.0, 23.5, 41.5]);
        let c = error_counts(&pred, &gt, None).unwrap();
        assert_eq!(c.valid_pixels, 4);
        assert_eq!(c.non_finite_predictions, 1);
        assert_eq!(c.over, [3, 2, 2, 0]);
        // D1: 4 > 3 but 4 < 5 % of 100 -> not an outlier; 3.5 > 3 and > 1 -> outlier.
        assert_eq!(c.d1_outliers, 1);
        let m = c.metrics();
        assert!((m.epe - 9.5 / 4.0).abs() < 1e-9);
        assert_eq!((m.bad, m.d1_all), ([75.0, 50.0, 50.0, 0.0], 25.0));
    }

    #[test]
    fn mask_excludes_pixels_and_sizes_are_checked() {
        let gt = map(3, 1, &[1.0, 2.0, 3.0]);
        let pred = map(3, 1, &[2.5, 2.0, 3.0]);
        let c = error_counts(&pred, &gt, Some(&[false, true, true])).unwrap();
        assert_eq!((c.valid_pixels, c.over[0]), (2, 0));
        assert!(error_counts(&pred, &gt, Some(&[true])).is_err());
        assert!(error_counts(&map(1, 3, &[1.0; 3]), &gt, None).is_err());
        let empty = error_counts(&pred, &gt, Some(&[false; 3])).unwrap();
        assert!(empty.metrics().epe.is_nan());
    }

    #[test]
    fn max_disparity_mask_caps_ground_truth() {
        let gt = map(3, 1, &[10.0, 300.0, f32::INFINITY]);
        let mask = max_disparity_mask(&gt, 192.0);
        assert_eq!(mask, vec![true, false, false]);
        let c = error_counts(&gt, &gt, Some(&mask)).unwrap();
        assert_eq!(c.valid_pixels, 1);
    }

    #[test]
    fn dataset_averages_per_image_and_per_pixel() {
        // Image A: 1 pixel, error 4. Image B: 3 pixels, error 0.
        let a = error_counts(&map(1, 1, &[14.0]), &map(1, 1, &[10.0]), None).unwrap();
        let b = error_counts(
            &map(3, 1, &[1.0, 2.0, 3.0]),
            &map(3, 1, &[1.0, 2.0, 3.0]),
            None,
        )
        .unwrap();
        let none = error_counts(&map(1, 1, &[1.0]), &map(1, 1, &[f32::INFINITY]), None).unwrap();
        let mut all = DatasetMetrics::new();
        for c in [&a, &b, &none] {
            all.accumulate(c);
        }
        let s = all.summary();
        assert_eq!((s.images, s.images_without_valid_pixels), (3, 1));
        assert_eq!(s.per_image_mean.epe, 2.0);
        assert_eq!(s.per_image_mean.bad[2], 50.0);
        assert_eq!(s.per_pixel.epe, 1.0);
        assert_eq!(s.per_pixel.bad[2], 25.0);
        assert_eq!(s.totals.valid_pixels, 4);
        // Merging partial results gives the same as accumulating in one go.
        let (mut left, mut right) = (DatasetMetrics::new(), DatasetMetrics::new());
        left.accumulate(&a);
        right.accumulate(&b);
        right.accumulate(&none);
        left.merge(&right);
        assert_eq!(left, all);
        let json = serde_json::to_value(&all).unwrap();
        assert_eq!(json["per_image_mean"]["epe"], 2.0);
        assert_eq!(json["totals"]["valid_pixels"], 4);
    }

    #[test]
    fn real_motorcycle_ground_truth() {
        let root = crate::testing::fixture(crate::testing::data_dir(), "middlebury").unwrap();
        let gt = crate::io::read_disparity(root.join("Motorcycle/disp0GT.pfm")).unwrap();
        assert_eq!(gt.size, Size::new(500, 741));
        let unknown = gt.data.len() - gt.finite_count();
        assert!((0.06..0.085).contains(&(unknown as f64 / gt.data.len() as f64)));
        // Perfect prediction scores zero error; a constant +2 px offset makes
        // every pixel bad-1 and none bad-2.
        let c = error_counts(&gt, &gt, None).unwrap();
        assert_eq!(c.valid_pixels as usize, gt.finite_count());
        assert_eq!(c.metrics().epe, 0.0);
        let shifted = FloatMap {
            data: gt.data.iter().map(|v| v + 1.5).collect(),
            ..gt.clone()
        };
        let m = error_counts(&shifted, &gt, None).unwrap().metrics();
        assert!((m.epe - 1.5).abs() < 1e-4);
        assert_eq!((m.bad[0], m.bad[1], m.d1_all), (100.0, 0.0, 0.0));
    }

    #[test]
    fn json_names_each_threshold_as_before() {
        let gt = map(3, 1, &[10.0, 10.0, 10.0]);
        let counts = error_counts(&map(3, 1, &[11.5, 12.5, 20.0]), &gt, None).unwrap();
        let text = serde_json::to_string(&counts).unwrap();
        assert_eq!(
            text,
            r#"{"valid_pixels":3,"non_finite_predictions":0,"abs_error_sum":14.0,"over_1px":3,"over_2px":2,"over_3px":1,"over_4px":1,"d1_outliers":1}"#
        );
        let json = serde_json::to_value(counts).unwrap();
        let back: ErrorCounts = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, counts);
        let mut short = json;
        short.as_object_mut().unwrap().remove("over_2px");
        let err = serde_json::from_value::<ErrorCounts>(short).unwrap_err();
        assert!(err.to_string().contains("over_2px"), "{err}");
        let metrics = serde_json::to_string(&counts.metrics()).unwrap();
        let expected = [
            "valid_pixels",
            "epe",
            "bad1",
            "bad2",
            "bad3",
            "bad4",
            "d1_all",
        ];
        let at: Vec<usize> = expected
            .iter()
            .map(|k| metrics.find(&format!("\"{k}\":")).expect(k))
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{metrics}");
        assert!(metrics.contains(r#""bad2":66.66666666666667"#), "{metrics}");
        let named: Vec<String> = counts
            .metrics()
            .named()
            .into_iter()
            .map(|(k, _)| k)
            .collect();
        assert_eq!(named, expected[1..]);
    }
}
