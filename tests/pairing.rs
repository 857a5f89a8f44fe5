//! `infer --left/--right` pairs images by name, never by position, and
//! `--pairs` lists are read as a user's editor writes them, refusing what no
//! output can be named.

mod common;

use std::path::Path;
use std::process::Output;

use common::bin::{assert_ok, assert_usage_error, mcstereo, s, scratch};
use common::fixture_path;

fn checkpoint() -> std::path::PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

/// Creates `dir/name` (and its folders) holding a copy of case-b's `view`
/// image (`left` or `right`), or junk where the test never reads it.
fn image(dir: &Path, name: &str, view: Option<&str>) {
    let path = dir.join(name);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    match view {
        Some(view) => {
            std::fs::copy(fixture_path("case-b", &format!("{view}.png")), &path).unwrap();
        }
        None => std::fs::write(&path, b"never read: the pairing fails first").unwrap(),
    }
}

/// `infer` with the test checkpoint and one iteration.
fn infer_with(args: &[&str]) -> Output {
    let weights = checkpoint();
    let mut all = vec!["infer", "--weights", s(&weights), "--iters", "1"];
    all.extend(args);
    mcstereo(&all)
}

fn infer(left: &Path, right: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "--left",
        s(left),
        "--right",
        s(right),
        "--output-dir",
        s(out),
    ];
    args.extend(extra);
    infer_with(&args)
}

/// Exit 1, no panic, the `lines` (exactly, in order) then one `error:` line
/// holding every one of `error`.
fn assert_refused_with(out: &Output, lines: &[String], error: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let got: Vec<&str> = stderr.lines().collect();
    let (last, listed) = got.split_last().expect("some stderr");
    assert_eq!(listed, lines, "{stderr}");
    assert!(last.starts_with("error: "), "{stderr}");
    for needle in error {
        assert!(last.contains(needle), "want {needle:?} in: {stderr}");
    }
}

fn kitti_layout(dir: &Path, views: [Option<&str>; 2]) {
    for (name, view) in [("000000_10.png", views[0]), ("000002_10.png", views[0])] {
        image(&dir.join("image_2"), name, view);
    }
    for (name, view) in [("000001_10.png", views[1]), ("000002_10.png", views[1])] {
        image(&dir.join("image_3"), name, view);
    }
}

#[test]
fn kitti_folders_with_a_missing_frame_are_refused_naming_each_image() {
    let dir = scratch("pair-kitti");
    kitti_layout(dir.path(), [None, None]);
    let (l, r, out) = (dir.join("image_2"), dir.join("image_3"), dir.join("out"));
    let o = infer(&l, &r, &out, &[]);
    let d = dir.path().display();
    assert_refused_with(
        &o,
        &[
            format!("--left {d}/image_2/000000_10.png has no right image (expected a name like {d}/image_3/000000_10.png)"),
            format!("--right {d}/image_3/000001_10.png has no left image (expected a name like {d}/image_2/000001_10.png)"),
        ],
        &["2 images have no partner", "1 of 2 --left", "1 of 2 --right", "--allow-unpaired"],
    );
    assert!(!out.exists(), "nothing may be written");
}

#[test]
fn scene_globs_never_pair_one_scene_with_another() {
    let dir = scratch("pair-glob");
    let g = dir.join("g");
    image(&g, "a/im0.png", None);
    image(&g, "a/im1.png", None);
    image(&g, "b/im0.png", None);
    image(&g, "c/im1.png", None);
    let out = dir.join("out");
    let o = infer(&g.join("*/im0.png"), &g.join("*/im1.png"), &out, &[]);
    let g = g.display();
    assert_refused_with(
        &o,
        &[
            format!("--left {g}/b/im0.png has no right image (expected a name like {g}/b/im1.png)"),
            format!("--right {g}/c/im1.png has no left image (expected a name like {g}/c/im0.png)"),
        ],
        &[
            "2 images have no partner",
            "1 of 2 --left",
            "1 of 2 --right",
        ],
    );
    assert!(!out.exists(), "nothing may be written");
}

#[test]
fn allow_unpaired_runs_the_matched_pairs_and_still_lists_the_others() {
    let dir = scratch("pair-allow");
    kitti_layout(dir.path(), [Some("left"), Some("right")]);
    let (l, r, out) = (dir.join("image_2"), dir.join("image_3"), dir.join("out"));
    let o = infer(&l, &r, &out, &["--allow-unpaired"]);
    assert_ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("image_2/000000_10.png has no right image")
            && stderr.contains("image_3/000001_10.png has no left image")
            && stderr.contains("running the 1 matched pair"),
        "{stderr}"
    );
    let mut written: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    written.sort();
    assert_eq!(written, ["000002_10.npy"], "{stderr}");
    // The disparity is the one of the matched pair given as two files.
    let single = dir.join("single.npy");
    let (l, r) = (l.join("000002_10.png"), r.join("000002_10.png"));
    let one = infer_with(&["--left", s(&l), "--right", s(&r), "--output", s(&single)]);
    assert_ok(&one);
    assert_eq!(
        std::fs::read(out.join("000002_10.npy")).unwrap(),
        std::fs::read(&single).unwrap()
    );
}

