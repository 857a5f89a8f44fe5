//! Issue 38: `infer --bag`. The bags read are written by the Python `mcap`
//! and `mcap-ros2-support` writers (tests/bag/make_bag.py); the bags written
//! are read back by the Python `mcap` reader and by `rosbags`, which must
//! agree field for field (tests/bag/read_bag.py), and compared here with
//! `infer` on the same frames. `MCSTEREO_BAG_PYTHON` is a Python with mcap,
//! mcap-ros2-support, rosbags and numpy (`.ci/bag` makes one): without it
//! every test here fails.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::bin::{assert_ok, mcstereo, s, scratch};
use common::fixture_path;
use mcstereo::io::read_npy_f32;
use mcstereo::testing::TempDir;
use serde_json::Value;

const LEFT: &str = "/stereo/left/image_raw";
const RIGHT: &str = "/stereo/right/image_raw";
/// make_bag.py's rig: f = 120 px, baseline 0.1 m, principal point at the centre.
const FOCAL: f64 = 120.0;
const BASELINE: f64 = 0.1;

fn python() -> PathBuf {
    let python = std::env::var_os("MCSTEREO_BAG_PYTHON").unwrap_or_else(|| {
        panic!("MCSTEREO_BAG_PYTHON is not set: run .ci/bag, or point it at a Python with mcap, mcap-ros2-support, rosbags and numpy")
    });
    PathBuf::from(python)
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/bag")
        .join(name)
}

