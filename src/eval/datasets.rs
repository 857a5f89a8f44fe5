//! Finding the pairs of the evaluation datasets on disk: Middlebury,
//! ETH3D (as scene folders or as downloaded) and KITTI 2015.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::io::pairing::{pair_by_name, Side, View};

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
    let right_dir = base.join("image_3");
    let mut frames = kitti_pairs_by_name(&left_dir, &right_dir)?;
    frames.sort();
    let pairs = frames
        .into_iter()
        .map(|(left, right)| {
            let file = left.file_name().unwrap_or_default().to_os_string();
            EvalPair {
                name: file.to_string_lossy().trim_end_matches(".png").to_string(),
                gt: base.join("disp_occ_0").join(&file),
                left,
                right,
                nocc_mask: None,
            }
        })
        .collect();
    non_empty(pairs, &left_dir, "*_10.png images")
}

/// The `*_10.png` frames of `left_dir` with their partners in `right_dir`, by
/// name as `infer` pairs them. A left frame without one keeps the right image
/// it would need, which fails the pair when read, naming that file.
fn kitti_pairs_by_name(left_dir: &Path, right_dir: &Path) -> Result<Vec<(PathBuf, PathBuf)>> {
    let (lefts, rights) = (kitti_frames(left_dir)?, kitti_frames(right_dir)?);
    let side = |root, files| Side { root, files };
    let pairing = pair_by_name(side(left_dir, &lefts), side(right_dir, &rights))?;
    let unpaired_lefts = pairing
        .unpaired
        .into_iter()
        .filter(|u| u.view == View::Left);
    let mut pairs = pairing.pairs;
    pairs.extend(unpaired_lefts.map(|u| (u.path, u.expected)));
    Ok(pairs)
}

/// The `*_10.png` files of `dir` (none when it is not a folder).
fn kitti_frames(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    Ok(list_dir(dir)?
        .into_iter()
        .filter(|(n, p)| n.ends_with("_10.png") && p.is_file())
        .map(|(_, p)| p)
        .collect())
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
    use crate::testing::TempDir;

    fn middlebury_root() -> PathBuf {
        crate::testing::fixture(crate::testing::data_dir(), "middlebury").unwrap()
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

    /// How reading the image at `path` fails.
    fn image_error(path: &Path) -> String {
        crate::io::load_image(path).unwrap_err().to_string()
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
        let err = image_error(&pairs[0].right);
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
        let err = crate::io::read_disparity(&missing_gt[0].gt)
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
        // A right frame without a left one is no pair; a left one without a
        // right one is, failing when read.
        touch(dir.join("training/image_3/000005_10.png"));
        touch(dir.join("training/image_2/000007_10.png"));
        let missing_right = kitti2015_pairs(dir.path()).unwrap();
        assert_eq!(missing_right.len(), 3);
        let err = image_error(&missing_right[2].right);
        assert!(err.contains("image_3/000007_10.png"), "{err}");
        std::fs::remove_file(dir.join("training/image_2/000007_10.png")).unwrap();
        let missing_gt = kitti2015_pairs(dir.path()).unwrap();
        let err = crate::io::read_disparity(&missing_gt[1].gt)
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
}
