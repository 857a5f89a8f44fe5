//! Files a hostile user (or a broken dataset) hands the binary: memory bombs,
//! stack bombs, lies in headers, files that are not files. Each is crafted
//! here and run through `mcstereo` in a child limited to a 2 GiB address space
//! (`ulimit -v`), with and without RUST_BACKTRACE=1. Every one must end with
//! exit code 1 and exactly one stderr line that names the offending file (or
//! option), no panic or backtrace text, no stray library output, and no
//! output file; none may hang.

mod common;

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::bin::s;
use common::fixture_path;
use common::pickle::{write_pth, Crafted, Pickle};
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::testing::crc32;
use mcstereo::Config;

/// The child's address-space limit, in KiB for `ulimit -v`: 2 GiB, far below
/// this machine's memory, so a bomb fails the test instead of the machine.
const ADDRESS_SPACE_KIB: u64 = 2 * 1024 * 1024;

/// What a good pair runs in (it runs in 768 MiB), and so where a pair that
/// is refused before it is decoded must be refused too.
const TIGHT_ADDRESS_SPACE_KIB: u64 = 1024 * 1024;

/// A run still going after this long counts as a hang and is killed.
const HANG: Duration = Duration::from_secs(60);

/// Text that must never reach the user: panics, backtrace hints, candle's own
/// prints, and running out of memory (a refusal must come from a check, not
/// from hitting the address-space limit: "--pairs /dev/zero: out of memory"
/// is the limit speaking, and without it the read would take all memory).
const FORBIDDEN: [&str; 6] = [
    "panicked",
    "backtrace",
    "skipping",
    "out of memory",
    "memory allocation",
    "cannot allocate memory",
];

// ---------------------------------------------------------------------------
// Running the binary under the limit
// ---------------------------------------------------------------------------

/// One case's folder: the crafted inputs, and an `out/` folder that must stay
/// empty. Removed when the test passes, kept for a look when it fails.
struct Case {
    dir: PathBuf,
    limit_kib: u64,
}

impl Case {
    fn new(tag: &str) -> Self {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("hostile-{}", std::process::id()))
            .join(tag);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("out")).unwrap();
        Case {
            dir,
            limit_kib: ADDRESS_SPACE_KIB,
        }
    }

    /// The same case under a tighter address-space limit.
    fn with_limit_kib(mut self, kib: u64) -> Self {
        self.limit_kib = kib;
        self
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn out(&self, name: &str) -> String {
        s(&self.dir.join("out").join(name)).to_owned()
    }

    /// Runs `args` twice (RUST_BACKTRACE unset, then 1) and asserts the clean
    /// refusal each time; `names` is what the one stderr line must contain.
    fn assert_refused(&self, args: &[&str], names: &str) {
        for backtrace in [false, true] {
            let run = run_limited(args, backtrace, &self.dir, self.limit_kib);
            let context = format!(
                "mcstereo {} (RUST_BACKTRACE={})",
                args.join(" "),
                if backtrace { "1" } else { "unset" }
            );
            assert!(!run.hung, "{context}: still running after {HANG:?}, killed");
            let stderr = &run.stderr;
            assert_eq!(
                run.code,
                Some(1),
                "{context}: expected exit code 1, got {:?}; stderr:\n{stderr}",
                run.code
            );
            let lines: Vec<&str> = stderr.lines().collect();
            assert_eq!(
                lines.len(),
                1,
                "{context}: want one stderr line, got:\n{stderr}"
            );
            assert!(
                lines[0].contains(names),
                "{context}: the error should name {names}: {stderr}"
            );
            let lower = stderr.to_lowercase();
            for word in FORBIDDEN {
                assert!(
                    !lower.contains(word),
                    "{context}: '{word}' on stderr:\n{stderr}"
                );
            }
            let written: Vec<_> = std::fs::read_dir(self.dir.join("out"))
                .unwrap()
                .map(|e| e.unwrap().file_name())
                .collect();
            assert!(written.is_empty(), "{context}: wrote {written:?}");
        }
    }
}

