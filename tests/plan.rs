//! A run as a user meets it: the binary never destroys a file that is not
//! its output, refuses what it cannot do before the model loads, writes a
//! pair's outputs all or not at all, and says exactly what is wrong.
//!
//! A refusal is shown to come before the load: it is the same refusal with a
//! weights file that cannot be loaded as with the case-a checkpoint.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::bin::{assert_ok, mcstereo, s};
use common::fixture_path;
use sha2::{Digest, Sha256};

fn checkpoint() -> PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

/// Every file under `dir` with the SHA-256 of its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() && !path.is_symlink() {
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path).unwrap_or_default();
                files.insert(path, Sha256::digest(bytes).to_vec());
            }
        }
    }
    files
}

/// A folder with the case-b pair as left.png / right.png.
fn workspace(tag: &str) -> mcstereo::testing::TempDir {
    common::case_b_pair(tag)
}

/// `args` with `{W}` replaced by `weights`.
fn with_weights<'a>(args: &[&'a str], weights: &'a str) -> Vec<&'a str> {
    args.iter()
        .map(|a| if *a == "{W}" { weights } else { a })
        .collect()
}

/// Runs `args` (`{W}` standing for the weights) and asserts a refusal that
/// names `needle`, comes before the model loads and changes no file in `dir`.
fn assert_refused_before_load(dir: &Path, args: &[&str], needle: &str) -> String {
    let before = snapshot(dir);
    let ck = checkpoint();
    let out = mcstereo(&with_weights(args, s(&ck)));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !out.status.success(),
        "expected a refusal: {args:?}\n{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains(needle), "want {needle:?} in: {stderr}");
    // The same refusal with weights that cannot be loaded: it does not
    // depend on the load.
    let junk = dir
        .join("..")
        .join(format!("junk-{}.pth", std::process::id()));
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    let again = mcstereo(&with_weights(args, s(&junk)));
    std::fs::remove_file(&junk).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&again.stderr),
        stderr,
        "the refusal must come before the weights are read"
    );
    assert_eq!(
        snapshot(dir),
        before,
        "a refused run changed files: {args:?}"
    );
    stderr
}

/// `infer` on the workspace's pair with the case-a weights and one iteration.
fn infer_ws(dir: &Path, extra: &[&str]) -> Output {
    let ck = checkpoint();
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    let mut args = with_weights(&pair_args(s(&l), s(&r)), s(&ck));
    args.extend_from_slice(&["--iters", "1"]);
    args.extend_from_slice(extra);
    mcstereo(&args)
}

/// `infer --pairs LIST --output-dir OUT`, `{W}` for the weights.
fn pairs_into<'a>(list: &'a Path, out: &'a Path) -> [&'a str; 7] {
    let (list, out) = (s(list), s(out));
    [
        "infer",
        "--weights",
        "{W}",
        "--pairs",
        list,
        "--output-dir",
        out,
    ]
}

fn pair_args<'a>(left: &'a str, right: &'a str) -> Vec<&'a str> {
    vec![
        "infer",
        "--weights",
        "{W}",
        "--left",
        left,
        "--right",
        right,
    ]
}

