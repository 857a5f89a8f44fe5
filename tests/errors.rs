//! Errors have kinds callers match on: a missing file is `Io` with the
//! operating system's `NotFound`, a bad value `Parameter`, a pair over the
//! cap `Limits`, a run stopped by its callback `Cancelled` with the callback's
//! own error given back, and no library message names a command-line flag.

mod common;

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use common::bin::scratch;
use common::fixture_path;
use mcstereo::{Error, ErrorKind, MCStereo, Options};

fn model() -> MCStereo {
    MCStereo::builder()
        .threads(1)
        .load(fixture_path("case-a", "checkpoint.pth"))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn image(height: usize, width: usize) -> Tensor {
    Tensor::zeros((1, 3, height, width), DType::F32, &Device::Cpu).unwrap()
}

#[test]
fn a_missing_checkpoint_is_io_not_found_on_its_path() {
    let dir = scratch("errors-missing");
    let path = dir.join("nothing.pth");
    let e = MCStereo::builder().load(&path).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Io, "{e:?}");
    let io = e.io_error().expect("an I/O error");
    assert_eq!(io.kind(), std::io::ErrorKind::NotFound, "{e:?}");
    assert_eq!(e.path(), Some(path.as_path()));
    assert!(e.to_string().contains("does not exist"), "{e}");
}

/// The binary adds its advice, with its flag, to the library's message.
#[test]
fn the_command_line_says_where_to_get_missing_weights() {
    let dir = scratch("errors-cli");
    let path = dir.join("nothing.pth");
    let out = common::bin::mcstereo(&["bench", "--weights", common::bin::s(&path)]);
    common::bin::assert_clean_failure(&out, "nothing.pth: does not exist; download a released");
    common::bin::assert_clean_failure(&out, "then pass --weights FILE.pth");
}

#[test]
fn a_corrupt_checkpoint_is_a_weights_error_and_a_corrupt_image_decoding() {
    let dir = scratch("errors-corrupt");
    let bad = dir.join("bad.pth");
    std::fs::write(&bad, b"PK\x03\x04 not really a zip").unwrap();
    let e = MCStereo::builder().load(&bad).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Weights, "{e:?}");
    assert_eq!(e.path(), Some(bad.as_path()));
    let png = dir.join("cut.png");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n").unwrap();
    let e = mcstereo::io::load_image(&png).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Decoding, "{e:?}");
}

#[test]
fn a_write_into_a_missing_folder_is_io_with_the_path() {
    let dir = scratch("errors-write");
    let out = dir.join("no/such/d.npy");
    let map = mcstereo::io::FloatMap::disparity(mcstereo::io::Size::new(1, 1), vec![1.0]).unwrap();
    let e = mcstereo::io::write_map(&out, &map).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Io, "{e:?}");
    assert!(e.io_error().is_some(), "{e:?}");
}

#[test]
fn bad_values_are_parameters_and_pairs_over_the_cap_limits() {
    let model = model();
    let e = model
        .disparity(&image(32, 32), &image(32, 32), 0)
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Parameter, "{e}");
    let e = model
        .disparity(&image(32, 32), &image(32, 64), 1)
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Parameter, "{e}");
    let e = MCStereo::builder().threads(0).load("x.pth").unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Parameter, "{e}");
    let capped = model.with_max_pixels(Some(100));
    let e = capped
        .disparity(&image(32, 32), &image(32, 32), 1)
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Limits, "{e}");
}

/// The callback's own error, of the caller's type.
#[derive(Debug, thiserror::Error)]
#[error("enough")]
struct Enough(usize);

#[test]
fn a_run_stopped_by_its_callback_is_cancelled_and_gives_the_reason_back() {
    let model = model();
    let mut progress = |i: usize, _: usize| match i {
        2 => Err(Error::cancelled(Enough(i))),
        _ => Ok(()),
    };
    let (l, r) = (image(32, 32), image(32, 32));
    let options = Options {
        iters: 4,
        progress: Some(&mut progress),
        ..Options::default()
    };
    let e = model.run(&l, &r, options).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Cancelled, "{e:?}");
    let reason = e.into_cancel_reason().expect("cancelled");
    assert_eq!(
        reason.downcast::<Enough>().expect("the callback's error").0,
        2
    );
}

#[test]
fn a_bug_says_it_is_one() {
    let e = Error::bug("the context encoder must give 3 GRU levels");
    assert_eq!(e.kind(), ErrorKind::Bug);
    assert!(e.to_string().starts_with("a bug in mcstereo: "), "{e}");
}

/// String literals of the library (src/ without the binary's cli/) that hold
/// `--word`: the binary adds its flags to messages, the library never does.
#[test]
fn library_messages_name_no_command_line_flag() {
    let mut found = Vec::new();
    scan(
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/src")),
        &mut found,
    );
    assert!(
        found.is_empty(),
        "flags in library messages:\n{}",
        found.join("\n")
    );
}

fn scan(dir: &Path, found: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() && !path.ends_with("cli") {
            scan(&path, found);
        } else if path.extension().is_some_and(|e| e == "rs") && !path.ends_with("main.rs") {
            let text = std::fs::read_to_string(&path).unwrap();
            for (n, line) in text.lines().enumerate() {
                if names_a_flag(line) {
                    found.push(format!("{}:{}: {}", path.display(), n + 1, line.trim()));
                }
            }
        }
    }
}

/// A line, outside comments and tests' process arguments, whose string
/// literal holds `--` followed by a letter.
fn names_a_flag(line: &str) -> bool {
    let code = line.trim_start();
    if code.starts_with("//") || code.contains(".args(") {
        return false;
    }
    code.split('"').skip(1).step_by(2).any(|text| {
        text.match_indices("--")
            .any(|(i, _)| text[i + 2..].starts_with(|c: char| c.is_ascii_lowercase()))
    })
}