impl Drop for Case {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

struct Run {
    code: Option<i32>,
    stderr: String,
    hung: bool,
}

/// `mcstereo args` under `ulimit -v limit_kib`, stdin empty, output to files in `dir`
/// (no pipe to fill up), killed after [`HANG`].
fn run_limited(args: &[&str], backtrace: bool, dir: &Path, limit_kib: u64) -> Run {
    let (stdout, stderr) = (dir.join("stdout.txt"), dir.join("stderr.txt"));
    let mut command = Command::new("sh");
    command
        .arg("-c")
        .arg(format!("ulimit -v {limit_kib} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_mcstereo"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(File::create(&stdout).unwrap())
        .stderr(File::create(&stderr).unwrap());
    if backtrace {
        command.env("RUST_BACKTRACE", "1");
    } else {
        command.env_remove("RUST_BACKTRACE");
    }
    let mut child = command.spawn().expect("start sh");
    let start = Instant::now();
    let (status, hung) = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break (Some(status), false);
        }
        if start.elapsed() > HANG {
            // `exec` made the child mcstereo itself: this kills the binary.
            let _ = child.kill();
            let _ = child.wait();
            break (None, true);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Run {
        code: status.and_then(|s| s.code()),
        stderr: String::from_utf8_lossy(&std::fs::read(&stderr).unwrap()).into_owned(),
        hung,
    }
}

// ---------------------------------------------------------------------------
// Inputs: the real weights and pair, and crafted files
// ---------------------------------------------------------------------------

fn checkpoint() -> String {
    s(&fixture_path("case-a", "checkpoint.pth")).to_owned()
}

fn left_png() -> String {
    s(&fixture_path("case-b", "left.png")).to_owned()
}

fn right_png() -> String {
    s(&fixture_path("case-b", "right.png")).to_owned()
}

/// `infer` of the case-b pair with `weights` into `out/d.npy`, `extra` appended.
fn infer_args<'a>(weights: &'a str, left: &'a str, right: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "infer",
        "--weights",
        weights,
        "--left",
        left,
        "--right",
        right,
        "--iters",
        "1",
        "--output",
        out,
    ]
}

/// A model folder (config.json + model.safetensors) converted once from the
/// real checkpoint; cases hard-link its weights next to their own config.
fn model_folder() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("hostile-{}", std::process::id()))
            .join("model");
        let _ = std::fs::remove_dir_all(&dir);
        let pth = fixture_path("case-a", "checkpoint.pth");
        mcstereo::checkpoint::convert::convert(&pth, &dir, &Config::default())
            .unwrap_or_else(|e| panic!("convert must accept the real checkpoint: {e}"));
        dir
    })
}

/// `case/model/` with the real weights; its config.json is left to the caller.
fn folder_without_config(case: &Case) -> PathBuf {
    let folder = case.path("model");
    std::fs::create_dir_all(&folder).unwrap();
    let weights = model_folder().join(WEIGHTS_FILE);
    if std::fs::hard_link(&weights, folder.join(WEIGHTS_FILE)).is_err() {
        std::fs::copy(&weights, folder.join(WEIGHTS_FILE)).unwrap();
    }
    folder
}

/// The default config.json with `key` set to the raw JSON `value`.
fn config_with(key: &str, value: &str) -> String {
    let mut json = serde_json::to_value(Config::default()).unwrap();
    json[key] = serde_json::from_str(value).unwrap();
    serde_json::to_string_pretty(&json).unwrap()
}

/// Runs the case-b pair through a model folder whose config.json is `config`
/// (written by `make`), expecting a refusal naming config.json.
fn assert_config_refused(tag: &str, make: impl FnOnce(&Path)) {
    let case = Case::new(tag);
    let folder = folder_without_config(&case);
    let config = folder.join(CONFIG_FILE);
    make(&config);
    let (weights, left, right, out) = (s(&folder), left_png(), right_png(), case.out("d.npy"));
    case.assert_refused(&infer_args(weights, &left, &right, &out), s(&config));
}

/// A `.pth` whose state dict is `{"module.w": <value pickled by body>}`.
fn write_pth_with_value(path: &Path, body: impl FnOnce(&mut Pickle)) {
    let mut p = Pickle::new();
    p.op(b'}').unicode("module.w");
    body(&mut p);
    p.op(b's');
    write_pth(path, &p.finish(), &[0; 24]);
}

/// Runs the case-b pair with `weights`, expecting a refusal naming it.
fn assert_weights_refused(case: &Case, weights: &Path, names: &str) {
    let (left, right, out) = (left_png(), right_png(), case.out("d.npy"));
    case.assert_refused(&infer_args(s(weights), &left, &right, &out), names);
}