#[test]
fn outputs_onto_inputs_are_refused_before_the_load() {
    let dir = workspace("plan-inputs");
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    let base = pair_args(s(&l), s(&r));
    let run = |extra: &[&str], needle: &str| {
        let mut args = base.clone();
        args.extend_from_slice(extra);
        assert_refused_before_load(&dir, &args, needle)
    };
    let m = run(&["--output", s(&l)], "is the left image");
    assert!(m.contains("refusing to overwrite"), "{m}");
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    let dotdot = dir.join("sub/../right.png");
    run(&["--output", s(&dotdot)], "is the right image");
    std::os::unix::fs::symlink(&l, dir.join("link.png")).unwrap();
    run(&["--output", s(&dir.join("link.png"))], "is the left image");
    let o = dir.join("o.npy");
    run(
        &["--output", s(&o), "--lr-check", "--mask", s(&l)],
        "--mask",
    );
    // A folder of inputs as the output folder.
    let folder = pair_args(s(&dir), s(&dir));
    let mut args = folder.clone();
    args.extend_from_slice(&["--output-dir", s(&dir), "--format", "png"]);
    assert_refused_before_load(&dir, &args, "an input of this run");
    // The weights, the calibration and the --pairs file are inputs too.
    let weights = dir.join("w.npy");
    std::fs::write(&weights, b"weights").unwrap();
    let mut args = pair_args(s(&l), s(&r));
    args[2] = s(&weights);
    args.extend_from_slice(&["--output", s(&weights)]);
    let before = snapshot(&dir);
    let out = mcstereo(&args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("this is the --weights"), "{stderr}");
    assert_eq!(snapshot(&dir), before);
    let calib = dir.join("calib.png");
    std::fs::write(&calib, "cam0=[1 0 1; 0 1 1; 0 0 1]\ndoffs=0\nbaseline=1\n").unwrap();
    run(
        &[
            "--output",
            s(&calib),
            "--calib",
            s(&calib),
            "--depth",
            s(&dir.join("z.npy")),
        ],
        "the --calib file",
    );
    let list = dir.join("pairs.png");
    std::fs::write(&list, "left.png right.png left.png\n").unwrap();
    let args = ["infer", "--weights", "{W}", "--pairs", s(&list)];
    assert_refused_before_load(&dir, &args, "is the left image");
    std::fs::write(&list, "left.png right.png pairs.png\n").unwrap();
    assert_refused_before_load(&dir, &args, "the --pairs file");
    // eval: the pair list, the images and the ground truth.
    let eval_list = dir.join("list.txt");
    std::fs::write(&eval_list, "left.png right.png gt.pfm\n").unwrap();
    let eval = |out: &Path, needle: &str| {
        let args = [
            "eval",
            "--weights",
            "{W}",
            "--pairs",
            s(&eval_list),
            "--json-out",
            s(out),
        ];
        assert_refused_before_load(&dir, &args, needle);
    };
    eval(&eval_list, "the --pairs file");
    eval(&l, "the left image");
    eval(&dir.join("gt.pfm"), "the ground truth");
}

#[test]
fn colliding_outputs_are_refused_with_the_pairs_named() {
    let dir = workspace("plan-collide");
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    let mut args = pair_args(s(&l), s(&r));
    let x = dir.join("x.npy");
    args.extend_from_slice(&["--output", s(&x), "--confidence", s(&x)]);
    let m = assert_refused_before_load(&dir, &args, "same file");
    assert!(
        m.contains("--output of") && m.contains("--confidence of"),
        "{m}"
    );
    let mut args = pair_args(s(&l), s(&r));
    args.extend_from_slice(&[
        "--output",
        s(&x),
        "--depth",
        s(&x),
        "--focal",
        "10",
        "--baseline",
        "1",
    ]);
    assert_refused_before_load(&dir, &args, "--depth of");

    // a.png and a.jpg in one folder, and a glob over two collections.
    for side in ["l", "r"] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
        for name in ["a.png", "a.jpg"] {
            std::fs::copy(&l, dir.join(side).join(name)).unwrap();
        }
    }
    let out = dir.join("out");
    let (ld, rd) = (dir.join("l"), dir.join("r"));
    let mut args = pair_args(s(&ld), s(&rd));
    args.extend_from_slice(&["--output-dir", s(&out)]);
    let m = assert_refused_before_load(&dir, &args, "a.npy");
    assert!(m.contains("a.png") && m.contains("a.jpg"), "{m}");
    assert!(m.contains("--name-from-path"), "{m}");
    assert!(!out.exists(), "a refused run must not create --output-dir");
    for c in ["c1", "c2"] {
        let scene = dir.join("coll").join(c).join("scene_a");
        std::fs::create_dir_all(&scene).unwrap();
        std::fs::copy(&l, scene.join("im0.png")).unwrap();
        std::fs::copy(&r, scene.join("im1.png")).unwrap();
    }
    let (gl, gr) = (
        format!("{}/coll/*/scene_a/im0.png", s(&dir)),
        format!("{}/coll/*/scene_a/im1.png", s(&dir)),
    );
    let mut args = pair_args(&gl, &gr);
    args.extend_from_slice(&["--output-dir", s(&out)]);
    let m = assert_refused_before_load(&dir, &args, "scene_a_im0.npy");
    assert!(m.contains("c1/scene_a") && m.contains("c2/scene_a"), "{m}");
    // A duplicated --pairs line, and shards that would overwrite each other.
    let list = dir.join("pairs.txt");
    std::fs::write(&list, "left.png right.png\nleft.png right.png\n").unwrap();
    for shard in [None, Some("0/2")] {
        let mut args = vec![
            "infer",
            "--weights",
            "{W}",
            "--pairs",
            s(&list),
            "--output-dir",
            s(&out),
        ];
        if let Some(sh) = shard {
            args.extend_from_slice(&["--shard", sh]);
        }
        assert_refused_before_load(&dir, &args, "left.npy");
    }

    // --name-from-path keeps the path below the common folder.
    let ck = checkpoint();
    let mut args = with_weights(&pair_args(&gl, &gr), s(&ck));
    args.extend_from_slice(&["--output-dir", s(&out), "--name-from-path", "--iters", "1"]);
    assert_ok(&mcstereo(&args));
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["c1_scene_a_im0.png.npy", "c2_scene_a_im0.png.npy"]);
}

