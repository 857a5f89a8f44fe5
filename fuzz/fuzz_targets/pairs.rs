//! A `--pairs` list, read by the binary's own `cli/pairs.rs` (compiled in here
//! by path: the binary's modules are not part of the library), with the
//! columns of `eval` (left right gt, gt optional).
#![no_main]
#![allow(dead_code)]

#[path = "../../src/cli/pairs.rs"]
mod pairs;

use libfuzzer_sys::fuzz_target;
use mcstereo_fuzz::{assert_names, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("pairs.txt", data);
    if let Err(e) = pairs::read_list(&path, &["left", "right", "gt"], 1) {
        // With its causes, as the binary prints it ("--pairs: FILE: ...").
        assert_names(&format!("{e:#}"), &path);
    }
});