/// zlib data of `len` zero bytes, deflated by hand (one fixed-Huffman block of
/// 258-byte matches at distance 1: 13 bits per 258 bytes) so that a gigabyte
/// costs 6 MB and no buffer of its size.
fn zlib_zeros(len: u64) -> Vec<u8> {
    struct Bits {
        out: Vec<u8>,
        acc: u64,
        n: u32,
    }
    impl Bits {
        fn push(&mut self, value: u64, n: u32) {
            self.acc |= value << self.n;
            self.n += n;
            while self.n >= 8 {
                self.out.push(self.acc as u8);
                self.acc >>= 8;
                self.n -= 8;
            }
        }
        /// A Huffman code goes most significant bit first.
        fn code(&mut self, code: u64, n: u32) {
            self.push(code.reverse_bits() >> (64 - n), n);
        }
    }
    const LITERAL_ZERO: (u64, u32) = (0b0011_0000, 8);
    const LENGTH_258: (u64, u32) = (0b1100_0101, 8);
    const DISTANCE_1: (u64, u32) = (0, 5);
    const END_OF_BLOCK: (u64, u32) = (0, 7);
    let mut bits = Bits {
        out: vec![0x78, 0x01],
        acc: 0,
        n: 0,
    };
    bits.push(0b011, 3); // final block, fixed Huffman codes
    let mut left = len;
    if left > 0 {
        bits.code(LITERAL_ZERO.0, LITERAL_ZERO.1);
        left -= 1;
    }
    while left >= 258 {
        bits.code(LENGTH_258.0, LENGTH_258.1);
        bits.code(DISTANCE_1.0, DISTANCE_1.1);
        left -= 258;
    }
    for _ in 0..left {
        bits.code(LITERAL_ZERO.0, LITERAL_ZERO.1);
    }
    bits.code(END_OF_BLOCK.0, END_OF_BLOCK.1);
    bits.push(0, 7); // to a byte boundary
    let mut out = bits.out;
    let adler = ((len % 65521) << 16) | 1; // a = 1 + sum of bytes, b = sum of a's
    out.extend((adler as u32).to_be_bytes());
    out
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut body = kind.to_vec();
    body.extend(data);
    let mut chunk = (data.len() as u32).to_be_bytes().to_vec();
    chunk.extend(&body);
    chunk.extend(crc32(&body).to_be_bytes());
    chunk
}

/// An 8-bit PNG (`color` 0 = gray, 2 = RGB) of all-zero pixels, with `extra`
/// chunks before its image data.
fn zero_png(width: u32, height: u32, color: u8, extra: &[Vec<u8>]) -> Vec<u8> {
    let channels = if color == 2 { 3 } else { 1 };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, color, 0, 0, 0]);
    let raw = u64::from(height) * (1 + u64::from(width) * channels);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(png_chunk(b"IHDR", &ihdr));
    for chunk in extra {
        png.extend(chunk);
    }
    png.extend(png_chunk(b"IDAT", &zlib_zeros(raw)));
    png.extend(png_chunk(b"IEND", &[]));
    png
}

// ---------------------------------------------------------------------------
// The harness itself
// ---------------------------------------------------------------------------

#[test]
fn a_good_pair_runs_within_the_limits() {
    // Without this, a case could "pass" only because the limit is too little
    // for any run at all.
    for limit in [ADDRESS_SPACE_KIB, TIGHT_ADDRESS_SPACE_KIB] {
        let case = Case::new(&format!("control-{limit}"));
        let (weights, left, right) = (checkpoint(), left_png(), right_png());
        let out = case.out("d.npy");
        let run = run_limited(
            &infer_args(&weights, &left, &right, &out),
            false,
            &case.dir,
            limit,
        );
        assert_eq!(
            run.code,
            Some(0),
            "under {limit} KiB, stderr:\n{}",
            run.stderr
        );
        assert!(Path::new(&out).is_file());
    }
}

#[test]
fn hand_deflated_zeros_are_what_a_decoder_reads() {
    // The bombs below are only bombs if the data is valid: a decoder must
    // read back exactly `len` zeros. Checked on a small size with the image
    // crate's PNG decoder.
    let png = zero_png(300, 7, 2, &[]);
    let image = image::load_from_memory(&png).expect("a valid PNG");
    assert_eq!((image.width(), image.height()), (300, 7));
    assert!(image.to_rgb8().iter().all(|&b| b == 0));
}

