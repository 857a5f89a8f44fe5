//! The memory budget on the real process: the estimate is an upper bound of
//! what a run adds to the address space, and a pair over the budget is
//! refused by a check, in one line, never by the allocator.

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};

use candle_core::{Device, Tensor};
use common::bin::{assert_clean_failure, s, scratch};
use common::fixture_path;
use mcstereo::io::{ChannelOrder, Size, StereoImage};
use mcstereo::model::memory::estimate;
use mcstereo::predict::{predict, Request};
use mcstereo::{Error, MCStereo};

const MIB: u64 = 1 << 20;

/// How far from the threshold the runs are: the refusal gives the budget to
/// 0.01 GiB (5 MiB either way), and decoding the pair adds a few MiB between
/// the check on the headers and the one in the library.
const MARGIN: u64 = 24 * MIB;

/// Sizes from a small crop to VGA: the fixed part of the estimate dominates
/// the first, the per-pixel part the last.
const SIZE_CLASSES: [(u32, u32); 3] = [(96, 160), (256, 448), (480, 640)];

fn checkpoint() -> String {
    s(&fixture_path("case-a", "checkpoint.pth")).to_owned()
}

/// A textured RGB PNG, different per `seed`, so the run does real work.
fn write_png(path: &Path, height: u32, width: u32, seed: u32) {
    let image = image::RgbImage::from_fn(width, height, |x, y| {
        let v = |c: u32| ((x * 7 + y * 3 + seed * 11 + c * 29) ^ (x * y)) as u8;
        image::Rgb([v(0), v(1), v(2)])
    });
    image.save(path).unwrap();
}

/// `mcstereo infer` of the pair with `ulimit -v` at `limit` bytes.
fn infer_under(limit: u64, left: &Path, right: &Path, out: &Path) -> Output {
    let pair = ["--left", s(left), "--right", s(right)];
    mcstereo_under(limit, &[&pair[..], &["--output", s(out)]].concat())
}

/// `mcstereo infer --iters 1` with `args`, under `ulimit -v` at `limit` bytes.
fn mcstereo_under(limit: u64, args: &[&str]) -> Output {
    let weights = checkpoint();
    Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {} && exec \"$0\" \"$@\"", limit / 1024))
        .arg(env!("CARGO_BIN_EXE_mcstereo"))
        .args(["infer", "--weights", &weights, "--iters", "1"])
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .output()
        .expect("run sh")
}

/// What the process holds when the pair is checked plus the estimate: the
/// `ulimit -v` under which the check is on the edge; and the estimate. Under
/// a limit of the estimate alone, the address space the process already holds
/// (binary, weights, threads) leaves too little: the refusal says how much
/// was left, and so what the process held.
fn threshold(height: u32, width: u32, left: &Path, right: &Path, out: &Path) -> (u64, u64) {
    let need = estimate(height as usize, width as usize).peak_bytes as u64;
    let probe = infer_under(need, left, right, out);
    assert_clean_failure(&probe, "RLIMIT_AS");
    (need - allowed_bytes(&probe) + need, need)
}

/// The budget a refusal says the address-space limit allows, in bytes.
fn allowed_bytes(out: &Output) -> u64 {
    let stderr = String::from_utf8_lossy(&out.stderr);
    let gib = stderr
        .split("ulimit -v) allows ")
        .nth(1)
        .and_then(|rest| rest.split(" GiB").next())
        .and_then(|n| n.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("no address-space budget in: {stderr}"));
    (gib * (1u64 << 30) as f64) as u64
}

