//! `cargo test` replays every fuzz input through the fuzz targets' own
//! bodies (`fuzz/src/readers.rs`, `fuzz/src/cli_files.rs`, included here by
//! path): the seeds `fuzz/seeds.py` writes (from the fixtures in ../shared
//! and `fuzz/seeds/`), the grown corpus `fuzz/corpus/<target>/` where a fuzz
//! run left one, and every committed crash input `fuzz/crashes/<target>/`.
//! Each must be read or refused with an error naming its source, without a
//! panic; a crash input that panics again is a regression.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::Command;

use mcstereo::testing::TempDir;

#[allow(dead_code)]
#[path = "../fuzz/src/support.rs"]
mod support;

#[path = "../fuzz/src/readers.rs"]
mod readers;

#[cfg(feature = "cli")]
#[path = "../fuzz/src/cli_files.rs"]
mod cli_files;

/// `outln!` and `errln!` name their modules as `$crate::cli::stdout` and
/// `$crate::cli::stderr`, as in the binary.
#[cfg(feature = "cli")]
mod cli {
    pub(crate) use super::cli_files::{stderr, stdout};
}

type Target = fn(&[u8]);

/// Every fuzz target (`fuzz/Cargo.toml`'s binaries) and its body.
fn targets() -> Vec<(&'static str, Target)> {
    let mut targets: Vec<(&'static str, Target)> = vec![
        ("pth", readers::pth),
        ("pth_pickle", readers::pth_pickle),
        ("pretrained_folder", readers::pretrained_folder),
        ("image", readers::image),
        ("pfm", readers::pfm),
        ("npy", readers::npy),
        ("kitti_png", readers::kitti_png),
        ("calib", readers::calib),
        ("rig", readers::rig),
    ];
    #[cfg(feature = "cli")]
    targets.extend([
        ("pairs", cli_files::pairs as Target),
        ("merge", cli_files::merge as Target),
    ]);
    targets
}

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The files of `folder`, sorted; none if it does not exist.
fn files(folder: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("a folder entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

/// Runs `target` on each of `inputs`, as found and as the fuzz build's
/// decoders read them ([`as_fuzzed`]); the inputs that panicked, with the panic.
fn panics(target: Target, inputs: &[PathBuf]) -> Vec<String> {
    let mut failures = Vec::new();
    for input in inputs {
        let data = std::fs::read(input).expect("a fuzz input is readable");
        let fixed = as_fuzzed(&data);
        let mut variants = vec![("", &data)];
        if fixed != data {
            variants.push((" (CRCs fixed)", &fixed));
        }
        for (variant, data) in variants {
            let outcome = catch_unwind(AssertUnwindSafe(|| target(data)));
            let Err(payload) = outcome else { continue };
            let message = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            failures.push(format!("{}{variant}: {message}", input.display()));
        }
    }
    failures
}

/// `data` as the fuzz build's PNG decoder reads it: the png crate skips
/// chunk CRCs under `cfg(fuzzing)`, so a crash input's CRCs are whatever the
/// mutation left, and an ordinary build would refuse it at the first one
/// before reaching the bug. Each whole chunk of a PNG gets its CRC
/// recomputed; other inputs are returned as they are.
fn as_fuzzed(data: &[u8]) -> Vec<u8> {
    let mut out = data.to_vec();
    if !out.starts_with(b"\x89PNG\r\n\x1a\n") {
        return out;
    }
    let mut at = 8;
    while let Some(head) = out.get(at..at + 8) {
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let Some(crc_at) = at.checked_add(8 + len).filter(|&end| end + 4 <= out.len()) else {
            break;
        };
        let crc = mcstereo::testing::crc32(&out[at + 4..crc_at]);
        out[crc_at..crc_at + 4].copy_from_slice(&crc.to_be_bytes());
        at = crc_at + 4;
    }
    out
}

/// The inputs `fuzz/seeds.py` writes into `folder` for `target`, and the
/// corpus a fuzz run grew for it, if any.
fn seeds_and_corpus(folder: &Path, target: &str) -> Vec<PathBuf> {
    let seeded = files(&folder.join(target));
    assert!(
        !seeded.is_empty(),
        "fuzz/seeds.py wrote no seed for {target}"
    );
    let grown = files(&fuzz_dir().join("corpus").join(target));
    [seeded, grown].concat()
}

/// Every committed crash input, with its target; a folder named after no
/// target is an error (its inputs would never be replayed).
fn crash_inputs() -> Vec<(Target, PathBuf)> {
    let crashes = fuzz_dir().join("crashes");
    let targets = targets();
    let mut inputs = Vec::new();
    for folder in std::fs::read_dir(&crashes).expect("fuzz/crashes/ exists") {
        let folder = folder.expect("a folder entry").path();
        let name = folder.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let Some(&(_, target)) = targets.iter().find(|(t, _)| *t == name) else {
            panic!("fuzz/crashes/{name}: not the name of a fuzz target");
        };
        inputs.extend(files(&folder).into_iter().map(|input| (target, input)));
    }
    inputs
}

/// One test, as the targets that read files share one scratch folder per
/// process (`MCSTEREO_FUZZ_SCRATCH`, read once), removed at its end.
#[test]
fn every_fuzz_input_is_read_or_refused_and_no_crash_input_panics_again() {
    let scratch = TempDir::new("fuzz-replay-scratch");
    std::env::set_var("MCSTEREO_FUZZ_SCRATCH", scratch.path());
    let seeds = TempDir::new("fuzz-replay-seeds");
    let status = Command::new("python3")
        .arg(fuzz_dir().join("seeds.py"))
        .arg(seeds.path())
        .status()
        .expect("python3 runs fuzz/seeds.py");
    assert!(status.success(), "fuzz/seeds.py failed: {status}");
    let mut failures = Vec::new();
    for (name, target) in targets() {
        failures.extend(panics(target, &seeds_and_corpus(seeds.path(), name)));
    }
    assert!(
        failures.is_empty(),
        "inputs that panic:\n{}",
        failures.join("\n")
    );
    // At least the PNG palette that png 0.18.1 panicked on (image target).
    let crashes = crash_inputs();
    assert!(!crashes.is_empty(), "no crash input under fuzz/crashes/");
    for (target, input) in &crashes {
        failures.extend(panics(*target, std::slice::from_ref(input)));
    }
    assert!(
        failures.is_empty(),
        "crash inputs that panic again:\n{}",
        failures.join("\n")
    );
}
