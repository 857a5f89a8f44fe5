//! The bodies of the fuzz targets of the binary's own readers, `--pairs`
//! lists and `eval --merge` files, compiled in here by path with the
//! modules they use (the binary's modules are not part of the library).
//! They read files, as the binary does, so the input is written to one.
//! The crate that includes this file gives the macros of `stderr` and
//! `stdout` their `$crate::cli` paths (see `lib.rs`).

#[allow(dead_code)]
#[path = "../../src/cli/fault.rs"]
pub(crate) mod fault;
#[allow(dead_code)]
#[path = "../../src/cli/pairs.rs"]
mod pairs;
#[allow(dead_code)]
#[path = "../../src/cli/report.rs"]
mod report;
#[allow(dead_code)]
#[path = "../../src/cli/stage.rs"]
mod stage;
#[allow(dead_code)]
#[path = "../../src/cli/stderr.rs"]
pub(crate) mod stderr;
#[allow(dead_code)]
#[path = "../../src/cli/stdout.rs"]
pub(crate) mod stdout;

use super::support::{assert_names, write_input};

/// A `--pairs` list, read by the binary's `cli/pairs.rs` with the columns
/// of `eval` (left right gt, gt optional).
pub fn pairs(data: &[u8]) {
    let path = write_input("pairs.txt", data);
    if let Err(e) = pairs::read_list(&path, &["left", "right", "gt"], 1) {
        // With its causes, as the binary prints it ("--pairs: FILE: ...").
        assert_names(&format!("{e:#}"), &path);
    }
}

/// An `eval --json-out` file given to `eval --merge`, read by the binary's
/// `cli/report.rs`.
pub fn merge(data: &[u8]) {
    let path = write_input("shard.jsonl", data);
    // Errors without a file are legitimate here ("--merge: no totals line"
    // is about the set of files), so only the absence of panics is checked.
    let _ = report::read_shards(&[path]);
}
