//! Checkpoints that say what they hold: NaN and
//! infinite weights refused by name, a zip that two readers would read apart
//! refused, shared and deflated storages read as torch reads them, `convert`
//! all-or-nothing and never over its input, and messages that name the file
//! in one short line. Every checkpoint is crafted here, from the parity
//! checkpoint's tensors or from scratch.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::bin::{assert_clean_failure, assert_ok, mcstereo, s};
use common::pickle::{crafted_dict, write_pth, write_stored_zip, write_zip, Crafted};
use mcstereo::candle::{DType, Device, Tensor};
use mcstereo::checkpoint::convert::convert;
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::checkpoint::weights::{expected_tensors, read_state_dict, StateDict};
use mcstereo::testing::{Rng, TempDir};
use mcstereo::{Config, Error, MCStereo};
use zip::CompressionMethod;

/// A scratch folder under the target dir (the crafted checkpoints are ~100 MB).
fn scratch(tag: &str) -> TempDir {
    TempDir::new_in(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        &format!("ckpt-{tag}"),
    )
}

fn parity_checkpoint() -> PathBuf {
    common::fixture_path("case-a", "checkpoint.pth")
}

/// The parity checkpoint's tensors (keys without `module.`), read once.
fn real_state_dict() -> &'static StateDict {
    static SD: OnceLock<StateDict> = OnceLock::new();
    SD.get_or_init(|| read_state_dict(&parity_checkpoint(), &Device::Cpu).unwrap())
}

/// `tensor` with `values` written at the first flat positions.
fn with_values(tensor: &Tensor, values: &[f32]) -> Tensor {
    let mut flat = tensor.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    flat[..values.len()].copy_from_slice(values);
    Tensor::from_vec(flat, tensor.dims(), &Device::Cpu).unwrap()
}

/// The real tensors with `changes` applied, saved as `dir/name`.
fn crafted_safetensors(dir: &Path, name: &str, changes: &[(&str, &[f32])]) -> PathBuf {
    let mut sd = real_state_dict().clone();
    for (key, values) in changes {
        let t = with_values(&sd[*key], values);
        sd.insert(key.to_string(), t);
    }
    let path = dir.join(name);
    mcstereo::candle::safetensors::save(&sd, &path).unwrap();
    path
}

fn weights_error<T>(result: mcstereo::Result<T>, path: &Path) -> String {
    match result {
        Ok(_) => panic!("{} should be refused", path.display()),
        Err(e @ Error::Weights { .. }) => {
            let text = e.to_string();
            assert!(text.contains(&path.display().to_string()), "{text}");
            assert!(!text.contains('\n'), "one line: {text}");
            text
        }
        Err(e) => panic!("want a weights error, got {e:?}"),
    }
}

/// The one-line error of reading `path`, which must be refused.
fn read_refused(path: &Path) -> String {
    weights_error(read_state_dict(path, &Device::Cpu), path)
}

const STEM: &str = "fnet.backbone.stem_0.weight";

fn stem_len() -> usize {
    real_state_dict()[STEM].elem_count()
}

// ---------------------------------------------------------------------------
// 3: non-finite weights
// ---------------------------------------------------------------------------

#[test]
fn one_nan_weight_is_refused_naming_the_tensor_and_the_count() {
    let dir = scratch("nan");
    let path = crafted_safetensors(&dir, "nan.safetensors", &[(STEM, &[f32::NAN])]);
    let text = weights_error(MCStereo::builder().load(&path), &path);
    assert!(
        text.contains(&format!(
            "{STEM} holds 1 NaN and 0 inf of {} values",
            stem_len()
        )),
        "{text}"
    );
    assert!(text.contains("1 tensor holds non-finite weights"), "{text}");
    assert!(text.contains("allow_nonfinite loads them anyway"), "{text}");
    let model = MCStereo::builder().allow_nonfinite(true).load(&path);
    assert!(model.is_ok(), "allowed: {:?}", model.err());
}

