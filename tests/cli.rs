//! The `mcstereo` binary as a user runs it: outputs, formats, conversion, and
//! clean failures (non-zero exit, one line on stderr, nothing half-written).

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::bin::{assert_clean_failure, assert_ok, assert_usage_error, mcstereo, s, scratch};
use common::{fixture_path, load};
use mcstereo::io::{read_kitti_png, read_npy_map, read_pfm, Size};

fn checkpoint() -> PathBuf {
    fixture_path("case-a", "checkpoint.pth")
}

/// Runs `infer` on case-b's pair (10 iterations, as the dump) into `out`.
fn infer_case_b(weights: &Path, out: &Path, extra: &[&str]) -> Output {
    common::bin::infer_case_b(weights, out, "10", extra)
}

#[test]
fn infer_npy_matches_the_original_and_other_formats_agree() {
    let dir = scratch("formats");
    let npy = dir.join("d.npy");
    assert_ok(&infer_case_b(&checkpoint(), &npy, &[]));
    let ours = read_npy_map(&npy).unwrap();
    let theirs = load("case-b", "disparity")
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(ours.size, Size::new(96, 160));
    let within = ours
        .data
        .iter()
        .zip(&theirs)
        .filter(|(a, b)| (*a - *b).abs() <= 0.01)
        .count();
    assert!(
        within as f64 >= 0.999 * theirs.len() as f64,
        "{within} of {} within 0.01 px",
        theirs.len()
    );

    let pfm = dir.join("d.pfm");
    assert_ok(&infer_case_b(&checkpoint(), &pfm, &[]));
    assert_eq!(
        read_pfm(&pfm).unwrap().data,
        ours.data,
        "PFM holds the same float32 values"
    );

    let png = dir.join("d.png");
    assert_ok(&infer_case_b(&checkpoint(), &png, &[]));
    let kitti = read_kitti_png(&png).unwrap();
    for (k, d) in kitti.data.iter().zip(&ours.data) {
        if *d > 0.0 {
            assert!((k - d).abs() <= 0.5 / 256.0 + 1e-6, "KITTI PNG {k} vs {d}");
        }
    }
    let color = dir.join("c.png");
    assert_ok(&infer_case_b(&checkpoint(), &color, &["--color"]));
    let picture = image::open(&color).unwrap();
    assert_eq!((picture.width(), picture.height()), (160, 96));
    assert!(matches!(picture.color(), image::ColorType::Rgb8));
}

#[test]
fn convert_then_infer_from_the_folder_is_bit_identical() {
    let dir = scratch("convert");
    let model_dir = dir.join("model");
    let out = mcstereo(&["convert", s(&checkpoint()), s(&model_dir)]);
    assert_ok(&out);
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        summary.contains("sha256") && summary.contains("parameters"),
        "{summary}"
    );
    assert!(
        model_dir.join("model.safetensors").is_file() && model_dir.join("config.json").is_file()
    );
    let (a, b) = (dir.join("pth.npy"), dir.join("dir.npy"));
    assert_ok(&infer_case_b(&checkpoint(), &a, &[]));
    assert_ok(&infer_case_b(&model_dir, &b, &[]));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn batch_mode_reports_bad_pairs_and_goes_on() {
    let dir = scratch("batch");
    let (left, right, out) = (dir.join("left"), dir.join("right"), dir.join("out"));
    for d in [&left, &right, &out] {
        std::fs::create_dir_all(d).unwrap();
    }
    for side in ["left", "right"] {
        let src = fixture_path("case-b", &format!("{side}.png"));
        std::fs::copy(&src, dir.join(side).join("a.png")).unwrap();
        std::fs::write(dir.join(side).join("b.png"), b"not a png").unwrap();
    }
    let o = mcstereo(&[
        "infer",
        "--weights",
        s(&checkpoint()),
        "--left",
        s(&left),
        "--right",
        s(&right),
        "--output-dir",
        s(&out),
        "--iters",
        "2",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "a failed pair must fail the run: {stderr}"
    );
    assert!(
        stderr.contains("1 of 2 pairs written") && stderr.contains("b.png"),
        "{stderr}"
    );
    let written: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        written,
        vec![std::ffi::OsString::from("a.npy")],
        "only the good pair, no temp files"
    );
}