// ---------------------------------------------------------------------------
// Checkpoints
// ---------------------------------------------------------------------------

#[test]
fn pickle_memo_bomb() {
    // Billion laughs: each level is a list of 16 references to the memoised
    // list of the level below (BINGET / LONG_BINGET), 8 levels deep: 16^8
    // leaves if copied instead of shared, from a 1 KB file.
    let case = Case::new("memo-bomb");
    let pth = case.path("bomb.pth");
    write_pth_with_value(&pth, |p| {
        p.op(b']').unicode("laugh").op(b'a');
        p.op(b'q').bytes(&[0]); // BINPUT 0
        for level in 1..=8u8 {
            p.op(b']').op(b'(');
            for i in 0..16 {
                if i % 2 == 0 {
                    p.op(b'h').bytes(&[level - 1]); // BINGET
                } else {
                    p.op(b'j').bytes(&u32::from(level - 1).to_le_bytes()); // LONG_BINGET
                }
            }
            p.op(b'e'); // APPENDS
            p.op(b'q').bytes(&[level]);
        }
    });
    assert!(std::fs::metadata(&pth).unwrap().len() < 1500);
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn pickle_nested_200000_deep() {
    let case = Case::new("deep");
    let pth = case.path("deep.pth");
    const DEPTH: usize = 200_000;
    write_pth_with_value(&pth, |p| {
        for _ in 0..DEPTH {
            p.op(b']');
        }
        for _ in 1..DEPTH {
            p.op(b'a'); // APPEND: each list into the one below it
        }
    });
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn pickle_string_longer_than_the_file() {
    // Found by the pth_pickle fuzz target: BINUNICODE says 4 GB follow, and
    // candle's reader allocates them before reading a byte.
    let case = Case::new("long-string");
    let pth = case.path("long-string.pth");
    write_pth_with_value(&pth, |p| {
        p.op(b'X')
            .bytes(&0xff00_0003u32.to_le_bytes())
            .bytes(b"abc");
    });
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn storage_tuple_shorter_than_torch_writes() {
    let case = Case::new("short-storage");
    let pth = case.path("short.pth");
    let pickle = common::pickle::crafted_pickle(&Crafted {
        persistent_len: 3,
        ..Crafted::default()
    });
    write_pth(&pth, &pickle, &[0; 24]);
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn absurd_stride() {
    let case = Case::new("stride");
    let pth = case.path("stride.pth");
    let pickle = common::pickle::crafted_pickle(&Crafted {
        stride: &[1_000_000_000_000, 1],
        ..Crafted::default()
    });
    write_pth(&pth, &pickle, &[0; 24]);
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn negative_dimension() {
    let case = Case::new("negative");
    let pth = case.path("negative.pth");
    let pickle = common::pickle::crafted_pickle(&Crafted {
        shape: &[2, -3],
        ..Crafted::default()
    });
    write_pth(&pth, &pickle, &[0; 24]);
    assert_weights_refused(&case, &pth, s(&pth));
}

#[test]
fn sparse_2_gb_safetensors_with_a_garbage_header() {
    let case = Case::new("sparse");
    let path = case.path("sparse.safetensors");
    let mut file = File::create(&path).unwrap();
    file.write_all(&64u64.to_le_bytes()).unwrap();
    file.write_all(&[b'#'; 64]).unwrap();
    file.set_len(2 << 30).unwrap();
    drop(file);
    assert_weights_refused(&case, &path, s(&path));
}

// ---------------------------------------------------------------------------
// Images
// ---------------------------------------------------------------------------

#[test]
fn png_decompression_bomb() {
    // 1 Gpixel of gray: under the 1 GiB decoded-bytes guard, 12.9 GB as RGB f32.
    let case = Case::new("png-bomb");
    let bomb = case.path("bomb.png");
    std::fs::write(&bomb, zero_png(32768, 32767, 0, &[])).unwrap();
    let (right, out) = (right_png(), case.out("d.npy"));
    let weights = checkpoint();
    case.assert_refused(&infer_args(&weights, s(&bomb), &right, &out), s(&bomb));
}

#[test]
fn two_large_pngs_beyond_max_pixels() {
    // Decoded, the pair takes 1.8 GB, which still fits 2 GiB: only under the
    // tight limit does the test tell sizing before decoding from after.
    let case = Case::new("max-pixels").with_limit_kib(TIGHT_ADDRESS_SPACE_KIB);
    let (left, right) = (case.path("a.png"), case.path("b.png"));
    let png = zero_png(8192, 8192, 0, &[]);
    std::fs::write(&left, &png).unwrap();
    std::fs::write(&right, &png).unwrap();
    let (weights, out) = (checkpoint(), case.out("d.npy"));
    let mut args = infer_args(&weights, s(&left), s(&right), &out);
    args.extend(["--max-pixels", "1000"]);
    case.assert_refused(&args, s(&left));
}

#[test]
fn png_with_a_1_gb_icc_profile() {
    let case = Case::new("iccp");
    let png = case.path("icc.png");
    let mut iccp = b"bomb\0\0".to_vec(); // profile name, compression method 0
    iccp.extend(zlib_zeros(1 << 30));
    std::fs::write(&png, zero_png(160, 96, 2, &[png_chunk(b"iCCP", &iccp)])).unwrap();
    let (weights, right, out) = (checkpoint(), right_png(), case.out("d.npy"));
    case.assert_refused(&infer_args(&weights, s(&png), &right, &out), s(&png));
}

#[test]
fn jpeg_cut_to_a_third() {
    let case = Case::new("jpeg");
    let (whole, cut) = (case.path("whole.jpg"), case.path("cut.jpg"));
    let (w, h) = (160u32, 96u32);
    let pixels: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [
                (x * 255 / w) as u8,
                (y * 255 / h) as u8,
                ((x ^ y) & 255) as u8,
            ]
        })
        .collect();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(&pixels, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    std::fs::write(&whole, &jpeg).unwrap();
    std::fs::write(&cut, &jpeg[..jpeg.len() / 3]).unwrap();
    let (weights, out) = (checkpoint(), case.out("d.npy"));
    case.assert_refused(&infer_args(&weights, s(&cut), s(&whole), &out), s(&cut));
}

#[test]
fn fifo_as_left_image() {
    let case = Case::new("fifo");
    let fifo = case.path("left.png");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success(), "mkfifo {}", fifo.display());
    let (weights, right, out) = (checkpoint(), right_png(), case.out("d.npy"));
    case.assert_refused(&infer_args(&weights, s(&fifo), &right, &out), s(&fifo));
}

// ---------------------------------------------------------------------------
// config.json
// ---------------------------------------------------------------------------

#[test]
fn config_max_disp_u64_max() {
    assert_config_refused("max-disp-max", |c| {
        std::fs::write(c, config_with("max_disp", "18446744073709551615")).unwrap()
    });
}

#[test]
fn config_max_disp_10_to_12() {
    assert_config_refused("max-disp-1e12", |c| {
        std::fs::write(c, config_with("max_disp", "1000000000000")).unwrap()
    });
}

#[test]
fn config_backbone_depth_10_to_9() {
    assert_config_refused("depths", |c| {
        std::fs::write(c, config_with("backbone_depths", "[1000000000, 3]")).unwrap()
    });
}

#[test]
fn config_json_is_a_folder() {
    assert_config_refused("config-folder", |c| std::fs::create_dir(c).unwrap());
}

#[test]
fn config_json_links_to_dev_zero() {
    assert_config_refused("config-zero", |c| {
        std::os::unix::fs::symlink("/dev/zero", c).unwrap()
    });
}

// ---------------------------------------------------------------------------
// Lists and options
// ---------------------------------------------------------------------------

#[test]
fn pairs_list_is_dev_zero() {
    let case = Case::new("pairs-zero");
    let (weights, out) = (checkpoint(), case.out(""));
    let args = [
        "infer",
        "--weights",
        &weights,
        "--pairs",
        "/dev/zero",
        "--output-dir",
        &out,
    ];
    case.assert_refused(&args, "/dev/zero");
}

#[test]
fn merge_file_is_dev_zero() {
    let case = Case::new("merge-zero");
    case.assert_refused(&["eval", "--merge", "/dev/zero"], "/dev/zero");
}

#[test]
fn threads_100000() {
    let case = Case::new("threads");
    let (weights, left, right, out) = (checkpoint(), left_png(), right_png(), case.out("d.npy"));
    let mut args = infer_args(&weights, &left, &right, &out);
    args.extend(["--threads", "100000"]);
    case.assert_refused(&args, "--threads");
}
