//! Running the `mcstereo` binary as a user does, and judging how it failed.

use std::path::Path;
use std::process::{Command, Output};

/// `mcstereo bench` of random weights on a 16x32 image: the cheapest model run.
pub const TINY_BENCH: [&str; 6] = [
    "bench",
    "--random-weights",
    "--height",
    "16",
    "--width",
    "32",
];

pub fn mcstereo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mcstereo"))
        .args(args)
        .output()
        .expect("run mcstereo")
}

/// An empty scratch folder for one test, removed when the test passes.
pub fn scratch(tag: &str) -> mcstereo::testing::TempDir {
    mcstereo::testing::TempDir::new(&format!("cli-{tag}"))
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The arguments of `infer` on case-b's pair with `weights` into `out`.
pub fn infer_case_b_args(weights: &Path, out: &Path, iters: &str) -> Vec<String> {
    let (l, r) = (
        super::fixture_path("case-b", "left.png"),
        super::fixture_path("case-b", "right.png"),
    );
    let paths = [weights, &l, &r, out].map(|p| s(p).to_owned());
    let [weights, l, r, out] = paths;
    ["infer", "--weights", &weights, "--left", &l, "--right", &r]
        .into_iter()
        .chain(["--iters", iters, "--output", &out])
        .map(str::to_owned)
        .collect()
}

/// The arguments of `eval` of the Middlebury scenes under `root` with
/// `weights`, one iteration.
pub fn eval_middlebury_args<'a>(root: &'a Path, weights: &'a Path) -> [&'a str; 9] {
    let (root, weights) = (s(root), s(weights));
    [
        "eval",
        "--dataset",
        "middlebury",
        "--root",
        root,
        "--weights",
        weights,
        "--iters",
        "1",
    ]
}

/// Runs `infer` on case-b's pair into `out`, `extra` appended.
pub fn infer_case_b(weights: &Path, out: &Path, iters: &str, extra: &[&str]) -> Output {
    let mut args = infer_case_b_args(weights, out, iters);
    args.extend(extra.iter().map(|e| e.to_string()));
    mcstereo(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

pub fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "mcstereo failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Exit code non-zero, exactly one stderr line that mentions `needle`, no panic.
pub fn assert_clean_failure(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected a failure, stderr: {stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "panic: {stderr}"
    );
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.starts_with("note:")).collect();
    assert_eq!(lines.len(), 1, "want one error line, got: {stderr}");
    assert!(
        stderr.contains(needle),
        "stderr should mention {needle:?}: {stderr}"
    );
}

/// A usage error: exit code 2 and clap's whole message (what is wrong,
/// mentioning `needle`, then the usage), no panic.
pub fn assert_usage_error(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "want a usage error: {stderr}");
    assert!(!stderr.contains("panicked"), "panic: {stderr}");
    assert!(
        stderr.contains(needle) && stderr.contains("--help"),
        "want {needle:?} and clap's hint in: {stderr}"
    );
}