#[test]
fn bad_inputs_fail_cleanly() {
    let dir = scratch("bad");
    let ck = checkpoint();
    let good = fixture_path("case-b", "left.png");
    let other_size = fixture_path("case-a", "left.png");
    let not_image = dir.join("notes.png");
    std::fs::write(&not_image, b"hello").unwrap();
    let out = dir.join("o.npy");
    let run = |l: &Path, r: &Path, o: &Path, extra: &[&str]| {
        let mut args = vec![
            "infer",
            "--weights",
            s(&ck),
            "--left",
            s(l),
            "--right",
            s(r),
            "--output",
            s(o),
        ];
        args.extend_from_slice(extra);
        mcstereo(&args)
    };
    assert_clean_failure(
        &run(&dir.join("missing.png"), &good, &out, &[]),
        "missing.png",
    );
    assert_clean_failure(&run(&not_image, &good, &out, &[]), "notes.png");
    assert_clean_failure(&run(&good, &other_size, &out, &[]), "one size");
    assert_clean_failure(
        &run(&good, &good, &dir.join("o.tiff"), &[]),
        "unknown extension",
    );
    assert_clean_failure(
        &run(
            &good,
            &good,
            &dir.join("no/such/dir/o.npy"),
            &["--iters", "1"],
        ),
        "does not exist",
    );
    assert_usage_error(&run(&good, &good, &out, &["--iters", "0"]), "--iters");
    assert_clean_failure(
        &run(&good, &good, &out, &["--max-pixels", "100"]),
        "--max-pixels",
    );
    assert!(
        std::fs::read_dir(&dir).unwrap().count() == 1,
        "nothing but notes.png may be left behind"
    );
}

#[test]
fn no_checkpoint_says_where_to_get_one() {
    let good = fixture_path("case-b", "left.png");
    let o = mcstereo(&[
        "infer",
        "--left",
        s(&good),
        "--right",
        s(&good),
        "--output",
        "/tmp/x.npy",
    ]);
    assert_clean_failure(&o, "MiaoJieF/MC-Stereo");
}

#[test]
fn eval_on_the_motorcycle_pair_prints_metrics() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/middlebury");
    assert!(
        root.join("Motorcycle/disp0GT.pfm").is_file(),
        "missing {}",
        root.display()
    );
    let o = mcstereo(&common::bin::eval_middlebury_args(&root, &checkpoint()));
    assert_ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let json = stdout.lines().last().unwrap();
    let v: serde_json::Value = serde_json::from_str(json).unwrap_or_else(|e| panic!("{e}: {json}"));
    assert_eq!(v["images"], 1);
    let epe = v["per_image_mean"]["epe"].as_f64().unwrap();
    assert!(epe.is_finite() && epe > 0.0, "{json}");
    assert!(stdout.contains("Motorcycle"), "{stdout}");
}