#[test]
fn non_utf8_names_keep_their_own_output_names() {
    use std::os::unix::ffi::OsStrExt;
    let dir = workspace("plan-bytes");
    let l = dir.join("left.png");
    for side in ["l", "r"] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
        for name in [&b"\xff1.png"[..], &b"\xfe2.png"[..]] {
            std::fs::copy(&l, dir.join(side).join(std::ffi::OsStr::from_bytes(name))).unwrap();
        }
    }
    let (out, ld, rd) = (dir.join("out"), dir.join("l"), dir.join("r"));
    let ck = checkpoint();
    let args = [
        "infer",
        "--weights",
        s(&ck),
        "--left",
        s(&ld),
        "--right",
        s(&rd),
        "--output-dir",
        s(&out),
        "--iters",
        "1",
    ];
    assert_ok(&mcstereo(&args));
    let mut names: Vec<Vec<u8>> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().as_bytes().to_vec())
        .collect();
    names.sort();
    assert_eq!(names, [b"\xfe2.npy".to_vec(), b"\xff1.npy".to_vec()]);
}

#[test]
fn unwritable_folders_bad_values_and_options_that_do_nothing_are_refused() {
    let dir = workspace("plan-flags");
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    let o = dir.join("o.npy");
    let run = |extra: &[&str], needle: &str| {
        let mut args = pair_args(s(&l), s(&r));
        args.extend_from_slice(extra);
        assert_refused_before_load(&dir, &args, needle)
    };
    // /proc takes no new files, even from root (a chmod'ed folder would).
    let m = run(
        &[
            "--output",
            s(&o),
            "--ply",
            "/proc/p.ply",
            "--focal",
            "9",
            "--baseline",
            "1",
        ],
        "cannot write in the folder /proc",
    );
    assert!(m.contains("--ply /proc/p.ply"), "{m}");
    run(&["--output", "/proc/o.npy"], "--output /proc/o.npy");
    run(
        &["--output", s(&dir.join("missing/o.npy"))],
        "does not exist",
    );
    run(&["--output", s(&o), "--threads", "0"], "--threads");
    run(&["--output", s(&o), "--max-pixels", "0"], "--max-pixels");
    run(
        &[
            "--output",
            s(&dir.join("o.png")),
            "--color",
            "--max-disp",
            "nan",
        ],
        "--max-disp",
    );
    run(
        &["--output", s(&o), "--color"],
        "--color changes only .png outputs",
    );
    run(
        &["--output", s(&o), "--max-disp", "9"],
        "--max-disp sets the top",
    );
    run(&["--output", s(&o), "--format", "png"], "drop --format");
    run(
        &["--output", s(&o), "--focal", "9", "--baseline", "1"],
        "--focal/--baseline is used only",
    );
    let calib = dir.join("calib.txt");
    std::fs::write(&calib, "cam0=[9 0 1; 0 9 1; 0 0 1]\ndoffs=0\nbaseline=1\n").unwrap();
    run(
        &["--output", s(&o), "--calib", s(&calib)],
        "--calib is used only",
    );
    let z = dir.join("z.npy");
    run(
        &["--output", s(&o), "--max-depth", "5"],
        "--max-depth limits",
    );
    run(
        &[
            "--output",
            s(&o),
            "--max-depth",
            "5",
            "--depth",
            s(&z),
            "--calib",
            s(&calib),
        ],
        "--max-depth limits",
    );
    run(&["--output", s(&dir.join("noext"))], "no extension");
    // eval refuses an unwritable --json-out before scoring.
    let list = dir.join("list.txt");
    std::fs::write(&list, "left.png right.png gt.pfm\n").unwrap();
    let args = [
        "eval",
        "--weights",
        "{W}",
        "--pairs",
        s(&list),
        "--json-out",
        "/proc/x.jsonl",
    ];
    assert_refused_before_load(&dir, &args, "--json-out /proc/x.jsonl");
    // A bad --pairs file creates no --output-dir.
    let out = dir.join("new-out");
    std::fs::write(&list, "left.png\n").unwrap();
    let args = pairs_into(&list, &out);
    assert_refused_before_load(&dir, &args, "line 1");
    assert!(!out.exists());
}