#[test]
fn infinities_in_several_tensors_are_each_counted() {
    let dir = scratch("inf");
    let norm = "cnet.layer.0.norm1.running_var";
    let inf = [f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
    let path = crafted_safetensors(&dir, "inf.safetensors", &[(STEM, &inf), (norm, &inf[..1])]);
    let text = weights_error(MCStereo::builder().load(&path), &path);
    let stem = format!("{STEM} holds 1 NaN and 2 inf of {} values", stem_len());
    let var = format!("{norm} holds 0 NaN and 1 inf of");
    assert!(text.contains("2 tensors hold non-finite weights"), "{text}");
    assert!(!text.contains("1 tensors"), "{text}");
    // Sorted by name: cnet before fnet.
    let (at_var, at_stem) = (text.find(&var), text.find(&stem));
    assert!(
        at_var.is_some() && at_stem.is_some() && at_var < at_stem,
        "{text}"
    );
}

#[test]
fn all_nan_weights_give_one_short_line() {
    let dir = scratch("all-nan");
    let sd: StateDict = real_state_dict()
        .iter()
        .map(|(k, t)| match t.dtype() {
            DType::F32 => (k.clone(), (t.ones_like().unwrap() * f64::NAN).unwrap()),
            _ => (k.clone(), t.clone()),
        })
        .collect();
    let path = dir.join("all-nan.safetensors");
    mcstereo::candle::safetensors::save(&sd, &path).unwrap();
    let text = weights_error(MCStereo::builder().load(&path), &path);
    assert!(text.len() < 2000, "{} characters: {text}", text.len());
    assert!(text.contains(" more"), "{text}");
}

/// `convert`, `verify`, `bench` and `infer` refuse the weights, writing
/// nothing; the flag (which `eval` has too) lets them through.
#[test]
fn the_cli_refuses_nonfinite_weights_unless_allowed() {
    let dir = scratch("nan-cli");
    let path = crafted_safetensors(&dir, "nan.safetensors", &[(STEM, &[f32::NAN])]);
    let out = dir.join("out");
    let refused = mcstereo(&["convert", s(&path), s(&out)]);
    assert_clean_failure(&refused, &format!("{STEM} holds 1 NaN"));
    assert!(!out.exists(), "a refused convert created {}", out.display());
    assert_eq!(dir.entries(), ["nan.safetensors"], "nothing written");
    assert_ok(&mcstereo(&[
        "convert",
        "--allow-nonfinite",
        s(&path),
        s(&out),
    ]));
    assert!(out.join(WEIGHTS_FILE).is_file() && out.join(CONFIG_FILE).is_file());

    let dumps = common::fixture_path("case-a", "");
    let verify = mcstereo(&["verify", "--dumps", s(&dumps), "--weights", s(&path)]);
    assert_clean_failure(&verify, &format!("{STEM} holds 1 NaN"));
    let bench = [
        "bench",
        "--weights",
        s(&path),
        "--height",
        "64",
        "--width",
        "64",
    ];
    let bench = [&bench[..], &["--iters", "1", "--repeats", "1"]].concat();
    assert_clean_failure(&mcstereo(&bench), &format!("{STEM} holds 1 NaN"));
    assert_ok(&mcstereo(&[&bench[..], &["--allow-nonfinite"]].concat()));

    let (left, right, output) = (dir.join("l.png"), dir.join("r.png"), dir.join("o.npy"));
    for image in [&left, &right] {
        image::RgbImage::from_pixel(64, 64, image::Rgb([90, 120, 150]))
            .save(image)
            .unwrap();
    }
    let infer = [
        "infer",
        "--weights",
        s(&path),
        "--left",
        s(&left),
        "--right",
        s(&right),
    ];
    let infer = [&infer[..], &["--output", s(&output), "--iters", "1"]].concat();
    assert_clean_failure(&mcstereo(&infer), &format!("{STEM} holds 1 NaN"));
    assert_clean_failure(
        &mcstereo(&infer),
        "; pass --allow-nonfinite to load them anyway",
    );
    assert!(!output.exists());
    assert_ok(&mcstereo(&[&infer[..], &["--allow-nonfinite"]].concat()));
    assert!(output.is_file());
    for command in ["infer", "eval", "verify", "bench", "convert"] {
        let help = mcstereo(&[command, "--help"]);
        let help = String::from_utf8_lossy(&help.stdout);
        assert!(help.contains("--allow-nonfinite"), "{command}: {help}");
    }
}

// ---------------------------------------------------------------------------
// 10: the float16 refusal
// ---------------------------------------------------------------------------

#[test]
fn a_float16_checkpoint_is_refused_in_one_short_line() {
    let dir = scratch("f16");
    let sd: HashMap<String, Tensor> = real_state_dict()
        .iter()
        .map(|(k, t)| (k.clone(), t.to_dtype(DType::F16).unwrap()))
        .collect();
    let path = dir.join("half.safetensors");
    mcstereo::candle::safetensors::save(&sd, &path).unwrap();
    let text = weights_error(MCStereo::builder().load(&path), &path);
    let expected = expected_tensors(&Config::default());
    let first = expected.keys().next().unwrap();
    assert!(
        text.contains(&format!("{first} has dtype F16, expected F32")),
        "{text}"
    );
    assert!(text.contains(" more"), "{text}");
    assert!(text.len() < 2000, "{} characters: {text}", text.len());
}

// ---------------------------------------------------------------------------
// 4: zips that two readers would read apart
// ---------------------------------------------------------------------------

/// A small valid checkpoint: `module.w` (2x3) in storage 0, `module.v` (2x3)
/// in storage 1, as stored zip entries under `archive/`.
fn two_storage_entries() -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let pickle = crafted_dict(&[
        Crafted::default(),
        Crafted {
            name: "module.v",
            storage_key: "1",
            ..Crafted::default()
        },
    ]);
    let floats = |v: f32| (0..6).flat_map(|i| (v + i as f32).to_le_bytes()).collect();
    (pickle, floats(1.0), floats(100.0))
}