/// `verify` on case-a passes every stage; the same dump with one update-block
/// output nudged by 1 % makes it flag that stage and exit 1.
#[test]
fn verify_passes_on_the_dump_and_flags_a_wrong_stage() {
    let case_a = fixture_path("case-a", "");
    let weights = checkpoint();
    let args = |dumps: &Path| -> Vec<String> {
        ["verify", "--dumps", s(dumps), "--weights", s(&weights)]
            .map(String::from)
            .to_vec()
    };
    let run = |dumps: &Path| {
        let a = args(dumps);
        mcstereo(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let out = run(&case_a);
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    for row in [
        "fnet left",
        "initial top-k",
        "it31_upsampled",
        "it16_next top-k",
    ] {
        assert!(stdout.contains(row), "no row {row}: {stdout}");
    }
    assert!(stdout.contains("end to end (32 iterations)"), "{stdout}");
    assert!(!stdout.contains("<--"), "{stdout}");

    let nudged = scratch("verify-nudged");
    for entry in std::fs::read_dir(&case_a).unwrap() {
        let path = entry.unwrap().path();
        std::os::unix::fs::symlink(&path, nudged.join(path.file_name().unwrap())).unwrap();
    }
    let net1 = nudged.join("it05_out_net1.npy");
    let (shape, data) = mcstereo::io::read_npy_f32(&net1).unwrap();
    std::fs::remove_file(&net1).unwrap();
    let scaled: Vec<f32> = data.iter().map(|v| v * 1.01).collect();
    mcstereo::io::write_npy_f32(&net1, &shape, &scaled).unwrap();
    let out = run(&nudged);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let flagged: Vec<&str> = stdout.lines().filter(|l| l.contains("<--")).collect();
    assert_eq!(flagged.len(), 1, "{stdout}");
    assert!(flagged[0].starts_with("it05_net1"), "{stdout}");
    let _ = std::fs::remove_dir_all(&nudged);
}

/// `mcstereo bench --json` of random weights on a 16x32 image, one iteration.
fn tiny_bench() -> std::process::Command {
    bench_of_iterations("1")
}

/// `mcstereo bench --json` of random weights on a 16x32 image.
fn bench_of_iterations(iters: &str) -> std::process::Command {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_mcstereo"));
    cmd.args(common::bin::TINY_BENCH)
        .args(["--iters", iters, "--json"]);
    cmd
}

/// `bench --json` with `MCSTEREO_ISA` set reports that tier, and the matmul tier the gemm
/// crate picks (which the variable does not cap); a tier the CPU lacks is a clean error.
#[test]
fn bench_reports_the_tier_it_ran() {
    use mcstereo_kernels::isa::{self, Isa};
    let run = |isa: &str| {
        tiny_bench()
            .args(["--repeats", "1"])
            .env(isa::ENV_VAR, isa)
            .output()
            .expect("run mcstereo")
    };
    for tier in Isa::available() {
        let out = run(tier.name());
        assert_ok(&out);
        let line = String::from_utf8_lossy(&out.stdout);
        let json: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
        println!("bench: {tier} -> {json}");
        assert_eq!(json["isa"], tier.name());
        assert_eq!(json["matmul_isa"], isa::matmul_isa().name());
    }
    for tier in Isa::ALL.into_iter().filter(|t| !t.is_supported()) {
        assert_clean_failure(&run(tier.name()), isa::ENV_VAR);
    }
    assert_clean_failure(&run("sse9"), isa::ENV_VAR);
}

/// `bench --threads 1,2 --json` prints one line per count, the second with its
/// speed-up over the first: per-round ratios of the two counts' times, so they lie
/// between the ratios of the extreme times.
#[test]
fn bench_pairs_thread_counts() {
    let out = tiny_bench()
        .args(["--repeats", "3", "--threads", "1,2"])
        .output()
        .expect("run mcstereo");
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    println!("bench --threads 1,2: {lines:?}");
    assert_eq!(lines.len(), 2, "{stdout}");
    let (one, two) = (&lines[0], &lines[1]);
    assert_eq!(
        (one["threads"].as_u64(), two["threads"].as_u64()),
        (Some(1), Some(2))
    );
    assert!(one.get("speedup_median").is_none(), "{one}");
    assert_eq!(two["speedup_over_threads"], 1);
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let (lo, hi) = (
        f(one, "min_s") / f(two, "max_s"),
        f(one, "max_s") / f(two, "min_s"),
    );
    let (smin, smed, smax) = (
        f(two, "speedup_min"),
        f(two, "speedup_median"),
        f(two, "speedup_max"),
    );
    assert!(
        lo <= smin && smin <= smed && smed <= smax && smax <= hi,
        "{two}"
    );
}

/// `assert_clean_failure`, with exit code 1 and no output file.
fn assert_refused(out: &Output, needles: &[&str], output: &Path) {
    assert_clean_failure(out, needles[0]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "stderr should say {needle:?}: {stderr}"
        );
    }
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!output.exists(), "{} was written", output.display());
}