#[test]
fn a_pair_that_fails_while_writing_leaves_no_output() {
    let dir = workspace("plan-all-or-nothing");
    let (o, p) = (dir.join("o.npy"), dir.join("p.ply"));
    std::fs::write(&o, b"an older result").unwrap();
    let before = snapshot(&dir);
    let out = infer_ws(
        &dir,
        &[
            "--output",
            s(&o),
            "--ply",
            s(&p),
            "--focal",
            "100",
            "--baseline",
            "3",
            "--max-depth",
            "0.001",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--max-depth 0.001"),
        "0 vertices is an error: {stderr}"
    );
    assert_eq!(
        snapshot(&dir),
        before,
        "no output, no temporary, the old o.npy kept"
    );
}

#[test]
fn long_output_names_fit_their_temporaries() {
    let dir = workspace("plan-long");
    let name = format!("{}.npy", "d".repeat(251)); // 255 bytes, NAME_MAX
    let o = dir.join(&name);
    assert_ok(&infer_ws(&dir, &["--output", s(&o)]));
    mcstereo::io::read_npy_map(&o).unwrap();
}

/// Starts a batch of `n` pairs, sends `signal` once the first output is
/// written, and returns how it ended with the workspace, whose `out` folder
/// holds the outputs (the workspace is removed when dropped).
fn interrupted_batch(tag: &str, signal: &str) -> (Output, mcstereo::testing::TempDir) {
    let dir = workspace(tag);
    let l = dir.join("left.png");
    for side in ["l", "r"] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
        for i in 0..40 {
            std::fs::copy(&l, dir.join(side).join(format!("{i:02}.png"))).unwrap();
        }
    }
    let out = dir.join("out");
    let ck = checkpoint();
    let child = Command::new(env!("CARGO_BIN_EXE_mcstereo"))
        .args([
            "infer",
            "--weights",
            s(&ck),
            "--left",
            s(&dir.join("l")),
            "--right",
            s(&dir.join("r")),
            "--output-dir",
            s(&out),
            "--iters",
            "1",
            "--confidence",
            "c.png",
            "--lr-check",
            "--mask",
            "m.png",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let first = out.join("00_m.png");
    let start = Instant::now();
    while !first.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no output after 60 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    (child.wait_with_output().unwrap(), dir)
}

fn assert_only_complete_outputs(out: &Path) {
    let names: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.starts_with('.')),
        "temporaries left: {names:?}"
    );
    let pairs: Vec<&String> = names.iter().filter(|n| n.ends_with(".npy")).collect();
    assert!(
        !pairs.is_empty() && pairs.len() < 40,
        "interrupted mid-run: {names:?}"
    );
    for npy in pairs {
        let stem = npy.trim_end_matches(".npy");
        mcstereo::io::read_npy_map(out.join(npy)).unwrap();
        for extra in ["c.png", "m.png"] {
            let path = out.join(format!("{stem}_{extra}"));
            assert!(path.is_file(), "{npy} written without {}", path.display());
        }
    }
}