/// Rewrites the `nth` occurrence (0: the local header, 1: the central
/// directory) of the entry name `from` into `to`, of the same length.
fn rename_entry(path: &Path, from: &str, to: &str, nth: usize) {
    assert_eq!(from.len(), to.len());
    let mut bytes = std::fs::read(path).unwrap();
    let at = bytes
        .windows(from.len())
        .enumerate()
        .filter(|(_, w)| *w == from.as_bytes())
        .map(|(i, _)| i)
        .nth(nth)
        .unwrap_or_else(|| panic!("{from} #{nth} not in the zip"));
    bytes[at..at + to.len()].copy_from_slice(to.as_bytes());
    std::fs::write(path, bytes).unwrap();
}

/// The two-storage checkpoint, with `extra` entries after the pickle.
fn write_two_storages(path: &Path, extra: &[(&str, &[u8])]) {
    let (pickle, w, v) = two_storage_entries();
    let entries = [("archive/data.pkl", pickle.as_slice())]
        .into_iter()
        .chain(extra.iter().copied())
        .chain([
            ("archive/data/0", w.as_slice()),
            ("archive/data/1", v.as_slice()),
        ]);
    write_stored_zip(path, entries);
}

#[test]
fn the_crafted_zip_loads_before_it_is_tampered_with() {
    let dir = scratch("zip-ok");
    let path = dir.join("ok.pth");
    write_two_storages(&path, &[]);
    let sd = read_state_dict(&path, &Device::Cpu).unwrap();
    let v = sd["v"].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(v, [100.0, 101.0, 102.0, 103.0, 104.0, 105.0]);
}

/// A second `data/0` (torch reads one copy, a last-wins reader the other)
/// and a second `data.pkl` (torch uses the first): both headers of the
/// entry are renamed, so the central directory lists one name twice.
#[test]
fn duplicate_entry_names_are_refused() {
    let empty_dict = crafted_dict(&[]);
    let cases = [
        (
            "dup-storage.pth",
            "archive/data/1",
            "archive/data/0",
            vec![],
        ),
        (
            "dup-pickle.pth",
            "archive/data.pkx",
            "archive/data.pkl",
            vec![("archive/data.pkx", empty_dict.as_slice())],
        ),
    ];
    let dir = scratch("zip-dup");
    for (file, from, to, extra) in cases {
        let path = dir.join(file);
        write_two_storages(&path, &extra);
        rename_entry(&path, from, to, 1);
        rename_entry(&path, from, to, 0);
        let text = read_refused(&path);
        assert!(text.contains("lists an entry name twice"), "{text}");
    }
}