/// A real PNG whose IHDR is made to claim `width` x `height` (CRC fixed):
/// the header reads, and its pixel data covers only the real image.
fn png_claiming(path: &Path, width: u32, height: u32) {
    let small = path.with_extension("small.png");
    image::GrayImage::from_pixel(8, 8, image::Luma([9]))
        .save(&small)
        .unwrap();
    let mut png = std::fs::read(&small).unwrap();
    png[16..20].copy_from_slice(&width.to_be_bytes());
    png[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = crc32fast::hash(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(path, png).unwrap();
}

#[test]
fn images_are_sized_from_their_headers_before_decoding() {
    let dir = scratch("sized");
    let out_file = dir.join("d.npy");
    let ckpt = checkpoint();
    let infer = |left: &Path, right: &Path, extra: &[&str]| {
        let mut args = vec!["infer", "--weights", s(&ckpt), "--left", s(left)];
        args.extend([
            "--right",
            s(right),
            "--output",
            s(&out_file),
            "--iters",
            "1",
        ]);
        args.extend(extra);
        mcstereo(&args)
    };
    // Two 8192 x 8192 headers with --max-pixels 1000: refused by size. Had
    // they been decoded first, the error would be about their missing data.
    let (l, r) = (dir.join("l.png"), dir.join("r.png"));
    png_claiming(&l, 8192, 8192);
    png_claiming(&r, 8192, 8192);
    let out = infer(&l, &r, &["--max-pixels", "1000"]);
    assert_refused(
        &out,
        &["over the cap of 1000 pixels", "--max-pixels", "l.png"],
        &out_file,
    );
    // 32768 x 32767 gray: 1 GiB decoded, 12.9 GB as 3 float planes.
    png_claiming(&l, 32768, 32767);
    let out = infer(&l, &r, &[]);
    assert_refused(&out, &["l.png", "32768x32767", "3 float planes"], &out_file);
    // A JPEG cut to a third of its bytes (it used to give exit 0 and garbage).
    let (jl, jr) = (dir.join("l.jpg"), dir.join("r.jpg"));
    let pair = image::open(fixture_path("case-b", "left.png")).unwrap();
    pair.save(&jl).unwrap();
    pair.save(&jr).unwrap();
    let bytes = std::fs::read(&jl).unwrap();
    std::fs::write(&jl, &bytes[..bytes.len() / 3]).unwrap();
    let out = infer(&jl, &jr, &[]);
    assert_refused(&out, &["l.jpg", "JPEG"], &out_file);
}

#[cfg(unix)]
#[test]
fn fifos_devices_and_endless_files_are_refused_at_once() {
    let dir = scratch("fifo");
    let out_file = dir.join("d.npy");
    let fifo = dir.join("left.png");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let right = fixture_path("case-b", "right.png");
    let ckpt = checkpoint();
    // A FIFO as --left used to hang; refused before the model loads.
    let out = mcstereo(&[
        "infer",
        "--weights",
        "/no/such.pth",
        "--left",
        s(&fifo),
        "--right",
        s(&right),
        "--output",
        s(&out_file),
    ]);
    assert_refused(&out, &["left.png: is a FIFO"], &out_file);
    // --pairs and eval --merge on /dev/zero used to read until memory ran out.
    let out = mcstereo(&[
        "infer",
        "--weights",
        s(&ckpt),
        "--pairs",
        "/dev/zero",
        "--output-dir",
        s(&dir),
    ]);
    assert_refused(&out, &["--pairs: /dev/zero: is a device"], &out_file);
    let out = mcstereo(&["eval", "--merge", "/dev/zero"]);
    assert_refused(&out, &["--merge: /dev/zero: is a device"], &out_file);
    // Over the 64 MiB text cap: refused from the size.
    let big = dir.join("pairs.txt");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(mcstereo::io::MAX_TEXT_BYTES + 1)
        .unwrap();
    let out = mcstereo(&["eval", "--merge", s(&big)]);
    assert_refused(&out, &["pairs.txt", "over the limit", "64 MiB"], &out_file);
}

#[test]
fn thread_counts_are_refused_before_the_model_loads() {
    let dir = scratch("threads");
    let out_file = dir.join("d.npy");
    let (l, r) = (
        fixture_path("case-b", "left.png"),
        fixture_path("case-b", "right.png"),
    );
    let cap = mcstereo::max_threads().to_string();
    // The weights do not exist: the thread count is checked first.
    for threads in ["0", "100000"] {
        let out = mcstereo(&[
            "infer",
            "--weights",
            "/no/such.pth",
            "--left",
            s(&l),
            "--right",
            s(&r),
            "--output",
            s(&out_file),
            "--threads",
            threads,
        ]);
        assert_refused(&out, &["--threads", &cap], &out_file);
    }
    let out = mcstereo(&[
        "bench",
        "--weights",
        "/no/such.pth",
        "--threads",
        "1,100000",
    ]);
    assert_refused(
        &out,
        &["--threads: 100000 threads is over the cap", &cap],
        &out_file,
    );
}

/// `bench --stages --json` adds a line with every stage of the cascade that
/// ran, each with its seconds and share: the update block of each cascade
/// stage appears (3 at 20 iterations), and the shares add up to 1.
#[test]
fn bench_stages_cover_the_cascade() {
    let out = bench_of_iterations("20")
        .args(["--repeats", "1", "--stages"])
        .output()
        .expect("run mcstereo");
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("a stages line");
    let json: serde_json::Value = serde_json::from_str(last).unwrap();
    let stages = json["stages"]
        .as_object()
        .unwrap_or_else(|| panic!("{last}"));
    for name in [
        "fnet",
        "cnet",
        "volume",
        "lookup",
        "update_block_0",
        "update_block_1",
        "update_block_2",
        "refine",
        "upsample",
        "other",
        "total",
    ] {
        assert!(
            stages[name]["s"].as_f64().unwrap_or(-1.0) >= 0.0,
            "{name}: {last}"
        );
    }
    let shares: f64 = stages
        .iter()
        .filter(|(name, _)| *name != "total")
        .map(|(_, v)| v["share"].as_f64().unwrap())
        .sum();
    assert!((shares - 1.0).abs() < 1e-9, "{shares}: {last}");
}
