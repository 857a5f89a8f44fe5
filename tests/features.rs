//! The features beyond the original, through the binary: confidence, the
//! left-right check, depth and point clouds, shards, --skip-existing, pair
//! lists, eval merging, and a closed stdout. Small pairs, few iterations.

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use common::bin::{assert_clean_failure, assert_ok, assert_usage_error, mcstereo, s, scratch};
use common::fixture_path;
use mcstereo::io::{read_npy_map, FloatMap};

fn checkpoint() -> &'static str {
    static PATH: OnceLock<String> = OnceLock::new();
    PATH.get_or_init(|| s(&fixture_path("case-a", "checkpoint.pth")).to_owned())
}

/// `infer` on case-b's 96x160 pair with 4 iterations, writing `--output out`.
fn infer_b(out: &Path, extra: &[&str]) -> Output {
    let (l, r) = (
        fixture_path("case-b", "left.png"),
        fixture_path("case-b", "right.png"),
    );
    let mut args = vec!["infer", "--weights", checkpoint(), "--left", s(&l)];
    args.extend_from_slice(&["--right", s(&r), "--iters", "4", "--output", s(out)]);
    args.extend_from_slice(extra);
    mcstereo(&args)
}

fn npy(path: &Path) -> FloatMap {
    read_npy_map(path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn confidence_has_the_disparity_shape_and_stays_in_0_1() {
    let dir = scratch("confidence");
    let (d, c, plain) = (dir.join("d.npy"), dir.join("c.npy"), dir.join("plain.npy"));
    assert_ok(&infer_b(&d, &["--confidence", s(&c)]));
    assert_ok(&infer_b(&plain, &[]));
    let (disparity, confidence) = (npy(&d), npy(&c));
    assert_eq!(confidence.size, disparity.size);
    assert!(confidence.data.iter().all(|v| (0.0..=1.0).contains(v)));
    // Not a constant: the random-weight model is unsure in some places only.
    let (lo, hi) = confidence.finite_range().unwrap();
    assert!(hi > lo, "constant confidence {lo}");
    assert_eq!(
        disparity.data,
        npy(&plain).data,
        "--confidence changes the disparity"
    );
    let png = dir.join("c.png");
    assert_ok(&infer_b(&d, &["--confidence", s(&png)]));
    let picture = image::open(&png).unwrap();
    assert!(matches!(picture.color(), image::ColorType::L8));
}

#[test]
fn lr_check_keeps_plain_values_bit_for_bit_and_marks_the_rest_inf() {
    let dir = scratch("lr");
    let (d, plain, mask) = (dir.join("d.npy"), dir.join("plain.npy"), dir.join("m.png"));
    assert_ok(&infer_b(&plain, &[]));
    assert_ok(&infer_b(&d, &["--lr-check", "--mask", s(&mask)]));
    let (checked, plain) = (npy(&d), npy(&plain));
    let mask = image::open(&mask).unwrap().into_luma8();
    let mut valid = 0;
    for ((c, p), m) in checked.data.iter().zip(&plain.data).zip(mask.as_raw()) {
        if c.is_finite() {
            assert_eq!(c.to_bits(), p.to_bits());
            assert_eq!(*m, 255);
            valid += 1;
        } else {
            assert_eq!(*c, f32::INFINITY);
            assert_eq!(*m, 0);
        }
    }
    assert!(
        valid > 0 && valid < checked.data.len(),
        "{valid} valid pixels"
    );
    // KITTI PNG: 0 where invalid (read back as NaN), the value elsewhere.
    let png = dir.join("d.png");
    assert_ok(&infer_b(&png, &["--lr-check"]));
    let kitti = mcstereo::io::read_kitti_png(&png).unwrap();
    for (k, c) in kitti.data.iter().zip(&checked.data) {
        assert_eq!(k.is_finite(), c.is_finite() && *c > 0.0);
    }
    // A stricter tolerance keeps no more pixels.
    let strict = dir.join("strict.npy");
    assert_ok(&infer_b(&strict, &["--lr-check", "0.1"]));
    assert!(npy(&strict).finite_count() <= valid);
}

/// f = 100 px, principal point (80, 48), doffs 2 px, baseline 50 mm.
const CALIB: &str = "cam0=[100 0 80; 0 100 48; 0 0 1]\ncam1=[100 0 82; 0 100 48; 0 0 1]\ndoffs=2\nbaseline=50\nwidth=160\nheight=96\n";

#[test]
fn depth_and_point_cloud_follow_the_formulas() {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Encoding, Property};
    let dir = scratch("depth");
    let calib = dir.join("calib.txt");
    std::fs::write(&calib, CALIB).unwrap();
    let (d, z, ply) = (dir.join("d.npy"), dir.join("z.npy"), dir.join("p.ply"));
    let flags = [
        "--lr-check",
        "--calib",
        s(&calib),
        "--depth",
        s(&z),
        "--ply",
        s(&ply),
    ];
    assert_ok(&infer_b(&d, &flags));
    let (disparity, depth) = (npy(&d), npy(&z));
    for (&d, &z) in disparity.data.iter().zip(&depth.data) {
        if d.is_finite() && d + 2.0 > 0.0 {
            let want = 100.0 * 50.0 / (d as f64 + 2.0);
            assert!(((z as f64 - want) / want).abs() <= 1e-5, "Z {z} for d {d}");
        } else {
            assert_eq!(z, f32::INFINITY);
        }
    }
    let cloud = Parser::<DefaultElement>::new()
        .read_ply(&mut std::fs::File::open(&ply).unwrap())
        .unwrap();
    assert_eq!(cloud.header.encoding, Encoding::BinaryLittleEndian);
    let vertices = &cloud.payload["vertex"];
    assert_eq!(vertices.len(), depth.finite_count());
    assert!(!vertices.is_empty());
    let float = |v: &DefaultElement, key: &str| match v[key] {
        Property::Float(f) => f as f64,
        ref other => panic!("{key} is {other:?}"),
    };
    // Vertices come in row-major order of the valid pixels.
    let size = depth.size;
    let pixels = (0..size.height).flat_map(|v| (0..size.width).map(move |u| (u, v)));
    let valid = pixels.filter(|&(u, v)| depth.at(v, u).is_finite());
    for (vertex, (u, v)) in vertices.iter().zip(valid) {
        let z = depth.at(v, u) as f64;
        let close = |got: f64, want: f64| (got - want).abs() <= 1e-5 * want.abs().max(1.0);
        assert!(close(float(vertex, "z"), z));
        assert!(close(float(vertex, "x"), (u as f64 - 80.0) * z / 100.0));
        assert!(close(float(vertex, "y"), (v as f64 - 48.0) * z / 100.0));
        assert!(matches!(vertex["red"], Property::UChar(_)));
    }
    // --max-depth drops the far points; the 16-bit PNG holds millimetres.
    let (near, zpng) = (dir.join("near.ply"), dir.join("z.png"));
    let far = [
        "--calib",
        s(&calib),
        "--ply",
        s(&near),
        "--max-depth",
        "1000",
        "--depth",
        s(&zpng),
    ];
    assert_ok(&infer_b(&d, &far));
    let near = Parser::<DefaultElement>::new()
        .read_ply(&mut std::fs::File::open(&near).unwrap())
        .unwrap();
    assert!(near.payload["vertex"]
        .iter()
        .all(|v| float(v, "z") <= 1000.0));
    let mm = image::open(&zpng).unwrap().into_luma16();
    let plain = npy(&d);
    for (&d, &m) in plain.data.iter().zip(mm.as_raw()) {
        let want = (5000.0 / (d as f64 + 2.0)).round();
        if d + 2.0 > 0.0 && want <= 65535.0 {
            assert_eq!(m as f64, want);
        }
    }
}

#[test]
fn by_hand_calibration_and_bad_values_fail_cleanly() {
    let dir = scratch("calib-bad");
    let (d, z) = (dir.join("d.npy"), dir.join("z.npy"));
    // By hand, the same camera as CALIB's gives the same depth.
    let hand = [
        "--focal",
        "100",
        "--baseline",
        "50",
        "--doffs",
        "2",
        "--depth",
        s(&z),
    ];
    assert_ok(&infer_b(&d, &hand));
    let z_hand = npy(&z);
    let calib = dir.join("calib.txt");
    std::fs::write(&calib, CALIB).unwrap();
    assert_ok(&infer_b(&d, &["--calib", s(&calib), "--depth", s(&z)]));
    assert_eq!(npy(&z).data, z_hand.data);
    // With the principal point too, the point clouds are the same bytes.
    let (from_file, from_hand) = (dir.join("file.ply"), dir.join("hand.ply"));
    assert_ok(&infer_b(
        &d,
        &["--calib", s(&calib), "--ply", s(&from_file)],
    ));
    let point = ["--cx", "80", "--cy", "48", "--ply", s(&from_hand)];
    assert_ok(&infer_b(&d, &[&hand[..6], &point[..]].concat()));
    assert_eq!(
        std::fs::read(&from_file).unwrap(),
        std::fs::read(&from_hand).unwrap()
    );
    // --color turns the depth PNG into a picture.
    let picture = dir.join("z.png");
    assert_ok(&infer_b(
        &d,
        &["--calib", s(&calib), "--depth", s(&picture), "--color"],
    ));
    assert!(matches!(
        image::open(&picture).unwrap().color(),
        image::ColorType::Rgb8
    ));

    let (ply, jpg) = (dir.join("p.ply"), dir.join("m.jpg"));
    let no_baseline = dir.join("nobase.txt");
    std::fs::write(&no_baseline, CALIB.replace("baseline=50\n", "")).unwrap();
    let usage: [(&[&str], &str); 3] = [
        (&["--shard", "2/2"], "--shard"),
        (&["--shard", "0/0"], "--shard"),
        (&["--lr-check", "-1"], "--lr-check"),
    ];
    for (flags, needle) in usage {
        assert_usage_error(&infer_b(&d, flags), needle);
    }
    let cases: [(&[&str], &str); 4] = [
        (&["--calib", s(&no_baseline), "--depth", s(&z)], "baseline"),
        (&["--ply", s(&ply)], "calibration"),
        (
            &["--focal", "0", "--baseline", "50", "--depth", s(&z)],
            "focal",
        ),
        (&["--lr-check", "--mask", s(&jpg)], "unknown extension"),
    ];
    for (flags, needle) in cases {
        assert_clean_failure(&infer_b(&d, flags), needle);
    }
}

#[test]
fn output_paths_are_checked_before_the_model_loads() {
    // The weights do not exist: an error about the output proves it came first.
    let dir = scratch("early");
    let l = fixture_path("case-b", "left.png");
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "infer",
            "--weights",
            "/no/such/weights.pth",
            "--left",
            s(&l),
        ];
        args.extend_from_slice(&["--right", s(&l), "--output", s(out)]);
        args.extend_from_slice(extra);
        mcstereo(&args)
    };
    let missing = dir.join("missing/d.npy");
    assert_clean_failure(&run(&missing, &[]), "does not exist");
    let conf = dir.join("gone/c.npy");
    assert_clean_failure(
        &run(&dir.join("d.npy"), &["--confidence", s(&conf)]),
        "gone",
    );
    assert_clean_failure(&run(&dir.join("d.tiff"), &[]), "unknown extension");
}