#[test]
fn each_size_class_runs_just_above_its_estimate_and_is_refused_just_below() {
    let dir = scratch("memory-classes");
    for (height, width) in SIZE_CLASSES {
        let (left, right) = (dir.join("l.png"), dir.join("r.png"));
        let out = dir.join(format!("d{height}x{width}.npy"));
        write_png(&left, height, width, 1);
        write_png(&right, height, width, 2);
        let (threshold, need) = self::threshold(height, width, &left, &right, &out);

        let above = infer_under(threshold + MARGIN, &left, &right, &out);
        assert_eq!(
            above.status.code(),
            Some(0),
            "{width}x{height} under {} MiB (estimate {} MiB + held {} MiB + margin): {}",
            (threshold + MARGIN) / MIB,
            need / MIB,
            (threshold - need) / MIB,
            String::from_utf8_lossy(&above.stderr)
        );
        assert!(out.is_file(), "{width}x{height}: no disparity written");

        let below = infer_under(threshold - MARGIN, &left, &right, &out);
        assert_eq!(below.status.code(), Some(1), "{width}x{height} just below");
        assert_clean_failure(
            &below,
            "the address-space limit (RLIMIT_AS, ulimit -v) allows",
        );
        assert!(
            String::from_utf8_lossy(&below.stderr)
                .contains(&format!("{width}x{height} needs about")),
            "{width}x{height}: the refusal names the size"
        );
    }
}

#[test]
fn a_batch_with_the_left_right_check_runs_just_above_the_estimate() {
    // The second pass and the second pair find the heap the first left: the
    // check must count it as free, not refuse them.
    let dir = scratch("memory-batch");
    let (height, width) = SIZE_CLASSES[1];
    let (lefts, rights, outs) = (dir.join("left"), dir.join("right"), dir.join("out"));
    std::fs::create_dir_all(&lefts).unwrap();
    std::fs::create_dir_all(&rights).unwrap();
    for (i, name) in ["a.png", "b.png"].into_iter().enumerate() {
        write_png(&lefts.join(name), height, width, 2 * i as u32);
        write_png(&rights.join(name), height, width, 2 * i as u32 + 1);
    }
    let probe_out = dir.join("probe.npy");
    let (threshold, _) = threshold(
        height,
        width,
        &lefts.join("a.png"),
        &rights.join("a.png"),
        &probe_out,
    );
    let args = [
        "--left",
        s(&lefts),
        "--right",
        s(&rights),
        "--output-dir",
        s(&outs),
        "--lr-check",
    ];
    let run = mcstereo_under(threshold + MARGIN, &args);
    assert_eq!(
        run.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for name in ["a.npy", "b.npy"] {
        assert!(outs.join(name).is_file(), "{name} not written");
    }
}

fn model() -> MCStereo {
    MCStereo::from_pretrained(fixture_path("case-a", "checkpoint.pth"), &Device::Cpu).unwrap()
}

#[test]
fn a_rust_caller_is_refused_a_pair_beyond_the_budget_before_allocating_it() {
    // 2^20 squared pixels would take petabytes: the check alone can say so.
    let e = model().check_fits(1 << 20, 1 << 20).unwrap_err();
    assert!(matches!(e, Error::Memory(_)), "{e:?}");
    assert!(
        e.to_string().starts_with("1048576x1048576 needs about "),
        "{e}"
    );
}

#[test]
fn max_pixels_replaces_the_budget_in_every_entry_point() {
    let model = model().with_max_pixels(Some(1000));
    let image =
        StereoImage::from_interleaved(Size::new(64, 96), 1, ChannelOrder::Rgb, &[7u8; 64 * 96])
            .unwrap();
    let e = predict(&model, &image, &image, &Request::new(1), &mut |_, _| Ok(())).unwrap_err();
    assert!(matches!(e, Error::Memory(_)), "{e:?}");
    assert!(
        e.to_string()
            .contains("= 6144 pixels, over the cap of 1000 pixels"),
        "{e}"
    );
    let tensor = Tensor::zeros((1, 3, 64, 96), candle_core::DType::F32, &Device::Cpu).unwrap();
    let e = model.disparity(&tensor, &tensor, 1).unwrap_err();
    assert!(matches!(e, Error::Memory(_)), "{e:?}");
    let right = mcstereo::Options {
        iters: 1,
        view: mcstereo::View::Right,
        ..mcstereo::Options::default()
    };
    let e = model.run(&tensor, &tensor, right).unwrap_err();
    assert!(matches!(e, Error::Memory(_)), "{e:?}");
    // A cap above the size lets the same pair run.
    let model = model.with_max_pixels(Some(6144));
    assert!(model.disparity(&tensor, &tensor, 1).is_ok());
}
