//! Pairing left and right images by name, never by position.
//!
//! A left and a right image pair when their paths relative to their roots
//! (the folder given, or a glob's non-wildcard prefix) are the same once the
//! *last* left/right marker of each is set aside. The markers, left / right:
//! `im0`/`im1`, `image_2`/`image_3`, `left`/`right`, `cam0`/`cam1` (any case)
//! and `_L`/`_R` (upper case). A marker is a whole word of a folder name or of
//! the file's stem: it starts the name or follows a character that is not a
//! letter or digit (`_L` brings its own `_`), and ends the name or is followed
//! by one. Only the last marker of the whole relative path is set aside, so
//! that a scene named `left_turn` keeps its name: `left_turn/im0.png` pairs with
//! `left_turn/im1.png`. Everything else, the extension included, must be equal.
//! An image that both sides list belongs to the side whose marker it carries.
//!
//! An image with no partner is reported, with the name its partner would have,
//! never paired with a neighbour.

use std::collections::{HashMap, HashSet};
use std::ffi::{OsStr, OsString};
use std::path::{Component, Path, PathBuf};

use crate::error::{Error, Result};

/// The markers as (left, right, case-sensitive).
const MARKERS: [(&str, &str, bool); 5] = [
    ("im0", "im1", false),
    ("image_2", "image_3", false),
    ("left", "right", false),
    ("cam0", "cam1", false),
    ("_L", "_R", true),
];

/// Which view an image is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    Left,
    Right,
}

impl View {
    fn other(self) -> View {
        match self {
            View::Left => View::Right,
            View::Right => View::Left,
        }
    }

    fn word(self) -> &'static str {
        match self {
            View::Left => "left",
            View::Right => "right",
        }
    }

    fn marker(self, index: usize) -> &'static str {
        let (left, right, _) = MARKERS[index];
        match self {
            View::Left => left,
            View::Right => right,
        }
    }
}

/// One side's images and the root their names are taken below.
#[derive(Debug, Clone, Copy)]
pub struct Side<'a> {
    pub root: &'a Path,
    pub files: &'a [PathBuf],
}

/// An image without a partner, and the path its partner would have.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unpaired {
    pub view: View,
    pub path: PathBuf,
    pub expected: PathBuf,
}

/// The pairs found (in the order of the left files) and the images left over
/// (left ones first).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Pairing {
    pub pairs: Vec<(PathBuf, PathBuf)>,
    pub unpaired: Vec<Unpaired>,
}

/// Pairs `left` and `right` by name (see the module's rule). Two images of one
/// side with the same name once their markers are set aside (`im0.png` and
/// `IM0.png`) are an error, since either could be the partner.
pub fn pair_by_name(left: Side, right: Side) -> Result<Pairing> {
    let (left_files, right_files) = (
        own_files(left, right.files, View::Left),
        own_files(right, left.files, View::Right),
    );
    let lefts = named(left.root, &left_files, View::Left, right.root)?;
    let rights = named(right.root, &right_files, View::Right, left.root)?;
    let mut rights: HashMap<_, _> = rights.into_iter().collect();
    let mut pairing = Pairing::default();
    for (key, image) in lefts {
        match rights.remove(&key) {
            Some(partner) => pairing.pairs.push((image.path, partner.path)),
            None => pairing
                .unpaired
                .push(image.unpaired(View::Left, right.root)),
        }
    }
    let mut rest: Vec<_> = rights.into_values().collect();
    rest.sort_by(|a, b| a.path.cmp(&b.path));
    let rest = rest.into_iter().map(|r| r.unpaired(View::Right, left.root));
    pairing.unpaired.extend(rest);
    Ok(pairing)
}

/// The files of `side` that are `view`'s: a file that both sides list (one
/// folder given as both, holding `x_L.png` and `x_R.png`) belongs to the side
/// whose marker it carries, so that it is not also reported as unpaired there.
fn own_files(side: Side, other: &[PathBuf], view: View) -> Vec<PathBuf> {
    let other: HashSet<&PathBuf> = other.iter().collect();
    let theirs = |path: &PathBuf| {
        let parts = below(path, side.root);
        last_marker(&parts, view).is_none() && last_marker(&parts, view.other()).is_some()
    };
    let mine = |path: &&PathBuf| !(other.contains(path) && theirs(path));
    side.files.iter().filter(mine).cloned().collect()
}