/// Three pairs (copies of case-b) in left/ and right/.
fn three_pairs(dir: &Path) -> (PathBuf, PathBuf) {
    let (left, right) = (dir.join("left"), dir.join("right"));
    for (side, folder) in [("left", &left), ("right", &right)] {
        std::fs::create_dir_all(folder).unwrap();
        for name in ["a", "b", "c"] {
            let src = fixture_path("case-b", &format!("{side}.png"));
            std::fs::copy(src, folder.join(format!("{name}.png"))).unwrap();
        }
    }
    (left, right)
}

fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn shards_cover_every_pair_once_and_skip_existing_rewrites_nothing() {
    let dir = scratch("shards");
    let (left, right) = three_pairs(&dir);
    let out = dir.join("new/out");
    let run = |extra: &[&str]| {
        let mut args = vec!["infer", "--weights", checkpoint(), "--left", s(&left)];
        args.extend_from_slice(&[
            "--right",
            s(&right),
            "--output-dir",
            s(&out),
            "--iters",
            "2",
        ]);
        args.extend_from_slice(&["--confidence", "conf.npy"]);
        args.extend_from_slice(extra);
        mcstereo(&args)
    };
    assert_ok(&run(&["--shard", "0/2"]));
    let first = names(&out);
    assert_ok(&run(&["--shard", "1/2"]));
    let all = names(&out);
    let second: Vec<_> = all.iter().filter(|n| !first.contains(n)).cloned().collect();
    assert_eq!(first, ["a.npy", "a_conf.npy", "c.npy", "c_conf.npy"]);
    assert_eq!(second, ["b.npy", "b_conf.npy"]);

    let modified = |n: &String| std::fs::metadata(out.join(n)).unwrap().modified().unwrap();
    let before: Vec<_> = all.iter().map(modified).collect();
    let again = run(&["--skip-existing"]);
    assert_ok(&again);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("0 of 3 pairs written, 3 skipped"),
        "{stderr}"
    );
    assert_eq!(all.iter().map(modified).collect::<Vec<_>>(), before);
    assert_eq!(names(&out), all, "no temp files, nothing new");
    // A pair with one output missing is recomputed.
    std::fs::remove_file(out.join("b_conf.npy")).unwrap();
    let stderr = String::from_utf8_lossy(&run(&["--skip-existing"]).stderr).into_owned();
    assert!(
        stderr.contains("1 of 3 pairs written, 2 skipped"),
        "{stderr}"
    );
}

