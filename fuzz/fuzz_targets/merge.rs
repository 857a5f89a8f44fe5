//! An `eval --json-out` file given to `eval --merge`, read by the binary's own
//! `cli/report.rs` (compiled in here by path with the `stdout`, `stderr`,
//! `stage` and `fault` modules it uses: the binary's modules are not part of
//! the library).
#![no_main]
#![allow(dead_code)]

#[path = "../../src/cli/fault.rs"]
mod fault;
#[path = "../../src/cli/stderr.rs"]
mod stderr;
#[path = "../../src/cli/stdout.rs"]
mod stdout;
#[path = "../../src/cli/report.rs"]
mod report;
#[path = "../../src/cli/stage.rs"]
mod stage;

/// `outln!` and `errln!` name their modules as `$crate::cli::stdout` and
/// `$crate::cli::stderr`, as in the binary.
mod cli {
    pub(crate) use super::{stderr, stdout};
}

use libfuzzer_sys::fuzz_target;
use mcstereo_fuzz::write_input;

fuzz_target!(|data: &[u8]| {
    let path = write_input("shard.jsonl", data);
    // Errors without a file are legitimate here ("--merge: no totals line"
    // is about the set of files), so only the absence of panics is checked.
    let _ = report::read_shards(&[path]);
});
