//! Stereo accuracy metrics and discovery of the evaluation datasets.
//!
//! A pixel is scored when the ground truth is finite and > 0, the optional
//! validity mask (e.g. Middlebury's non-occluded mask) is true, and the
//! prediction is finite. Valid ground truth with a non-finite prediction is
//! not scored but counted in [`ErrorCounts::non_finite_predictions`], so a
//! broken model cannot hide behind NaNs.
//!
//! Dataset averages are kept two ways: the mean of per-image metrics and the
//! metrics of all scored pixels pooled. The original `evaluate_stereo.py`
//! mixes both; its numbers map onto [`DatasetSummary`] like this:
//!
//! | dataset    | original "EPE"       | original "D1"                          | pixels scored |
//! |------------|----------------------|----------------------------------------|---------------|
//! | KITTI 2015 | `per_image_mean.epe` | `per_pixel.bad3` (pooled; no 5 % rule) | gt > 0        |
//! | ETH3D      | `per_image_mean.epe` | `per_image_mean.bad1`                  | gt < 512      |
//! | Middlebury | `per_image_mean.epe` | `per_image_mean.bad2`                  | gt < 1000     |
//! | Things     | `per_image_mean.epe` | `per_pixel.bad1`                       | gt < 192      |
//!
//! The upper bounds are available through [`max_disparity_mask`]; the
//! original's Middlebury run ignores the non-occlusion mask (its test
//! `valid >= -0.5` holds everywhere), so pass no mask to match it. The
//! original would also score ground truth <= 0 there; these datasets mark
//! unknown pixels with inf, not 0, so the `> 0` rule changes nothing.
//! `d1_all` is the KITTI benchmark's D1 (> 3 px and > 5 %), which the
//! original script does not report.

pub mod sparsification;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize, Serializer};

use crate::error::{Error, Result};
use crate::io::DisparityMap;

/// Thresholds of the bad-N metrics, in pixels (error strictly greater counts).
pub const BAD_THRESHOLDS: [f32; 4] = [1.0, 2.0, 3.0, 4.0];

/// Raw counts for one image (or many, merged): what every metric derives from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorCounts {
    /// Pixels scored.
    pub valid_pixels: u64,
    /// Pixels with valid ground truth whose prediction was NaN or infinite.
    pub non_finite_predictions: u64,
    /// Sum of |prediction - ground truth| over scored pixels.
    pub abs_error_sum: f64,
    /// Scored pixels with error > 1, 2, 3, 4 px.
    pub over_1px: u64,
    pub over_2px: u64,
    pub over_3px: u64,
    pub over_4px: u64,
    /// KITTI D1 outliers: error > 3 px and > 5 % of the ground truth.
    pub d1_outliers: u64,
}

impl ErrorCounts {
    /// Adds `other`'s counts (pooling pixels of several images).
    pub fn merge(&mut self, other: &ErrorCounts) {
        self.valid_pixels += other.valid_pixels;
        self.non_finite_predictions += other.non_finite_predictions;
        self.abs_error_sum += other.abs_error_sum;
        self.over_1px += other.over_1px;
        self.over_2px += other.over_2px;
        self.over_3px += other.over_3px;
        self.over_4px += other.over_4px;
        self.d1_outliers += other.d1_outliers;
    }

    /// Metrics over these pixels; all NaN when no pixel was scored.
    pub fn metrics(&self) -> Metrics {
        let n = self.valid_pixels as f64;
        let pct = |k: u64| 100.0 * k as f64 / n;
        Metrics {
            valid_pixels: self.valid_pixels,
            epe: self.abs_error_sum / n,
            bad1: pct(self.over_1px),
            bad2: pct(self.over_2px),
            bad3: pct(self.over_3px),
            bad4: pct(self.over_4px),
            d1_all: pct(self.d1_outliers),
        }
    }

    fn add_pixel(&mut self, pred: f32, gt: f32) {
        let err = (pred - gt).abs();
        self.valid_pixels += 1;
        self.abs_error_sum += err as f64;
        let [t1, t2, t3, t4] = BAD_THRESHOLDS;
        self.over_1px += (err > t1) as u64;
        self.over_2px += (err > t2) as u64;
        self.over_3px += (err > t3) as u64;
        self.over_4px += (err > t4) as u64;
        self.d1_outliers += (err > 3.0 && err > 0.05 * gt) as u64;
    }
}