#[test]
fn sigint_and_sigterm_leave_only_complete_pairs() {
    for (signal, code) in [("-INT", 130), ("-TERM", 143)] {
        let (output, dir) = interrupted_batch(&format!("plan-signal{code}"), signal);
        assert_eq!(output.status.code(), Some(code), "{signal}");
        assert_only_complete_outputs(&dir.join("out"));
    }
}

#[test]
fn usage_errors_print_clap_s_whole_message() {
    let l = fixture_path("case-b", "left.png");
    let base = [
        "infer",
        "--left",
        s(&l),
        "--right",
        s(&l),
        "--output",
        "/tmp/never.npy",
    ];
    let usage = |extra: &[&str], needles: &[&str]| {
        let mut args = base.to_vec();
        args.extend_from_slice(extra);
        let out = mcstereo(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        for n in needles {
            assert!(stderr.contains(n), "want {n:?} in: {stderr}");
        }
    };
    usage(
        &["--focal", "200", "--depth", "/tmp/z.npy"],
        &["--baseline <BASELINE>", "Usage:"],
    );
    usage(&["--mask", "/tmp/m.png"], &["--lr-check", "Usage:"]);
    usage(&["--format", "xyz"], &["npy", "pfm", "png"]);
    usage(&["--color", "red"], &["turbo", "gray"]);
    let out = mcstereo(&["infer"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--left") && stderr.contains("--right"),
        "{stderr}"
    );
    // A negative --focal reaches the calibration check, which names it.
    let mut args = base.to_vec();
    args.extend_from_slice(&[
        "--focal",
        "-200",
        "--baseline",
        "3",
        "--depth",
        "/tmp/z.npy",
    ]);
    let out = mcstereo(&args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("focal length must be finite and > 0, got -200"),
        "{stderr}"
    );
    // Every default and allowed value is in the help.
    let help = String::from_utf8_lossy(&mcstereo(&["infer", "--help"]).stdout).to_string();
    for want in [
        "bare --lr-check: 1.0",
        "turbo, gray",
        "[default: npy]",
        "npy, pfm, png",
        "[default: 32]",
    ] {
        assert!(help.contains(want), "help lacks {want:?}");
    }
}

#[test]
fn a_calibration_says_what_it_read_and_fits_the_image_or_is_refused() {
    let dir = workspace("plan-calib");
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    let (o, z) = (dir.join("o.npy"), dir.join("z.npy"));
    let calib = dir.join("calib.txt");
    let run = |text: &str, extra: &[&str], needle: &str| {
        std::fs::write(&calib, text).unwrap();
        let mut args = pair_args(s(&l), s(&r));
        args.extend_from_slice(&["--output", s(&o), "--calib", s(&calib), "--depth", s(&z)]);
        args.extend_from_slice(extra);
        assert_refused_before_load(&dir, &args, needle)
    };
    let m = run("P_rect_03: 1 0 0 0 0 1 0 0 0 0 1 0\n", &[], "'P_rect_02'");
    assert!(m.contains("read as a KITTI calib_cam_to_cam.txt"), "{m}");
    run("", &[], "not a calibration");
    run("\u{1}garbage\n", &[], "not a calibration");
    // case-b is 160x96: a calibration for the 320x192 original.
    let full = "cam0=[200 0 150; 0 200 90; 0 0 1]\ndoffs=8\nbaseline=100\nwidth=320\nheight=192\n";
    let twice = format!("{full}doffs=9\n");
    run(&twice, &[], "'doffs' is given twice");
    let fy = full.replace("0 200 90", "0 190 90");
    run(&fy, &[], "fx = 200 and fy = 190 differ");
    let m = run(full, &[], "320x192 images but this one is 160x96");
    assert!(
        m.contains("--calib-scale auto") && m.contains("calib.txt"),
        "{m}"
    );
    let unsized_calib = "cam0=[200 0 150; 0 200 90; 0 0 1]\ndoffs=8\nbaseline=100\n";
    run(
        unsized_calib,
        &["--calib-scale", "auto"],
        "gives no image size",
    );
    // Rescaled: f, cx, cy and doffs halve, so Z = 100 * 100 / (d + 4).
    std::fs::write(&calib, full).unwrap();
    let ck = checkpoint();
    let mut args = with_weights(&pair_args(s(&l), s(&r)), s(&ck));
    args.extend_from_slice(&["--output", s(&o), "--calib", s(&calib), "--depth", s(&z)]);
    args.extend_from_slice(&["--calib-scale", "auto", "--iters", "1"]);
    assert_ok(&mcstereo(&args));
    let d = mcstereo::io::read_npy_map(&o).unwrap();
    let depth = mcstereo::io::read_npy_map(&z).unwrap();
    for (&d, &zv) in d.data.iter().zip(&depth.data).step_by(97) {
        let want = 100.0 * 100.0 / (d as f64 + 4.0);
        assert!(
            ((zv as f64) - want).abs() <= 1e-3 * want,
            "Z {zv} for d {d}, want {want}"
        );
    }
}

/// A Middlebury-style root: A and B complete, C without im1.png, D with a
/// ground truth of the wrong size.
fn dataset_with_bad_scenes(dir: &Path) -> PathBuf {
    let root = dir.join("mb");
    for scene in ["A", "B", "C", "D"] {
        let d = root.join(scene);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::copy(dir.join("left.png"), d.join("im0.png")).unwrap();
        if scene != "C" {
            std::fs::copy(dir.join("right.png"), d.join("im1.png")).unwrap();
        }
        let (w, h) = if scene == "D" { (10, 10) } else { (160, 96) };
        let size = mcstereo::io::Size::new(h, w);
        let gt = mcstereo::io::FloatMap::disparity(size, vec![5.0; w * h]).unwrap();
        mcstereo::io::write_pfm(d.join("disp0GT.pfm"), &gt).unwrap();
    }
    root
}

#[test]
fn dataset_runs_survive_bad_scenes_and_merge_only_one_run() {
    let dir = workspace("plan-dataset");
    let root = dataset_with_bad_scenes(&dir);
    let ck = checkpoint();
    let shard = |i: usize, iters: &str| {
        let part = dir.join(format!("part{i}-{iters}.jsonl"));
        let sh = format!("{i}/2");
        let args = [
            "eval",
            "--dataset",
            "middlebury",
            "--root",
            s(&root),
            "--weights",
            s(&ck),
            "--iters",
            iters,
            "--shard",
            &sh,
            "--json-out",
            s(&part),
        ];
        let out = mcstereo(&args);
        (out, part)
    };
    // Shard 0 holds A and C, shard 1 B and D: each scores its good scene
    // and fails its bad one, naming what is wrong.
    let (out0, part0) = shard(0, "1");
    let (out1, part1) = shard(1, "1");
    let (e0, e1) = (
        String::from_utf8_lossy(&out0.stderr),
        String::from_utf8_lossy(&out1.stderr),
    );
    assert_eq!(out0.status.code(), Some(1), "{e0}");
    assert!(
        e0.contains("C/im1.png") && e0.contains("1 of 2 pairs failed: C"),
        "{e0}"
    );
    assert!(
        String::from_utf8_lossy(&out0.stdout).contains("\nA "),
        "A is scored"
    );
    assert_eq!(out1.status.code(), Some(1), "{e1}");
    assert!(
        e1.contains("D/disp0GT.pfm is 10x10 but the images are 160x96"),
        "{e1}"
    );
    // The totals line records the run.
    let text = std::fs::read_to_string(&part0).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let run = &last["run"];
    assert_eq!(run["iterations"], 1);
    assert_eq!(run["dataset"], "middlebury");
    assert_eq!(run["precision"], "split:conv1");
    assert_eq!(run["weights_sha256"].as_str().unwrap().len(), 64);
    assert_eq!(run["pair_list_sha256"].as_str().unwrap().len(), 64);
    assert_eq!(run["root"], s(&root.canonicalize().unwrap()));
    // The two shards merge into one run with both bad scenes failed.
    let merged = mcstereo(&["eval", "--merge", s(&part0), s(&part1)]);
    let stderr = String::from_utf8_lossy(&merged.stderr);
    assert_eq!(merged.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("2 of 4 pairs failed: C, D"), "{stderr}");

    let refused = |files: &[&Path], needle: &str| {
        let before = snapshot(&dir);
        let mut args = vec!["eval", "--merge"];
        args.extend(files.iter().map(|f| s(f)));
        let out = mcstereo(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(needle), "want {needle:?} in {stderr}");
        assert!(out.stdout.is_empty(), "no table for a refused merge");
        assert_eq!(snapshot(&dir), before);
    };
    refused(&[&part0, &part0], "pair 0 (A) is in both");
    let args = [
        "eval",
        "--merge",
        s(&part0),
        s(&part1),
        "--json-out",
        s(&part1),
    ];
    let m = assert_refused_before_load(&dir, &args, "a --merge file");
    assert!(m.contains("refusing to overwrite"), "{m}");
    let (_, part1_iters2) = shard(1, "2");
    refused(&[&part0, &part1_iters2], "iterations is 2 there but 1");
    // Another dataset root (edited, as from another copy of the data).
    let other = dir.join("other-root.jsonl");
    let edited = std::fs::read_to_string(&part1)
        .unwrap()
        .replace(s(&root), "/elsewhere/mb");
    std::fs::write(&other, edited).unwrap();
    refused(&[&part0, &other], "root is \"/elsewhere/mb\" there");
}

#[test]
fn pair_lists_follow_shell_quoting_and_allow_comments() {
    let dir = workspace("plan-quoting");
    let spaced = dir.join("my scenes");
    std::fs::create_dir_all(&spaced).unwrap();
    std::fs::copy(dir.join("left.png"), spaced.join("left 1.png")).unwrap();
    std::fs::copy(dir.join("right.png"), spaced.join("right 1.png")).unwrap();
    let list = dir.join("pairs.txt");
    let text = "# left right output\n\
        \"my scenes/left 1.png\" my\\ scenes/right\\ 1.png 'out put.npy'  # the spaced pair\n\
        left.png right.png plain.npy # a trailing comment\n";
    std::fs::write(&list, text).unwrap();
    let ck = checkpoint();
    let args = [
        "infer",
        "--weights",
        s(&ck),
        "--pairs",
        s(&list),
        "--iters",
        "1",
    ];
    assert_ok(&mcstereo(&args));
    for out in ["out put.npy", "plain.npy"] {
        mcstereo::io::read_npy_map(dir.join(out)).unwrap();
    }
    std::fs::write(&list, "left.png \"right.png\n").unwrap();
    let args = pairs_into(&list, &dir);
    assert_refused_before_load(&dir, &args, "line 1: a quote is not closed");
}

#[test]
fn the_readme_says_how_tiny_disparities_are_stored_in_kitti_pngs() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let row = readme
        .lines()
        .find(|l| l.starts_with("  | `.png` | KITTI 16-bit"))
        .expect("the format table's KITTI row");
    assert!(row.contains("`0 < d < 1/512` is stored as 1"), "{row}");
    assert!(row.contains("saturates at 65535"), "{row}");
    use mcstereo::io::png::kitti_value;
    assert_eq!(kitti_value(1.0 / 1024.0), 1, "round(256 d) would give 0");
    assert_eq!(kitti_value(1e-30), 1);
    assert_eq!(kitti_value(300.0), 65535);
}