#[test]
fn allow_unpaired_with_no_pair_at_all_is_still_refused() {
    let dir = scratch("pair-none");
    image(&dir.join("l"), "a_L.png", None);
    image(&dir.join("r"), "b_R.png", None);
    let out = dir.join("out");
    let o = infer(&dir.join("l"), &dir.join("r"), &out, &["--allow-unpaired"]);
    let d = dir.path().display();
    assert_refused_with(
        &o,
        &[
            format!("--left {d}/l/a_L.png has no right image (expected a name like {d}/r/a_R.png)"),
            format!("--right {d}/r/b_R.png has no left image (expected a name like {d}/l/b_L.png)"),
        ],
        &["no pair to run"],
    );
    assert!(!out.exists());
}

#[test]
fn a_long_list_of_unpaired_images_is_cut_and_counted() {
    let dir = scratch("pair-many");
    for i in 0..9 {
        image(&dir.join("left"), &format!("{i}.png"), None);
    }
    image(&dir.join("right"), "0.png", None);
    let out = dir.join("out");
    let o = infer(&dir.join("left"), &dir.join("right"), &out, &[]);
    let d = dir.path().display();
    let mut lines: Vec<String> = (1..6)
        .map(|i| {
            format!("--left {d}/left/{i}.png has no right image (expected a name like {d}/right/{i}.png)")
        })
        .collect();
    lines.push("... and 3 more images without a partner".into());
    assert_refused_with(&o, &lines, &["8 images have no partner", "8 of 9 --left"]);
    assert!(!out.exists());
}

#[test]
fn allow_unpaired_does_not_go_with_a_pairs_list() {
    let o = mcstereo(&["infer", "--pairs", "list.txt", "--allow-unpaired"]);
    assert_usage_error(&o, "--allow-unpaired");
}

#[test]
fn a_pairs_list_with_a_byte_order_mark_runs() {
    let dir = scratch("pairs-bom");
    image(dir.path(), "l.png", Some("left"));
    image(dir.path(), "r.png", Some("right"));
    let list = dir.join("list.txt");
    std::fs::write(&list, "\u{feff}l.png r.png out.npy\n").unwrap();
    assert_ok(&infer_with(&["--pairs", s(&list)]));
    assert!(dir.join("out.npy").is_file());
}

#[test]
fn control_characters_in_a_pairs_list_are_refused_with_the_line() {
    let dir = scratch("pairs-nul");
    image(dir.path(), "l.png", None);
    image(dir.path(), "r.png", None);
    let list = dir.join("list.txt");
    for (text, line, column, code) in [
        ("l.png r.png 'o\0ut.npy'\n", 1, "OUTPUT", "U+0000"),
        (
            "# a comment\nl.png r.png \"o\x1b[2Jut.npy\"\n",
            2,
            "OUTPUT",
            "U+001B",
        ),
        (
            "l.png r.png a.npy\n\"l\x07.png\" r.png b.npy\n",
            2,
            "LEFT",
            "U+0007",
        ),
        ("l.png 'r\t.png' c.npy\n", 1, "RIGHT", "U+0009"),
    ] {
        std::fs::write(&list, text).unwrap();
        let o = infer_with(&["--pairs", s(&list)]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{text:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{text:?}: {stderr}");
        for needle in [&format!("line {line}"), column, code] {
            assert!(stderr.contains(needle), "{text:?}: want {needle}: {stderr}");
        }
        let mut left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(
            left,
            ["l.png", "list.txt", "r.png"],
            "{text:?}: nothing written"
        );
    }
}

#[test]
fn eval_reads_its_pairs_list_by_the_same_rules() {
    let dir = scratch("pairs-eval");
    let list = dir.join("list.txt");
    std::fs::write(&list, "\u{feff}l.png r.png 'gt\0.pfm'\n").unwrap();
    let weights = checkpoint();
    let o = mcstereo(&["eval", "--weights", s(&weights), "--pairs", s(&list)]);
    let needle = "line 1: column GROUND_TRUTH holds a control character (U+0000)";
    assert_refused_with(&o, &[], &[needle]);
}

#[test]
fn one_folder_as_both_sides_counts_each_side_by_its_marker() {
    let dir = scratch("pair-one-folder");
    let f = dir.join("f");
    for name in ["a_L.png", "a_R.png", "b_L.png"] {
        image(&f, name, None);
    }
    let out = dir.join("out");
    let o = infer(&f, &f, &out, &[]);
    let f = f.display();
    assert_refused_with(
        &o,
        &[format!(
            "--left {f}/b_L.png has no right image (expected a name like {f}/b_R.png)"
        )],
        &["1 image has no partner", "1 of 2 --left, 0 of 1 --right"],
    );
    assert!(!out.exists());
}