/// `files` by key, in their order.
fn named(
    root: &Path,
    files: &[PathBuf],
    view: View,
    other_root: &Path,
) -> Result<Vec<(Vec<OsString>, Named)>> {
    let mut seen: HashMap<Vec<OsString>, PathBuf> = HashMap::new();
    let mut all = Vec::with_capacity(files.len());
    for path in files {
        let (key, named) = Named::new(path, root, view);
        if let Some(first) = seen.insert(key.clone(), path.clone()) {
            return Err(Error::input(format!(
                "{} images {} and {} have the same name once the {} marker is set aside: either could pair with {}; rename one",
                view.word(),
                first.display(),
                path.display(),
                view.word(),
                named.partner_under(view, other_root).display(),
            )));
        }
        all.push((key, named));
    }
    Ok(all)
}

/// An image with its path below its root and the last marker found there.
#[derive(Debug)]
struct Named {
    path: PathBuf,
    relative: Vec<OsString>,
    marker: Option<Found>,
}

/// A marker: which component, where in it, which of [`MARKERS`].
#[derive(Debug, Clone, Copy)]
struct Found {
    component: usize,
    at: usize,
    index: usize,
}

impl Named {
    /// The image and its key: its relative components, the last marker
    /// replaced by a NUL (which no file name holds) and the marker's index.
    fn new(path: &Path, root: &Path, view: View) -> (Vec<OsString>, Named) {
        let relative = below(path, root);
        let marker = last_marker(&relative, view);
        let mut key = relative.clone();
        if let Some(found) = marker {
            let text = key[found.component].to_string_lossy().into_owned();
            let len = view.marker(found.index).len();
            let mut replaced = text[..found.at].to_string();
            replaced.push('\0');
            replaced.push(char::from(b'0' + found.index as u8));
            replaced.push_str(&text[found.at + len..]);
            key[found.component] = OsString::from(replaced);
        }
        let named = Named {
            path: path.to_path_buf(),
            relative,
            marker,
        };
        (key, named)
    }

    /// Its relative path with the marker swapped for the other view's, below `root`.
    fn partner_under(&self, view: View, root: &Path) -> PathBuf {
        let mut parts = self.relative.clone();
        if let Some(found) = self.marker {
            let text = parts[found.component].to_string_lossy().into_owned();
            let mine = &text[found.at..found.at + view.marker(found.index).len()];
            let theirs = same_case(mine, view.other().marker(found.index));
            let swapped = format!(
                "{}{theirs}{}",
                &text[..found.at],
                &text[found.at + mine.len()..]
            );
            parts[found.component] = OsString::from(swapped);
        }
        parts
            .iter()
            .fold(root.to_path_buf(), |p, part| p.join(part))
    }

    fn unpaired(self, view: View, other_root: &Path) -> Unpaired {
        Unpaired {
            view,
            expected: self.partner_under(view, other_root),
            path: self.path,
        }
    }
}

/// The components of `path` below `root`, or all of them where `path` is not
/// below it; `.` components are dropped (a glob drops the one it was given).
fn below(path: &Path, root: &Path) -> Vec<OsString> {
    let parts = |p: &Path| -> Vec<OsString> {
        p.components()
            .filter(|c| !matches!(c, Component::CurDir))
            .map(|c| c.as_os_str().to_os_string())
            .collect()
    };
    let (path, root) = (parts(path), parts(root));
    match path.starts_with(&root) {
        true => path[root.len()..].to_vec(),
        false => path,
    }
}

/// The last marker of `view` in `parts` (folder names, then the file name,
/// whose extension is not searched). Names that are not UTF-8 hold none.
fn last_marker(parts: &[OsString], view: View) -> Option<Found> {
    let last = parts.len().checked_sub(1)?;
    (0..parts.len()).rev().find_map(|component| {
        let text = parts[component].to_str()?;
        let searched = match component == last {
            true => Path::new(text)
                .file_stem()
                .and_then(OsStr::to_str)
                .unwrap_or(text),
            false => text,
        };
        last_marker_in(searched, view).map(|(at, index)| Found {
            component,
            at,
            index,
        })
    })
}

