//! Numbers bounded where they are parsed, values that cannot run refused
//! before they run, output streams that fail, and names that could rewrite
//! the terminal, run through the binary as a user does.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use common::bin::{
    assert_clean_failure, assert_ok, infer_case_b, infer_case_b_args, mcstereo, s, scratch,
};
use common::fixture_path;
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::io::{write_pfm, FloatMap, Size};
use mcstereo::Config;

fn checkpoint() -> PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

fn case_b(name: &str) -> PathBuf {
    fixture_path("case-b", name)
}

/// `mcstereo args` through `sh -c 'exec mcstereo "$@" REDIRECTIONS'`, for
/// streams a `Command` cannot set up (a closed stdout, `/dev/full`).
fn mcstereo_redirected(redirections: &str, args: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("exec \"$0\" \"$@\" {redirections}"))
        .arg(env!("CARGO_BIN_EXE_mcstereo"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run sh")
}

/// Exit code 1 (an error, not a usage error or a panic's 101).
fn assert_exit_1(out: &Output, what: &str) {
    assert_eq!(
        out.status.code(),
        Some(1),
        "{what}: stderr {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// ---------------------------------------------------------------------------
// 7: bench
// ---------------------------------------------------------------------------

fn bench(extra: &[&str]) -> Output {
    let mut args = vec!["bench", "--random-weights"];
    args.extend_from_slice(extra);
    mcstereo(&args)
}

#[test]
fn bench_numbers_out_of_range_are_refused_in_one_line() {
    let cases: [(&[&str], &str); 6] = [
        (
            &["--repeats", "1000000000"],
            "--repeats 1000000000 is outside 1..=1000",
        ),
        (
            &["--height", "18446744073709551615"],
            "--height 18446744073709551615 is outside 1..=32768",
        ),
        (&["--width", "32769"], "--width 32769 is outside 1..=32768"),
        (&["--width", "0"], "--width 0 is outside 1..=32768"),
        (
            &["--iters", "0"],
            "--iters: the iteration count must be at least 1, got 0",
        ),
        (
            &["--iters", "1001"],
            "--iters: the iteration count must be at most 1000 (the released models use 32), got 1001",
        ),
    ];
    for (args, message) in cases {
        let out = bench(args);
        assert_clean_failure(&out, message);
        assert_exit_1(&out, message);
    }
    // Each count of a --threads list runs its own copy of the model.
    let counts = vec!["1"; 65].join(",");
    let out = bench(&["--threads", &counts]);
    assert_clean_failure(&out, "--threads lists 65 counts, over 64");
    assert_exit_1(&out, "65 thread counts");
}

/// A usage error shows what was typed with its control characters escaped
/// (clap strips escape sequences itself, but left a carriage return, which
/// lets a value overwrite its own line).
#[test]
fn usage_errors_escape_what_was_typed() {
    let out = bench(&["--height", "1\t\rx"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("invalid value '1\\t\\rx'"), "{stderr}");
    assert!(!out.stderr.contains(&b'\r'), "{stderr}");
}

/// `infer`'s check (cli::memory::check_fits) refuses before anything is
/// allocated: 32768 x 32768 would need about 1.6 TB.
#[test]
fn bench_sizes_go_through_infers_memory_check() {
    let out = bench(&["--height", "32768", "--width", "32768"]);
    assert_clean_failure(&out, "32768x32768 needs about 1600.39 GiB");
    assert_exit_1(&out, "32768 x 32768");
    let out = bench(&["--height", "128", "--width", "256", "--max-pixels", "1000"]);
    assert_clean_failure(
        &out,
        "pads to 256x128 = 32768 pixels, over the cap of 1000 pixels",
    );
    assert_exit_1(&out, "--max-pixels");
    // The edge of the sides runs.
    let out = bench(&[
        "--height",
        "1",
        "--width",
        "32",
        "--iters",
        "1",
        "--repeats",
        "1",
        "--threads",
        "1",
    ]);
    assert_ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("1x32, 1 iterations"));
}

// ---------------------------------------------------------------------------
// 8: max_disp against the pyramid, depth past f32
// ---------------------------------------------------------------------------

/// A model folder of the real weights with `max_disp`, config.json written
/// as `convert` writes it.
fn model_with_max_disp(dir: &Path, max_disp: usize) -> PathBuf {
    let folder = dir.join(format!("model-{max_disp}"));
    let config = Config {
        max_disp: 16,
        ..Config::default()
    };
    mcstereo::checkpoint::convert::convert(&checkpoint(), &folder, &config).unwrap();
    assert!(folder.join(WEIGHTS_FILE).is_file());
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(folder.join(CONFIG_FILE)).unwrap()).unwrap();
    assert_eq!(json["max_disp"], 16, "the field this test edits");
    json["max_disp"] = max_disp.into();
    std::fs::write(folder.join(CONFIG_FILE), json.to_string()).unwrap();
    folder
}

/// 16 is the smallest max_disp whose coarsest pyramid level holds the 2 costs
/// the lookup interpolates between; 15 (like 12-14, inside 4..=1024) holds 1
/// and used to fail inside the lookup.
#[test]
fn the_smallest_max_disp_runs_and_one_less_is_refused_with_the_rule() {
    let dir = scratch("numbers-max-disp");
    let out_file = dir.join("d.npy");
    let refused = infer_case_b(&model_with_max_disp(&dir, 15), &out_file, "1", &[]);
    assert_clean_failure(&refused, "max_disp = 15 is too small");
    assert_clean_failure(&refused, "config.json");
    assert_clean_failure(&refused, "max_disp / 4 / 2 = 1 costs");
    assert_clean_failure(&refused, "max_disp must be at least 16");
    assert_exit_1(&refused, "max_disp 15");
    assert!(!out_file.exists(), "nothing written for a refused config");

    let ran = infer_case_b(&model_with_max_disp(&dir, 16), &out_file, "1", &[]);
    assert_ok(&ran);
    let (shape, disparity) = mcstereo::io::read_npy_f32(&out_file).unwrap();
    assert_eq!(shape, [96, 160]);
    assert!(disparity.iter().all(|d| d.is_finite()));
}

/// f * baseline = 1e60 puts every depth past f32: no pixel has a depth, so
/// the PLY has no point (and a PLY without points fails the pair).
#[test]
fn depth_past_f32_is_invalid_and_gives_no_point() {
    let dir = scratch("numbers-huge-depth");
    let (out_file, ply) = (dir.join("d.npy"), dir.join("c.ply"));
    let ply_arg = s(&ply).to_owned();
    let out = infer_case_b(
        &checkpoint(),
        &out_file,
        "1",
        &["--focal", "1e30", "--baseline", "1e30", "--ply", &ply_arg],
    );
    assert_clean_failure(&out, "--ply: no pixel has a valid depth");
    assert!(!ply.exists() && !out_file.exists());
}

// ---------------------------------------------------------------------------
// 9: stdout and stderr that fail
// ---------------------------------------------------------------------------

#[test]
fn a_full_stderr_is_exit_1_not_a_panic() {
    let dir = scratch("numbers-stderr-full");
    let args = infer_case_b_args(&checkpoint(), &dir.join("d.npy"), "1");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = mcstereo_redirected("2>/dev/full", &args);
    assert_eq!(out.status.code(), Some(1), "its 'wrote' line is lost");
    // An error that cannot be shown still ends the run with 1.
    let out = mcstereo_redirected(
        "2>/dev/full",
        &["bench", "--random-weights", "--iters", "0"],
    );
    assert_eq!(out.status.code(), Some(1));
    let out = mcstereo_redirected("2>&-", &["bench", "--random-weights", "--iters", "0"]);
    assert_eq!(out.status.code(), Some(1));
}

/// A one-scene Middlebury folder: the case-b pair, a ground truth of 10 px.
fn tiny_middlebury(dir: &Path) -> PathBuf {
    let scene = dir.join("root/Scene");
    std::fs::create_dir_all(&scene).unwrap();
    std::fs::copy(case_b("left.png"), scene.join("im0.png")).unwrap();
    std::fs::copy(case_b("right.png"), scene.join("im1.png")).unwrap();
    let gt = FloatMap::disparity(Size::new(96, 160), vec![10.0; 96 * 160]).unwrap();
    write_pfm(scene.join("disp0GT.pfm"), &gt).unwrap();
    dir.join("root")
}

#[test]
fn eval_results_that_cannot_be_written_are_not_a_success() {
    let dir = scratch("numbers-eval-stdout");
    let root = tiny_middlebury(&dir);
    let w = checkpoint();
    let args = common::bin::eval_middlebury_args(&root, &w);
    let closed = mcstereo_redirected(">&-", &args);
    assert_clean_failure(&closed, "stdout is closed: the results cannot be written");
    assert_exit_1(&closed, "eval >&-");
    let full = mcstereo_redirected(">/dev/full", &args);
    assert_clean_failure(&full, "cannot write the results to stdout");
    assert_exit_1(&full, "eval >/dev/full");
    // Results sent to /dev/null on purpose are a success.
    assert_ok(&mcstereo_redirected(">/dev/null", &args));
}

/// Refused before the model loads: 1000 timed runs at 512 x 1024 would take
/// hours before the first result line found stdout closed.
#[test]
fn a_closed_stdout_is_refused_before_bench_runs() {
    let args = [
        "bench",
        "--random-weights",
        "--height",
        "512",
        "--width",
        "1024",
        "--repeats",
        "1000",
    ];
    let out = mcstereo_redirected(">&-", &args);
    assert_clean_failure(&out, "stdout is closed: the results cannot be written");
    assert_exit_1(&out, "bench >&-");
}

// ---------------------------------------------------------------------------
// 10: messages
// ---------------------------------------------------------------------------

#[test]
fn control_characters_in_printed_names_are_escaped() {
    let dir = scratch("numbers-escape");
    let left = dir.join("a\x1b[2J\nb\t.png");
    std::fs::write(&left, b"not a png").unwrap();
    let (r, w, out_file) = (case_b("right.png"), checkpoint(), dir.join("d.npy"));
    let out = mcstereo(&[
        "infer",
        "--weights",
        s(&w),
        "--left",
        s(&left),
        "--right",
        s(&r),
        "--output",
        s(&out_file),
    ]);
    assert_clean_failure(&out, "a\\033[2J\\nb\\t.png");
    assert!(
        !out.stderr.iter().any(|&b| b == 0x1b || b == b'\t'),
        "raw control bytes: {:?}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn calib_image_sides_are_named_under_their_key_as_written() {
    let dir = scratch("numbers-calib");
    let calib = dir.join("calib.txt");
    // A byte-order mark first, as Windows editors write.
    std::fs::write(
        &calib,
        "\u{feff}cam0=[100 0 80; 0 100 48; 0 0 1]\ndoffs=0\nbaseline=50\nwidth=160\nheight=-96\n",
    )
    .unwrap();
    let (out_file, depth) = (dir.join("d.npy"), dir.join("z.npy"));
    let (calib_arg, depth_arg) = (s(&calib).to_owned(), s(&depth).to_owned());
    let out = infer_case_b(
        &checkpoint(),
        &out_file,
        "1",
        &["--calib", &calib_arg, "--depth", &depth_arg],
    );
    assert_clean_failure(
        &out,
        "key 'height': the image height '-96' is not a whole number in 1..=32768",
    );
    assert!(!out_file.exists());
}