/// End-point error in px and bad-N / D1-all in percent of scored pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    pub valid_pixels: u64,
    pub epe: f64,
    pub bad1: f64,
    pub bad2: f64,
    pub bad3: f64,
    pub bad4: f64,
    pub d1_all: f64,
}

impl Metrics {
    fn values(&self) -> [f64; 6] {
        [
            self.epe,
            self.bad1,
            self.bad2,
            self.bad3,
            self.bad4,
            self.d1_all,
        ]
    }
}

/// Counts the errors of `pred` against `gt` (same size). `mask`, if given,
/// has one entry per pixel; false excludes the pixel.
pub fn error_counts(
    pred: &DisparityMap,
    gt: &DisparityMap,
    mask: Option<&[bool]>,
) -> Result<ErrorCounts> {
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
    pred: &'a DisparityMap,
    gt: &'a DisparityMap,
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

fn check_sizes(pred: &DisparityMap, gt: &DisparityMap, mask: Option<&[bool]>) -> Result<()> {
    if (pred.width, pred.height) != (gt.width, gt.height) {
        return Err(Error::input(format!(
            "prediction is {}x{} but ground truth is {}x{}",
            pred.width, pred.height, gt.width, gt.height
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
pub fn max_disparity_mask(gt: &DisparityMap, max: f32) -> Vec<bool> {
    gt.data.iter().map(|&g| g < max).collect()
}

/// Running dataset averages; feed it one [`ErrorCounts`] per image.
/// Serializes as its [`DatasetSummary`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DatasetMetrics {
    images: u64,
    scored_images: u64,
    /// Sums of per-image epe, bad1..bad4, d1_all over scored images.
    sums: [f64; 6],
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
            for (s, v) in self.sums.iter_mut().zip(image.metrics().values()) {
                *s += v;
            }
        }
    }

    /// Adds another partial result (e.g. from a parallel worker).
    pub fn merge(&mut self, other: &DatasetMetrics) {
        self.images += other.images;
        self.scored_images += other.scored_images;
        for (s, v) in self.sums.iter_mut().zip(other.sums) {
            *s += v;
        }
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
        let n = self.scored_images as f64;
        let [epe, bad1, bad2, bad3, bad4, d1_all] = self.sums.map(|s| s / n);
        Metrics {
            valid_pixels: self.totals.valid_pixels,
            epe,
            bad1,
            bad2,
            bad3,
            bad4,
            d1_all,
        }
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

/// Reads ground truth by extension: `.pfm` (inf = unknown, kept as inf),
/// `.png` (KITTI 16-bit, 0 = unknown, read as NaN) or `.npy` (H, W) float.
pub fn read_ground_truth(path: impl AsRef<Path>) -> Result<DisparityMap> {
    crate::io::read_disparity(path)
}

/// Reads a Middlebury / ETH3D `mask0nocc.png`: true where the value is 255
/// (non-occluded), false for occluded (128) and unknown (0).
pub fn read_nocc_mask(path: impl AsRef<Path>, width: usize, height: usize) -> Result<Vec<bool>> {
    let path = path.as_ref();
    let image = crate::io::load_image(path)?;
    if (image.width, image.height) != (width, height) {
        return Err(Error::format(
            path,
            format!(
                "mask is {}x{} but the ground truth is {width}x{height}",
                image.width, image.height
            ),
        ));
    }
    // Gray masks load replicated into all three planes; the first one is enough.
    Ok(image.data[..width * height]
        .iter()
        .map(|&v| v == 255.0)
        .collect())
}

/// One stereo pair to evaluate: images, ground truth of the left view, and
/// the non-occlusion mask where the dataset ships one.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EvalPair {
    pub name: String,
    pub left: PathBuf,
    pub right: PathBuf,
    pub gt: PathBuf,
    pub nocc_mask: Option<PathBuf>,
}

const SCENE_FILES: [&str; 3] = ["im0.png", "im1.png", "disp0GT.pfm"];
const NOCC_MASK: &str = "mask0nocc.png";

/// Middlebury (2014 / MiddEval3 layout): every folder under `root` holding
/// `im0.png`, `im1.png`, `disp0GT.pfm` is a scene; `root` may itself be one.
pub fn middlebury_pairs(root: impl AsRef<Path>) -> Result<Vec<EvalPair>> {
    scene_folder_pairs(root.as_ref(), "Middlebury")
}

/// ETH3D two-view: scene folders like Middlebury's, or the layout as
/// downloaded, `two_view_training/<scene>/im{0,1}.png` beside
/// `two_view_training_gt/<scene>/disp0GT.pfm`.
pub fn eth3d_pairs(root: impl AsRef<Path>) -> Result<Vec<EvalPair>> {
    let root = root.as_ref();
    let images = root.join("two_view_training");
    if !images.is_dir() {
        return scene_folder_pairs(root, "ETH3D");
    }
    let gt_root = root.join("two_view_training_gt");
    let mut pairs = Vec::new();
    for (name, dir) in subfolders(&images)? {
        let gt_dir = gt_root.join(&name);
        let pair = EvalPair {
            left: dir.join(SCENE_FILES[0]),
            right: dir.join(SCENE_FILES[1]),
            gt: gt_dir.join(SCENE_FILES[2]),
            nocc_mask: optional(gt_dir.join(NOCC_MASK)),
            name,
        };
        pairs.push(pair);
    }
    non_empty(pairs, &images, "ETH3D scene folders")
}

/// KITTI 2015: `training/image_2/*_10.png` (left), `image_3` (right) and
/// `disp_occ_0` (16-bit ground truth); `root` may be the `training` folder.
pub fn kitti2015_pairs(root: impl AsRef<Path>) -> Result<Vec<EvalPair>> {
    let root = root.as_ref();
    let base = if root.join("training").is_dir() {
        root.join("training")
    } else {
        root.to_path_buf()
    };
    let left_dir = base.join("image_2");
    if !left_dir.is_dir() {
        return Err(missing_root(
            root,
            "a KITTI 2015 folder (training/image_2, image_3, disp_occ_0)",
        ));
    }
    let mut names: Vec<String> = list_dir(&left_dir)?
        .into_iter()
        .filter(|(n, p)| n.ends_with("_10.png") && p.is_file())
        .map(|(n, _)| n)
        .collect();
    names.sort();
    let mut pairs = Vec::new();
    for file in names {
        let name = file.trim_end_matches(".png").to_string();
        pairs.push(EvalPair {
            left: left_dir.join(&file),
            right: base.join("image_3").join(&file),
            gt: base.join("disp_occ_0").join(&file),
            nocc_mask: None,
            name,
        });
    }
    non_empty(pairs, &left_dir, "*_10.png images")
}

fn scene_folder_pairs(root: &Path, dataset: &str) -> Result<Vec<EvalPair>> {
    if !root.is_dir() {
        return Err(missing_root(root, &format!("a {dataset} folder")));
    }
    // A scene folder given directly.
    if let Some(pair) = scene_pair(root, &folder_name(root))? {
        return Ok(vec![pair]);
    }
    let mut pairs = Vec::new();
    for (name, dir) in subfolders(root)? {
        pairs.extend(scene_pair(&dir, &name)?);
    }
    non_empty(
        pairs,
        root,
        &format!("{dataset} scene folders (with im0.png, im1.png, disp0GT.pfm)"),
    )
}

/// `Some` if `dir` is a scene: a folder holding any of the scene files. One
/// that lacks some is still a pair, which fails when read (naming the missing
/// file) in whichever shard holds it, so that one bad scene does not stop the
/// others or the other shards.
fn scene_pair(dir: &Path, name: &str) -> Result<Option<EvalPair>> {
    if !SCENE_FILES.iter().any(|f| dir.join(f).is_file()) {
        return Ok(None);
    }
    Ok(Some(EvalPair {
        name: name.to_string(),
        left: dir.join(SCENE_FILES[0]),
        right: dir.join(SCENE_FILES[1]),
        gt: dir.join(SCENE_FILES[2]),
        nocc_mask: optional(dir.join(NOCC_MASK)),
    }))
}

fn optional(path: PathBuf) -> Option<PathBuf> {
    path.is_file().then_some(path)
}

fn missing_root(root: &Path, what: &str) -> Error {
    let kind = if root.exists() {
        std::io::ErrorKind::InvalidInput
    } else {
        std::io::ErrorKind::NotFound
    };
    Error::io(
        root,
        std::io::Error::new(kind, format!("dataset root is not {what}")),
    )
}

fn non_empty(pairs: Vec<EvalPair>, dir: &Path, what: &str) -> Result<Vec<EvalPair>> {
    if pairs.is_empty() {
        Err(Error::format(dir, format!("no {what} found")))
    } else {
        Ok(pairs)
    }
}

fn folder_name(dir: &Path) -> String {
    let canonical = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    canonical.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Entries of `dir` as (name, path), unsorted.
fn list_dir(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    entries
        .map(|e| {
            let e = e.map_err(|err| Error::io(dir, err))?;
            Ok((e.file_name().to_string_lossy().into_owned(), e.path()))
        })
        .collect()
}

/// Sub-folders of `dir`, sorted by name, hidden ones skipped.
fn subfolders(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut dirs: Vec<_> = list_dir(dir)?
        .into_iter()
        .filter(|(n, p)| !n.starts_with('.') && p.is_dir())
        .collect();
    dirs.sort();
    Ok(dirs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::testutil::TempDir;
    use crate::io::{write_kitti_png, write_pfm};

    fn map(w: usize, h: usize, data: &[f32]) -> DisparityMap {
        DisparityMap::new(w, h, data.to_vec()).unwrap()
    }

    fn middlebury_root() -> PathBuf {
        crate::testing::fixture(crate::testing::data_dir(), "middlebury").unwrap()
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
        assert_eq!(
            (c.over_1px, c.over_2px, c.over_3px, c.over_4px),
            (3, 2, 2, 0)
        );
        // D1: 4 > 3 but 4 < 5 % of 100 -> not an outlier; 3.5 > 3 and > 1 -> outlier.
        assert_eq!(c.d1_outliers, 1);
        let m = c.metrics();
        assert!((m.epe - 9.5 / 4.0).abs() < 1e-9);
        assert_eq!(
            (m.bad1, m.bad2, m.bad3, m.bad4, m.d1_all),
            (75.0, 50.0, 50.0, 0.0, 25.0)
        );
    }

    #[test]
    fn mask_excludes_pixels_and_sizes_are_checked() {
        let gt = map(3, 1, &[1.0, 2.0, 3.0]);
        let pred = map(3, 1, &[2.5, 2.0, 3.0]);
        let c = error_counts(&pred, &gt, Some(&[false, true, true])).unwrap();
        assert_eq!((c.valid_pixels, c.over_1px), (2, 0));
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
        assert_eq!(s.per_image_mean.bad3, 50.0);
        assert_eq!(s.per_pixel.epe, 1.0);
        assert_eq!(s.per_pixel.bad3, 25.0);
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
    fn ground_truth_dispatch() {
        let dir = TempDir::new("gt");
        let m = map(2, 1, &[1.5, f32::NAN]);
        write_pfm(dir.join("a.pfm"), &m).unwrap();
        write_kitti_png(dir.join("a.png"), &m).unwrap();
        assert_eq!(read_ground_truth(dir.join("a.pfm")).unwrap().data[0], 1.5);
        let png = read_ground_truth(dir.join("a.png")).unwrap();
        assert!(png.data[0] == 1.5 && png.data[1].is_nan());
        assert!(read_ground_truth(dir.join("a.txt"))
            .unwrap_err()
            .to_string()
            .contains("a.txt"));
        assert!(matches!(
            read_ground_truth(dir.join("gone.pfm")),
            Err(Error::Io { .. })
        ));
    }

    #[test]
    fn real_motorcycle_ground_truth() {
        let gt_path = middlebury_root().join("Motorcycle/disp0GT.pfm");
        let gt = read_ground_truth(&gt_path).unwrap();
        assert_eq!((gt.width, gt.height), (741, 500));
        let unknown = gt.data.len() - gt.finite_count();
        assert!((0.06..0.085).contains(&(unknown as f64 / gt.data.len() as f64)));
        // Perfect prediction scores zero error; a constant +2 px offset makes
        // every pixel bad-1 and none bad-2.
        let c = error_counts(&gt, &gt, None).unwrap();
        assert_eq!(c.valid_pixels as usize, gt.finite_count());
        assert_eq!(c.metrics().epe, 0.0);
        let shifted = DisparityMap {
            data: gt.data.iter().map(|v| v + 1.5).collect(),
            ..gt.clone()
        };
        let m = error_counts(&shifted, &gt, None).unwrap().metrics();
        assert!((m.epe - 1.5).abs() < 1e-4);
        assert_eq!((m.bad1, m.bad2, m.d1_all), (100.0, 0.0, 0.0));
    }

    #[test]
    fn middlebury_discovery_on_real_data() {
        let root = middlebury_root();
        let pairs = middlebury_pairs(&root).unwrap();
        let moto = pairs
            .iter()
            .find(|p| p.name == "Motorcycle")
            .expect("Motorcycle scene");
        assert!(moto.left.ends_with("Motorcycle/im0.png") && moto.gt.ends_with("disp0GT.pfm"));
        // A scene folder given directly is one pair.
        let single = middlebury_pairs(root.join("Motorcycle")).unwrap();
        assert_eq!(single.len(), 1);
        assert_eq!(single[0].name, "Motorcycle");
    }

    fn touch(path: PathBuf) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"").unwrap();
    }

    #[test]
    fn scene_folders_with_missing_files() {
        let dir = TempDir::new("mb");
        assert!(matches!(
            middlebury_pairs(dir.join("nope")),
            Err(Error::Io { .. })
        ));
        assert!(middlebury_pairs(dir.path())
            .unwrap_err()
            .to_string()
            .contains("no Middlebury scene"));
        for f in SCENE_FILES {
            touch(dir.join("B").join(f));
        }
        touch(dir.join("B/mask0nocc.png"));
        touch(dir.join("A/im0.png"));
        std::fs::create_dir_all(dir.join("unrelated")).unwrap();
        // An incomplete scene is a pair whose missing file fails it when read.
        let pairs = middlebury_pairs(dir.path()).unwrap();
        assert_eq!(pairs.len(), 2);
        let err = crate::io::load_image(&pairs[0].right)
            .unwrap_err()
            .to_string();
        assert!(err.contains("A/im1.png"), "{err}");
        touch(dir.join("A/im1.png"));
        touch(dir.join("A/disp0GT.pfm"));
        let pairs = eth3d_pairs(dir.path()).unwrap();
        let names: Vec<_> = pairs.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["A", "B"]);
        assert!(pairs[0].nocc_mask.is_none() && pairs[1].nocc_mask.is_some());
    }

    #[test]
    fn eth3d_download_layout() {
        let dir = TempDir::new("eth");
        touch(dir.join("two_view_training/delivery_area_1l/im0.png"));
        touch(dir.join("two_view_training/delivery_area_1l/im1.png"));
        let missing_gt = eth3d_pairs(dir.path()).unwrap();
        let err = read_ground_truth(&missing_gt[0].gt)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("two_view_training_gt/delivery_area_1l/disp0GT.pfm"),
            "{err}"
        );
        touch(dir.join("two_view_training_gt/delivery_area_1l/disp0GT.pfm"));
        touch(dir.join("two_view_training_gt/delivery_area_1l/mask0nocc.png"));
        let pairs = eth3d_pairs(dir.path()).unwrap();
        assert_eq!(pairs.len(), 1);
        assert!(pairs[0]
            .gt
            .ends_with("two_view_training_gt/delivery_area_1l/disp0GT.pfm"));
        assert!(pairs[0].nocc_mask.is_some());
    }

    #[test]
    fn kitti_layout() {
        let dir = TempDir::new("kitti");
        assert!(kitti2015_pairs(dir.path())
            .unwrap_err()
            .to_string()
            .contains("KITTI"));
        for name in ["000001_10.png", "000000_10.png", "000000_11.png"] {
            touch(dir.join("training/image_2").join(name));
            touch(dir.join("training/image_3").join(name));
        }
        touch(dir.join("training/disp_occ_0/000000_10.png"));
        let missing_gt = kitti2015_pairs(dir.path()).unwrap();
        let err = read_ground_truth(&missing_gt[1].gt)
            .unwrap_err()
            .to_string();
        assert!(err.contains("disp_occ_0/000001_10.png"), "{err}");
        touch(dir.join("training/disp_occ_0/000001_10.png"));
        let pairs = kitti2015_pairs(dir.path()).unwrap();
        let names: Vec<_> = pairs.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["000000_10", "000001_10"]);
        assert!(pairs[1].right.ends_with("image_3/000001_10.png"));
        assert_eq!(kitti2015_pairs(dir.join("training")).unwrap(), pairs);
    }

    #[test]
    fn nocc_mask_reading() {
        let dir = TempDir::new("mask");
        let path = dir.join("mask0nocc.png");
        let img = ::image::ImageBuffer::from_fn(3, 1, |x, _| {
            ::image::Luma([[255u8, 128, 0][x as usize]])
        });
        img.save(&path).unwrap();
        assert_eq!(
            read_nocc_mask(&path, 3, 1).unwrap(),
            vec![true, false, false]
        );
        assert!(read_nocc_mask(&path, 2, 1).is_err());
    }
}