/// (byte offset, marker index) of the last marker of `view` in `name`.
fn last_marker_in(name: &str, view: View) -> Option<(usize, usize)> {
    let bytes = name.as_bytes();
    let word = |i: usize| i < bytes.len() && bytes[i].is_ascii_alphanumeric();
    (0..bytes.len()).rev().find_map(|at| {
        MARKERS
            .iter()
            .enumerate()
            .find_map(|(index, &(_, _, exact))| {
                let marker = view.marker(index).as_bytes();
                let candidate = bytes.get(at..at + marker.len())?;
                let equal = match exact {
                    true => candidate == marker,
                    false => candidate.eq_ignore_ascii_case(marker),
                };
                let starts = marker[0] == b'_' || at == 0 || !word(at - 1);
                (equal && starts && !word(at + marker.len())).then_some((at, index))
            })
    })
}

/// `theirs` in the case of `mine`: `LEFT` -> `RIGHT`, `Left` -> `Right`.
fn same_case(mine: &str, theirs: &str) -> String {
    let upper = |s: &str| {
        s.chars()
            .filter(char::is_ascii_alphabetic)
            .all(|c| c.is_ascii_uppercase())
    };
    if upper(mine) {
        theirs.to_ascii_uppercase()
    } else if mine.starts_with(|c: char| c.is_ascii_uppercase()) {
        let mut chars = theirs.chars();
        chars.next().map_or_else(String::new, |c| {
            c.to_ascii_uppercase().to_string() + chars.as_str()
        })
    } else {
        theirs.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(names: &[&str]) -> Vec<PathBuf> {
        names.iter().map(PathBuf::from).collect()
    }

    fn pair(left: (&str, &[&str]), right: (&str, &[&str])) -> Result<Pairing> {
        let (l, r) = (paths(left.1), paths(right.1));
        let side = |root, files| Side {
            root: Path::new(root),
            files,
        };
        pair_by_name(side(left.0, &l), side(right.0, &r))
    }

    fn pairs_of(p: &Pairing) -> Vec<(&str, &str)> {
        fn s(p: &Path) -> &str {
            p.to_str().unwrap()
        }
        p.pairs.iter().map(|(l, r)| (s(l), s(r))).collect()
    }

    fn unpaired(view: View, path: &str, expected: &str) -> Unpaired {
        Unpaired {
            view,
            path: path.into(),
            expected: expected.into(),
        }
    }

    #[test]
    fn kitti_folders_with_a_missing_frame_on_each_side() {
        let p = pair(
            (
                "k/image_2",
                &["k/image_2/000000_10.png", "k/image_2/000002_10.png"],
            ),
            (
                "k/image_3",
                &["k/image_3/000001_10.png", "k/image_3/000002_10.png"],
            ),
        )
        .unwrap();
        assert_eq!(
            pairs_of(&p),
            [("k/image_2/000002_10.png", "k/image_3/000002_10.png")]
        );
        assert_eq!(
            p.unpaired,
            [
                unpaired(
                    View::Left,
                    "k/image_2/000000_10.png",
                    "k/image_3/000000_10.png"
                ),
                unpaired(
                    View::Right,
                    "k/image_3/000001_10.png",
                    "k/image_2/000001_10.png"
                ),
            ]
        );
    }

    #[test]
    fn scene_globs_never_cross_scenes() {
        let p = pair(
            ("g", &["g/a/im0.png", "g/b/im0.png"]),
            ("g", &["g/a/im1.png", "g/c/im1.png"]),
        )
        .unwrap();
        assert_eq!(pairs_of(&p), [("g/a/im0.png", "g/a/im1.png")]);
        assert_eq!(
            p.unpaired,
            [
                unpaired(View::Left, "g/b/im0.png", "g/b/im1.png"),
                unpaired(View::Right, "g/c/im1.png", "g/c/im0.png"),
            ]
        );
    }

    /// Each of `lefts` pairs with the right at the same place, nothing is left over.
    fn assert_pairs_in_order(root: &str, lefts: &[&str], rights: &[&str]) {
        let p = pair((root, lefts), (root, rights)).unwrap();
        let want: Vec<_> = lefts.iter().copied().zip(rights.iter().copied()).collect();
        assert_eq!(pairs_of(&p), want);
        assert!(p.unpaired.is_empty(), "{:?}", p.unpaired);
    }

    #[test]
    fn a_marker_in_a_folder_name_pairs_the_files_below_it() {
        assert_pairs_in_order(
            "d",
            &["d/image_2/x.png", "d/seq/Left/y.png"],
            &["d/image_3/x.png", "d/seq/Right/y.png"],
        );
    }

    #[test]
    fn dot_folders_are_no_part_of_a_name() {
        // A glob `./g/*/im0.png` yields `g/a/im0.png`; a folder `./r`, `./r/...`.
        let p = pair(("./g", &["g/a/im0.png"]), ("r", &["./r/a/im1.png"])).unwrap();
        assert_eq!(pairs_of(&p), [("g/a/im0.png", "./r/a/im1.png")]);
        let p = pair(("./g", &["g/b/im0.png"]), ("./r/.", &[])).unwrap();
        assert_eq!(
            p.unpaired,
            [unpaired(View::Left, "g/b/im0.png", "./r/./b/im1.png")]
        );
    }

    #[test]
    fn only_the_last_marker_is_set_aside() {
        assert_pairs_in_order(
            ".",
            &["left_turn/im0.png", "a/scene_left_L.png"],
            &["left_turn/im1.png", "a/scene_left_R.png"],
        );
    }

    #[test]
    fn every_marker_in_any_case_and_the_partner_in_the_same_case() {
        let lefts = ["LEFT.png", "x_L.png", "CAM0.png", "Im0.png", "Left.png"];
        let rights = ["RIGHT.png", "x_R.png", "CAM1.png", "Im1.png", "Right.png"];
        let p = pair(("l", &[]), ("r", &[])).unwrap();
        assert_eq!(p, Pairing::default());
        for (l, r) in lefts.iter().zip(rights) {
            let (lp, rp) = (format!("l/{l}"), format!("r/{r}"));
            let p = pair(("l", &[lp.as_str()]), ("r", &[])).unwrap();
            assert_eq!(p.unpaired, [unpaired(View::Left, &lp, &rp)]);
            let p = pair(("l", &[lp.as_str()]), ("r", &[rp.as_str()])).unwrap();
            assert_eq!(pairs_of(&p), [(lp.as_str(), rp.as_str())]);
        }
    }

    #[test]
    fn words_that_only_contain_a_marker_are_names() {
        // film0/film1, leftover/rightover, a lower-case _l, im01: no marker,
        // so the names differ; x_im0 against x_right: different markers.
        for (l, r) in [
            ("film0.png", "film1.png"),
            ("leftover.png", "rightover.png"),
            ("x_l.png", "x_r.png"),
            ("im01.png", "im11.png"),
            ("x_im0.png", "x_right.png"),
            ("a/im0.png", "a/im1.jpg"),
            ("im0.left", "im0.right"),
        ] {
            let p = pair((".", &[l]), (".", &[r])).unwrap();
            assert!(p.pairs.is_empty(), "{l} paired with {r}");
            assert_eq!(p.unpaired.len(), 2, "{l} {r}");
        }
    }

    #[test]
    fn one_folder_as_both_sides_gives_each_side_its_own_images() {
        let all = ["f/a_L.png", "f/a_R.png", "f/b_L.png", "f/notes.png"];
        let p = pair(("f", &all), ("f", &all)).unwrap();
        assert_eq!(
            pairs_of(&p),
            [("f/a_L.png", "f/a_R.png"), ("f/notes.png", "f/notes.png")]
        );
        assert_eq!(p.unpaired, [unpaired(View::Left, "f/b_L.png", "f/b_R.png")]);
    }

    #[test]
    fn two_images_with_one_name_are_refused() {
        let err = pair(("s", &["s/im0.png", "s/IM0.png"]), ("s", &["s/im1.png"]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("s/im0.png") && err.contains("s/IM0.png") && err.contains("s/IM1.png"),
            "{err}"
        );
    }
}