#[test]
fn infer_reads_a_pair_list() {
    let dir = scratch("list");
    three_pairs(&dir);
    let list = dir.join("pairs.txt");
    let text =
        "# left right [output]\nleft/a.png right/a.png named.pfm\n\nleft/b.png right/b.png\n";
    std::fs::write(&list, text).unwrap();
    let out = dir.join("out");
    let run = |extra: &[&str]| {
        let mut args = vec!["infer", "--weights", checkpoint(), "--pairs", s(&list)];
        args.extend_from_slice(&["--iters", "2"]);
        args.extend_from_slice(extra);
        mcstereo(&args)
    };
    assert_clean_failure(&run(&[]), "no output");
    assert_ok(&run(&["--output-dir", s(&out)]));
    assert!(dir.join("named.pfm").is_file());
    assert_eq!(names(&out), ["b.npy"]);
}

/// An eval list over case-b (two names) and case-a, whose ground truth is
/// the original model's output; `bad` adds a pair whose image is not a PNG.
fn eval_list(dir: &Path, bad: bool) -> PathBuf {
    for case in ["case-a", "case-b"] {
        for name in ["left.png", "right.png", "disparity.npy"] {
            let to = dir.join(format!("{case}-{name}"));
            std::fs::copy(fixture_path(case, name), &to).unwrap();
        }
    }
    std::fs::copy(dir.join("case-b-left.png"), dir.join("copy-left.png")).unwrap();
    let mut text = String::new();
    for (left, case) in [
        ("case-b-left.png", "case-b"),
        ("copy-left.png", "case-b"),
        ("case-a-left.png", "case-a"),
    ] {
        text += &format!("{left} {case}-right.png {case}-disparity.npy\n");
    }
    if bad {
        std::fs::write(dir.join("broken.png"), b"not a png").unwrap();
        text += "broken.png case-b-right.png case-b-disparity.npy\n";
    }
    let list = dir.join("list.txt");
    std::fs::write(&list, text).unwrap();
    list
}