#[test]
fn a_local_name_other_than_the_central_one_is_refused() {
    let dir = scratch("zip-local");
    let path = dir.join("swapped.pth");
    write_two_storages(&path, &[]);
    // The local headers swap names; the central directory does not.
    rename_entry(&path, "archive/data/0", "archive/data/X", 0);
    rename_entry(&path, "archive/data/1", "archive/data/0", 0);
    rename_entry(&path, "archive/data/X", "archive/data/1", 0);
    let text = read_refused(&path);
    assert!(
        text.contains("archive/data/0") && text.contains("filename mismatch"),
        "{text}"
    );
}

// ---------------------------------------------------------------------------
// 5: shared and deflated storages
// ---------------------------------------------------------------------------

const VIEWS: usize = 8;
const VIEW_LEN: usize = 1000;

/// `VIEWS` tensors `module.t0..` of `VIEW_LEN` elements, each a view at its
/// own offset into one storage (as a model flattened into one buffer saves).
fn one_storage_pickle() -> Vec<u8> {
    let names: Vec<String> = (0..VIEWS).map(|i| format!("module.t{i}")).collect();
    let tensors: Vec<Crafted> = names
        .iter()
        .enumerate()
        .map(|(i, name)| Crafted {
            name,
            numel: (VIEWS * VIEW_LEN) as i32,
            shape: &[VIEW_LEN as i64],
            stride: &[1],
            offset: (i * VIEW_LEN) as i32,
            ..Crafted::default()
        })
        .collect();
    crafted_dict(&tensors)
}

/// Writes the one-storage checkpoint with `write` and checks every view's values.
fn views_load_from(tag: &str, write: fn(&Path, &[u8], &[u8])) {
    let dir = scratch(tag);
    let path = dir.join("views.pth");
    let values = Rng::new(35).uniform_vec(VIEWS * VIEW_LEN, 1.0);
    let storage: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    write(&path, &one_storage_pickle(), &storage);
    let sd = read_state_dict(&path, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(sd.len(), VIEWS);
    for i in 0..VIEWS {
        let t = sd[&format!("t{i}")].to_vec1::<f32>().unwrap();
        assert_eq!(t, values[i * VIEW_LEN..(i + 1) * VIEW_LEN], "t{i}");
    }
}

/// Charged once per view, the storage alone would spend 8x the file's size.
#[test]
fn views_of_one_storage_charge_and_read_it_once() {
    views_load_from("shared", write_pth);
}

#[test]
fn views_that_disagree_on_their_storage_are_refused() {
    let dir = scratch("shared-disagree");
    let path = dir.join("disagree.pth");
    let pickle = crafted_dict(&[
        Crafted::default(),
        Crafted {
            name: "module.v",
            numel: 4,
            shape: &[4],
            stride: &[1],
            ..Crafted::default()
        },
    ]);
    write_pth(&path, &pickle, &[0u8; 24]);
    let text = read_refused(&path);
    assert!(text.contains("see storage 0 differently"), "{text}");
}

fn deflated_pth(path: &Path, pickle: &[u8], storage: &[u8]) {
    write_zip(
        path,
        [
            ("archive/data.pkl", pickle),
            ("archive/byteorder", b"little".as_slice()),
            ("archive/data/0", storage),
        ],
        CompressionMethod::Deflated,
    );
}

#[test]
fn deflated_entries_are_read() {
    views_load_from("deflate", deflated_pth);
}

/// 64 MiB of zeros deflate to ~64 KiB: the inflated size is charged to the
/// budget from the entry's header, before anything is inflated.
#[test]
fn a_deflate_bomb_is_refused_by_the_budget() {
    let dir = scratch("deflate-bomb");
    let path = dir.join("bomb.pth");
    let numel = 16 << 20;
    let pickle = crafted_dict(&[Crafted {
        numel,
        shape: &[numel as i64],
        stride: &[1],
        ..Crafted::default()
    }]);
    deflated_pth(&path, &pickle, &vec![0u8; 4 * numel as usize]);
    let file_size = std::fs::metadata(&path).unwrap().len();
    assert!(file_size < 1 << 20, "{file_size}");
    let text = read_refused(&path);
    assert!(text.contains("past 4x its own"), "{text}");
}

// ---------------------------------------------------------------------------
// 6: convert, all or nothing, never over its input
// ---------------------------------------------------------------------------

#[test]
fn convert_writes_both_files_and_leaves_nothing_else() {
    let dir = scratch("convert-new");
    let out = dir.join("model");
    convert(&parity_checkpoint(), &out, &Config::default()).unwrap();
    assert_eq!(dir.entries(), ["model"]);
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, [CONFIG_FILE, WEIGHTS_FILE]);
    let loaded = read_state_dict(&out.join(WEIGHTS_FILE), &Device::Cpu).unwrap();
    assert_eq!(loaded.len(), expected_tensors(&Config::default()).len());
}

