//! `mcstereo bench --frames N`: the first frame apart from the steady state.

mod common;

use common::bin::{assert_clean_failure, assert_ok, assert_usage_error, mcstereo, TINY_BENCH};

/// The cheapest model run, one iteration.
fn tiny(extra: &[&str]) -> std::process::Output {
    mcstereo(&[&TINY_BENCH[..], &["--iters", "1"], extra].concat())
}

#[test]
fn frames_report_the_first_the_median_and_the_p99_of_the_rest() {
    let out = tiny(&["--frames", "5", "--threads", "1", "--json"]);
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    println!("bench --frames 5: {json}");
    assert_eq!(
        (json["frames"].as_u64(), json["threads"].as_u64()),
        (Some(5), Some(1))
    );
    let seconds = |key: &str| {
        json[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} in {json}"))
    };
    let (first, median, p99) = (seconds("first_s"), seconds("median_s"), seconds("p99_s"));
    assert!(first > 0.0 && median > 0.0, "{json}");
    // Of four frames the p99 is the slowest, at least the median.
    assert!(p99 >= median, "{json}");
}

#[test]
fn frames_text_names_the_steady_state() {
    let out = tiny(&["--frames", "2"]);
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("2 frames"), "{stdout}");
    assert!(stdout.contains("the other 1: median"), "{stdout}");
}

#[test]
fn frames_refuse_a_count_without_a_steady_state_and_a_list_of_threads() {
    assert_clean_failure(&tiny(&["--frames", "1"]), "--frames 1");
    let two_counts = ["--frames", "3", "--threads", "1,2"];
    assert_clean_failure(&tiny(&two_counts), "--threads one count");
    let with_stages = tiny(&["--frames", "3", "--stages"]);
    assert_usage_error(&with_stages, "--stages");
}