fn eval(list: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "eval",
        "--pairs",
        s(list),
        "--weights",
        checkpoint(),
        "--iters",
        "2",
    ];
    args.extend_from_slice(extra);
    mcstereo(&args)
}

#[test]
fn eval_goes_on_past_a_bad_pair() {
    let dir = scratch("eval-bad");
    let o = eval(&eval_list(&dir, true), &[]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("broken.png"), "{stderr}");
    for name in ["case-b-left.png", "copy-left.png", "case-a-left.png"] {
        assert!(stdout.contains(name), "{stdout}");
    }
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["images"], 3);
    assert_eq!(summary["failed"], serde_json::json!(["broken.png"]));
}

#[test]
fn merged_shards_equal_one_unsharded_run() {
    let dir = scratch("merge");
    let list = eval_list(&dir, true);
    let whole = dir.join("whole.jsonl");
    let one = eval(&list, &["--confidence", "--json-out", s(&whole)]);
    assert_eq!(one.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&one.stdout);
    assert!(
        stdout.lines().next().unwrap().contains("optAUC"),
        "{stdout}"
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let (auc, optimal) = (
        &summary["sparsification"]["auc"],
        &summary["sparsification"]["optimal_auc"],
    );
    assert!(
        auc.as_f64().unwrap() >= optimal.as_f64().unwrap(),
        "{summary}"
    );

    let mut parts = Vec::new();
    for i in 0..3 {
        let part = dir.join(format!("part{i}.jsonl"));
        let shard = format!("{i}/3");
        let o = eval(
            &list,
            &["--confidence", "--shard", &shard, "--json-out", s(&part)],
        );
        assert!(
            o.status.code().is_some(),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        parts.push(part);
    }
    let merged = dir.join("merged.jsonl");
    let mut args = vec!["eval", "--json-out", s(&merged), "--merge"];
    args.extend(parts.iter().map(|p| s(p)));
    let m = mcstereo(&args);
    assert_eq!(
        m.status.code(),
        Some(1),
        "the bad pair still fails the merge"
    );
    assert_eq!(String::from_utf8_lossy(&m.stdout), stdout);
    assert_eq!(
        std::fs::read_to_string(&merged).unwrap(),
        std::fs::read_to_string(&whole).unwrap()
    );
    // A missing shard is refused, not merged into a smaller table.
    let partial = mcstereo(&["eval", "--merge", s(&parts[0]), s(&parts[1])]);
    assert_clean_failure(&partial, "missing pair indices");
}

#[test]
fn a_closed_stdout_ends_eval_quietly() {
    let dir = scratch("pipe");
    let list = eval_list(&dir, false);
    let mut child = Command::new(env!("CARGO_BIN_EXE_mcstereo"))
        .args([
            "eval",
            "--pairs",
            s(&list),
            "--weights",
            checkpoint(),
            "--iters",
            "1",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -1`: read the header, then close the pipe before the rows come.
    let mut header = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut header)
        .unwrap();
    assert!(header.starts_with("pair"), "{header}");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(
        !stderr.contains("panicked") && !stderr.contains("Broken pipe"),
        "{stderr}"
    );
}