/// The second file cannot be put in place (a folder holds its name): the
/// first keeps its old bytes, and no temporary is left.
#[test]
fn a_convert_that_cannot_finish_leaves_the_old_files() {
    let dir = scratch("convert-fail");
    std::fs::write(dir.join(WEIGHTS_FILE), b"old weights").unwrap();
    std::fs::create_dir(dir.join(CONFIG_FILE)).unwrap();
    let e = convert(&parity_checkpoint(), &dir, &Config::default()).unwrap_err();
    assert!(e.to_string().contains(CONFIG_FILE), "{e}");
    assert_eq!(
        std::fs::read(dir.join(WEIGHTS_FILE)).unwrap(),
        b"old weights"
    );
    assert_eq!(dir.entries(), [CONFIG_FILE, WEIGHTS_FILE]);
}

#[test]
fn a_convert_into_a_missing_parent_creates_nothing() {
    let dir = scratch("convert-parent");
    let out = dir.join("no/such/folder");
    let e = convert(&parity_checkpoint(), &out, &Config::default()).unwrap_err();
    assert!(e.to_string().contains("does not exist"), "{e}");
    assert!(dir.entries().is_empty(), "{:?}", dir.entries());
}

#[test]
fn convert_refuses_to_overwrite_its_input() {
    let dir = scratch("convert-self");
    let model = dir.join("model");
    convert(&parity_checkpoint(), &model, &Config::default()).unwrap();
    let input = model.join(WEIGHTS_FILE);
    let before = std::fs::read(&input).unwrap();
    let into_own_folder = mcstereo(&["convert", s(&input), s(&model)]);
    assert_clean_failure(&into_own_folder, "overwrite");
    let onto_itself = mcstereo(&["convert", s(&input), s(&input)]);
    assert_clean_failure(&onto_itself, "is the input file");
    assert_eq!(std::fs::read(&input).unwrap(), before);
    let left: Vec<_> = std::fs::read_dir(&model).unwrap().collect();
    assert_eq!(left.len(), 2, "{left:?}");
}

// ---------------------------------------------------------------------------
// 10: verify's shape errors
// ---------------------------------------------------------------------------

/// A dump folder of links to case-a's arrays but `name`, written with `shape`.
fn dump_with(tag: &str, name: &str, shape: &[usize]) -> (TempDir, PathBuf) {
    let dir = scratch(tag);
    let case = common::fixture_path("case-a", "");
    for entry in std::fs::read_dir(&case).unwrap() {
        let entry = entry.unwrap();
        if entry.file_name() != name {
            std::os::unix::fs::symlink(entry.path(), dir.join(entry.file_name())).unwrap();
        }
    }
    let bad = dir.join(name);
    let zeros = vec![0.0; shape.iter().product()];
    mcstereo::io::write_npy_f32(&bad, shape, &zeros).unwrap();
    (dir, bad)
}

fn verify_error(dir: &Path) -> String {
    let model = common::model_on(mcstereo::Isa::Portable);
    let dump = mcstereo::verify::Dump::open(dir).unwrap();
    let e = mcstereo::verify::verify(model, &dump).unwrap_err();
    let text = e.to_string();
    assert!(!text.contains('\n'), "one line: {text}");
    text
}

/// A dumped output of another shape than the model's: its file is named.
#[test]
fn a_dump_array_of_another_shape_is_named() {
    let (dir, bad) = dump_with("verify-shape", "fmap_left.npy", &[1, 2, 3]);
    let e = verify_error(&dir);
    assert!(
        e.contains(&bad.display().to_string()) && e.contains("holds shape [1, 2, 3]"),
        "{e}"
    );
}

/// A dumped input the model cannot take: the dump folder is named.
#[test]
fn a_dump_input_the_model_cannot_take_is_named() {
    let (dir, _) = dump_with("verify-input", "image_left.npy", &[2, 3]);
    let e = verify_error(&dir);
    assert!(e.contains(&dir.display().to_string()), "{e}");
}