fn run_python(args: &[&str]) {
    let out = Command::new(python())
        .args(args)
        .output()
        .expect("run the bag Python");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Writes `dir/in.mcap` from case-b's pair with make_bag.py `options`.
fn make_bag(dir: &Path, options: &[&str]) -> PathBuf {
    let bag = dir.join("in.mcap");
    let (l, r) = (
        fixture_path("case-b", "image_left.npy"),
        fixture_path("case-b", "image_right.npy"),
    );
    let mut args = vec![s(&script("make_bag.py")).to_owned(), s(&bag).to_owned()];
    args.extend([s(&l).to_owned(), s(&r).to_owned()]);
    args.extend(options.iter().map(|o| o.to_string()));
    run_python(&args.iter().map(String::as_str).collect::<Vec<_>>());
    bag
}

/// The messages of `bag` as read_bag.py gives them, with the folder of their arrays.
fn read_bag(bag: &Path) -> (Value, PathBuf) {
    let out = bag.with_extension("read");
    run_python(&[s(&script("read_bag.py")), s(bag), s(&out)]);
    let text = std::fs::read_to_string(out.join("bag.json")).unwrap();
    (serde_json::from_str(&text).unwrap(), out)
}

fn infer_bag(bag: &Path, out: &Path, extra: &[&str]) -> Output {
    let weights = fixture_path("case-a", "checkpoint.pth");
    let mut args = vec![
        "infer",
        "--weights",
        s(&weights),
        "--iters",
        "2",
        "--bag",
        s(bag),
    ];
    args.extend([
        "--left-topic",
        LEFT,
        "--right-topic",
        RIGHT,
        "--output",
        s(out),
    ]);
    args.extend(extra);
    mcstereo(&args)
}

/// `infer` on case-b's PNG pair (the frames of every bag here).
fn reference_disparity(dir: &Path) -> Vec<f32> {
    let weights = fixture_path("case-a", "checkpoint.pth");
    let out = dir.join("reference.npy");
    assert_ok(&common::bin::infer_case_b(&weights, &out, "2", &[]));
    read_npy_f32(&out).unwrap().1
}

fn messages<'a>(bag: &'a Value, topic: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    bag["messages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(move |m| m["topic"] == topic)
}

fn array(dir: &Path, message: &Value) -> Vec<f32> {
    read_npy_f32(dir.join(message["array"].as_str().unwrap()))
        .unwrap()
        .1
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Frames 0 and 2 pair (frame 1 has no right image); each pair gives the
/// disparity of `infer` on the same frames, and depth and points from it in
/// metres, with the left image's stamp and frame.
#[test]
fn a_python_bag_gives_what_infer_gives_on_its_frames() {
    let dir = scratch("bag-e2e");
    let bag = make_bag(&dir, &["--frames", "3", "--drop-right", "1"]);
    let out = dir.join("out.mcap");
    let run = infer_bag(&bag, &out, &["--bag-confidence", "--copy-input"]);
    assert_ok(&run);
    let err = stderr(&run);
    assert!(
        err.contains("2 pairs written")
            && err.contains("1 frames dropped unpaired (1 without a partner"),
        "{err}"
    );
    let (written, arrays) = read_bag(&out);
    let expected = reference_disparity(&dir);
    let disparities: Vec<&Value> = messages(&written, "/mcstereo/disparity").collect();
    assert_eq!(disparities.len(), 2);
    for (message, frame) in disparities.iter().zip([0u64, 2]) {
        let stamp = 1_700_000_000_000_000_000 + frame * 100_000_000;
        assert_eq!(
            message["log_time"],
            stamp + 1_000_000,
            "the left image's log time"
        );
        let fields = &message["fields"];
        assert_eq!(fields["header"]["stamp"]["nanosec"], frame * 100_000_000);
        assert_eq!(fields["header"]["frame_id"], "cam_left");
        assert_eq!(fields["image"]["encoding"], "32FC1");
        assert_eq!(fields["f"].as_f64(), Some(FOCAL));
        assert_eq!(fields["t"].as_f64(), Some(BASELINE as f32 as f64));
        let d = array(&arrays, message);
        assert_eq!(d, expected, "the disparity of `infer` on the same frames");
        let max = d.iter().cloned().fold(f32::MIN, f32::max);
        assert_eq!(fields["max_disparity"].as_f64(), Some(max as f64));
    }
    for (depth, cloud) in
        messages(&written, "/mcstereo/depth").zip(messages(&written, "/mcstereo/points"))
    {
        assert_eq!(depth["fields"]["encoding"], "32FC1");
        let (z, points) = (array(&arrays, depth), array(&arrays, cloud));
        for (i, &d) in expected.iter().enumerate() {
            let want = (d > 0.0).then(|| (FOCAL * BASELINE / d as f64) as f32);
            let got = (!z[i].is_nan()).then_some(z[i]);
            assert_eq!(got, want, "depth in metres at pixel {i}, disparity {d}");
            let (u, v) = ((i % 160) as f64, (i / 160) as f64);
            if let Some(z) = want {
                let x = ((u - 80.0) * z as f64 / FOCAL) as f32;
                let y = ((v - 48.0) * z as f64 / FOCAL) as f32;
                assert_eq!(&points[4 * i..4 * i + 3], &[x, y, z], "point {i}");
            }
        }
        assert_eq!(cloud["fields"]["is_dense"], false);
        assert_eq!(cloud["fields"]["point_step"], 16);
    }
    let info = messages(&written, "/mcstereo/camera_info").next().unwrap();
    let p: Vec<f64> = info["fields"]["p"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(
        p,
        [FOCAL, 0.0, 80.0, 0.0, 0.0, FOCAL, 48.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    );
    let confidence: Vec<&Value> = messages(&written, "/mcstereo/confidence").collect();
    assert_eq!(confidence.len(), 2);
    assert!(array(&arrays, confidence[0])
        .iter()
        .all(|c| (0.0..=1.0).contains(c)));
    // --copy-input: every input message, the unpaired one too.
    assert_eq!(messages(&written, LEFT).count(), 3);
    assert_eq!(messages(&written, RIGHT).count(), 2);
    assert_eq!(messages(&written, "/stereo/left/camera_info").count(), 3);
    let channels = &written["channels"];
    assert_eq!(
        channels["/mcstereo/disparity"],
        "stereo_msgs/msg/DisparityImage"
    );
    assert_eq!(channels["/mcstereo/points"], "sensor_msgs/msg/PointCloud2");
    assert_eq!(written["message_count"], 2 * 5 + 3 + 2 + 6);
}

/// PNG CompressedImage right images 3 ms off their left ones: paired with
/// --max-skew 5, not without (then every frame is dropped, and the exit is 0).
#[test]
fn compressed_images_pair_within_the_skew() {
    let dir = scratch("bag-skew");
    let png = fixture_path("case-b", "right.png");
    let bag = make_bag(
        &dir,
        &[
            "--frames",
            "2",
            "--compressed",
            "--png-right",
            s(&png),
            "--skew-ns",
            "3000000",
        ],
    );
    let exact = infer_bag(&bag, &dir.join("exact.mcap"), &[]);
    assert_ok(&exact);
    assert!(
        stderr(&exact).contains("0 pairs written"),
        "{}",
        stderr(&exact)
    );
    assert!(
        stderr(&exact).contains("4 frames dropped unpaired"),
        "{}",
        stderr(&exact)
    );
    let out = dir.join("skew.mcap");
    let run = infer_bag(&bag, &out, &["--max-skew", "5", "--every", "2"]);
    assert_ok(&run);
    assert!(
        stderr(&run).contains("1 pairs written")
            && stderr(&run).contains("1 pairs left out by --every"),
        "{}",
        stderr(&run)
    );
    let (written, arrays) = read_bag(&out);
    let d = messages(&written, "/mcstereo/disparity").next().unwrap();
    assert_eq!(array(&arrays, d), reference_disparity(&dir));
}

/// A fault: exit 1, the last line names the topic and the log time, and the
/// output is a whole MCAP (summary, index) of `pairs` pairs.
fn assert_fault(out: &Output, bag: &Path, pairs: usize, needle: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let last = err.lines().last().unwrap();
    assert!(
        last.starts_with("error: ") && last.contains(needle),
        "want {needle:?} in {last}"
    );
    assert!(
        last.contains("topic /stereo/") && last.contains("at log time 1700000000."),
        "{last}"
    );
    let (written, _) = read_bag(bag);
    assert_eq!(
        messages(&written, "/mcstereo/disparity").count(),
        pairs,
        "{err}"
    );
    assert!(
        written["chunks"].as_u64().unwrap() >= 1,
        "an indexed output"
    );
}

/// A 4-frame bag, each message its own uncompressed chunk, its bytes
/// changed by `damage`, and the output to write.
fn damaged_bag(tag: &str, damage: impl FnOnce(&mut Vec<u8>)) -> (TempDir, PathBuf, PathBuf) {
    let dir = scratch(tag);
    let options = [
        "--frames",
        "4",
        "--compression",
        "none",
        "--chunk-size",
        "1",
    ];
    let bag = make_bag(&dir, &options);
    let mut bytes = std::fs::read(&bag).unwrap();
    damage(&mut bytes);
    std::fs::write(&bag, &bytes).unwrap();
    let out = dir.join("out.mcap");
    (dir, bag, out)
}

#[test]
fn a_truncated_bag_keeps_the_pairs_before_the_cut() {
    let (_dir, bag, out) = damaged_bag("bag-truncated", |b| b.truncate(b.len() * 6 / 10));
    assert_fault(&infer_bag(&bag, &out, &[]), &out, 2, "truncated");
}

#[test]
fn a_chunk_with_a_bad_crc_gives_none_of_its_messages() {
    // Inside the pixels of frame 3's left image: frames 0 to 2 pair, and
    // the fault comes after frame 3's camera_info.
    let (_dir, bag, out) = damaged_bag("bag-crc", |b| {
        let at = b.len() * 75 / 100;
        b[at] ^= 0x55;
    });
    let needle =
        "after topic /stereo/right/camera_info at log time 1700000000.300000000: Chunk CRC failed";
    assert_fault(&infer_bag(&bag, &out, &[]), &out, 3, needle);
}

/// The run on a bag made with `options`, whose fault `needle` comes after `pairs` pairs.
fn assert_bag_fault(tag: &str, options: &[&str], pairs: usize, needle: &str) {
    let dir = scratch(tag);
    let bag = make_bag(&dir, options);
    let out = dir.join("out.mcap");
    assert_fault(&infer_bag(&bag, &out, &[]), &out, pairs, needle);
}

#[test]
fn a_schema_that_does_not_parse_is_a_fault() {
    let options = ["--frames", "3", "--bad-schema-at", "2"];
    assert_bag_fault("bag-schema", &options, 2, "schema does not parse");
}

#[test]
fn a_message_shorter_than_declared_is_a_fault() {
    let options = ["--frames", "3", "--short-at", "1"];
    assert_bag_fault("bag-short", &options, 1, "shorter than declared");
}

#[test]
fn a_topic_of_another_type_is_refused_by_name() {
    let dir = scratch("bag-type");
    let bag = make_bag(&dir, &["--frames", "1"]);
    let weights = fixture_path("case-a", "checkpoint.pth");
    let out = dir.join("out.mcap");
    let run = mcstereo(&[
        "infer",
        "--weights",
        s(&weights),
        "--bag",
        s(&bag),
        "--left-topic",
        "/stereo/left/camera_info",
        "--right-topic",
        RIGHT,
        "--output",
        s(&out),
    ]);
    let last = stderr(&run).lines().last().unwrap_or_default().to_owned();
    assert_eq!(run.status.code(), Some(1));
    assert!(
        last.contains("topic /stereo/left/camera_info")
            && last.contains("sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image"),
        "{last}"
    );
    let missing = infer_bag(&bag, &out, &["--left-info-topic", "/nowhere"]);
    let err = stderr(&missing);
    assert!(
        err.contains("no topic /nowhere") && err.contains("/stereo/left/image_raw"),
        "{err}"
    );
}

#[test]
fn sigint_and_sigterm_leave_an_indexed_bag_of_the_pairs_done() {
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let dir = scratch(&format!("bag-{signal}"));
        let bag = make_bag(&dir, &["--frames", "40"]);
        let weights = fixture_path("case-a", "checkpoint.pth");
        let out = dir.join("out.mcap");
        let child = Command::new(env!("CARGO_BIN_EXE_mcstereo"))
            .args([
                "infer",
                "--weights",
                s(&weights),
                "--iters",
                "8",
                "--bag",
                s(&bag),
            ])
            .args([
                "--left-topic",
                LEFT,
                "--right-topic",
                RIGHT,
                "--output",
                s(&out),
            ])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The temporary output appears once the model is loaded; then some pairs run.
        let started = Instant::now();
        while !std::fs::read_dir(&dir).unwrap().any(|e| {
            e.unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".out.mcap.")
        }) {
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "no output started"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(1500));
        let kill = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status();
        assert!(kill.unwrap().success());
        let run = child.wait_with_output().unwrap();
        let err = stderr(&run);
        assert_eq!(run.status.code(), Some(code), "{err}");
        assert!(
            err.contains("interrupted: the output holds the pairs done"),
            "{err}"
        );
        let written: usize = err
            .split(" pairs written")
            .next()
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(written < 40, "the run was cut: {err}");
        let (bag_read, _) = read_bag(&out);
        assert_eq!(messages(&bag_read, "/mcstereo/disparity").count(), written);
    }
}

/// A ROS `camera_info` file (as `camera_calibration` writes it) of
/// make_bag.py's raw camera: k1 = 0.05, identity R, P with `tx`.
fn camera_info_yaml(path: &Path, tx: f64) {
    let text = format!(
        "image_width: 160\nimage_height: 96\ncamera_name: cam\n\
         camera_matrix:\n  rows: 3\n  cols: 3\n  data: [120, 0, 80, 0, 120, 48, 0, 0, 1]\n\
         distortion_model: plumb_bob\n\
         distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.05, 0, 0, 0, 0]\n\
         rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n\
         projection_matrix:\n  rows: 3\n  cols: 4\n  data: [120, 0, 80, {tx}, 0, 120, 48, 0, 0, 0, 1, 0]\n"
    );
    std::fs::write(path, text).unwrap();
}

/// Raw (distorted) images with their camera_info: the bag's disparity and
/// depth are `infer --rectify`'s on the same frames with the same
/// calibration given as ROS camera_info files.
#[test]
fn raw_images_are_rectified_by_their_camera_info() {
    use mcstereo::geometry::{Rectifier, Rig};
    let dir = scratch("bag-raw");
    let bag = make_bag(&dir, &["--frames", "1", "--info", "raw"]);
    let out = dir.join("out.mcap");
    assert_ok(&infer_bag(&bag, &out, &[]));
    let (left_yaml, right_yaml) = (dir.join("left.yaml"), dir.join("right.yaml"));
    camera_info_yaml(&left_yaml, 0.0);
    camera_info_yaml(&right_yaml, -FOCAL * BASELINE);
    let rig = Rig::read(&left_yaml, Some(&right_yaml)).unwrap();
    let raw = |side: &str| fixture_path("case-b", &format!("{side}.png"));
    let load = |side: &str| mcstereo::io::load_image(raw(side)).unwrap();
    let rectifier = Rectifier::new(&rig, load("left").size, 0.0).unwrap();
    let (left, _) = rectifier.rectify(&load("left"), &load("right")).unwrap();
    assert_ne!(left, load("left"), "the distortion changes the image");
    // The same raw frames through `infer --rectify` with the same camera_info
    // as ROS's YAML files.
    let (reference, reference_depth) = (dir.join("reference.npy"), dir.join("depth.npy"));
    let weights = fixture_path("case-a", "checkpoint.pth");
    let (left_raw, right_raw) = (raw("left"), raw("right"));
    assert_ok(&mcstereo(&[
        "infer",
        "--weights",
        s(&weights),
        "--iters",
        "2",
        "--calib",
        s(&left_yaml),
        "--calib-right",
        s(&right_yaml),
        "--rectify",
        "--left",
        s(&left_raw),
        "--right",
        s(&right_raw),
        "--output",
        s(&reference),
        "--depth",
        s(&reference_depth),
    ]));
    let (written, arrays) = read_bag(&out);
    let disparity = messages(&written, "/mcstereo/disparity").next().unwrap();
    assert_eq!(
        array(&arrays, disparity),
        read_npy_f32(&reference).unwrap().1
    );
    // Depth in metres (ROS's unit): infer's where it is finite, NaN where
    // infer writes inf (REP 118).
    let depth = messages(&written, "/mcstereo/depth").next().unwrap();
    let expected = read_npy_f32(&reference_depth).unwrap().1;
    let got = array(&arrays, depth);
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(&expected) {
        assert!(
            if e.is_finite() { g == e } else { g.is_nan() },
            "bag depth {g}, infer --rectify depth {e}"
        );
    }
    let focal = rectifier.calibration().focal;
    assert_eq!(disparity["fields"]["f"].as_f64(), Some(focal as f32 as f64));
    let info = messages(&written, "/mcstereo/camera_info").next().unwrap();
    assert_eq!(info["fields"]["p"][0].as_f64(), Some(focal));
    assert_eq!(
        info["fields"]["d"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| d.as_f64() != Some(0.0))
            .count(),
        0
    );
}

/// Images logged from 1700000000.1 s to 1700000000.2 s: frame 1's (logged
/// 1 and 2 ms after its stamp).
#[test]
fn start_and_end_take_bag_times() {
    let dir = scratch("bag-times");
    let bag = make_bag(&dir, &["--frames", "3"]);
    let out = dir.join("out.mcap");
    let range = ["--start", "1700000000.1", "--end", "1700000000.2"];
    assert_ok(&infer_bag(&bag, &out, &range));
    let (written, _) = read_bag(&out);
    let stamps: Vec<&Value> = messages(&written, "/mcstereo/disparity")
        .map(|m| &m["fields"]["header"]["stamp"]["nanosec"])
        .collect();
    assert_eq!(stamps, [100_000_000]);
    let bad = infer_bag(&bag, &out, &["--start", "1.5e9"]);
    common::bin::assert_usage_error(&bad, "is not a bag time in seconds");
}
