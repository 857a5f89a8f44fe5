//! Bad checkpoints and configs: every failure is a typed `Error` that names the
//! file and says what is wrong, never a panic. Built around the real checkpoint
//! `../shared/parity/case-a/checkpoint.pth` (written by the PyTorch code), which
//! is rewritten, truncated and mutated here; a missing fixture fails the tests.

mod common;

use std::collections::{BTreeSet, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use common::pickle::{crafted_pickle, write_pth, write_stored_zip, Crafted, Pickle};
use mcstereo::checkpoint::pretrained::{read_config, CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::checkpoint::weights::{expected_tensors, read_state_dict, validate, StateDict};
use mcstereo::testing::TempDir;
use mcstereo::testing::{crc32, Rng};
use mcstereo::{Config, Error, MCStereo};
use zip::{CompressionMethod, ZipArchive};

// ---------------------------------------------------------------------------
// Fixtures and helpers
// ---------------------------------------------------------------------------

fn checkpoint() -> PathBuf {
    let parity = mcstereo::testing::parity_dir();
    mcstereo::testing::fixture(parity, "case-a/checkpoint.pth").unwrap_or_else(|e| panic!("{e}"))
}

/// This run's scratch folder under the target dir. The folders of earlier runs
/// whose process is gone (they hold copies of the 98 MB checkpoint) are removed.
fn scratch_root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let prefix = "weights-errors-";
        for entry in std::fs::read_dir(&base).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let stale = name
                .strip_prefix(prefix)
                .and_then(|pid| pid.parse::<u32>().ok())
                .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
            if stale && Path::new("/proc/self").exists() {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        base.join(format!("{prefix}{}", std::process::id()))
    })
}

/// A fresh, empty folder for one test, removed when the test passes (kept for
/// a look when it fails).
fn scratch(tag: &str) -> TempDir {
    TempDir::new_in(scratch_root(), tag)
}

/// The real checkpoint's state dict (keys without `module.`), read once.
fn real_state_dict() -> &'static StateDict {
    static SD: OnceLock<StateDict> = OnceLock::new();
    SD.get_or_init(|| {
        let path = checkpoint();
        read_state_dict(&path, &Device::Cpu)
            .unwrap_or_else(|e| panic!("the real checkpoint must load: {e}"))
    })
}

/// Every entry of the real checkpoint's zip, in order, with its bytes.
fn real_entries() -> &'static [(String, Vec<u8>)] {
    static ENTRIES: OnceLock<Vec<(String, Vec<u8>)>> = OnceLock::new();
    ENTRIES.get_or_init(|| {
        let path = checkpoint();
        let mut zip = ZipArchive::new(File::open(&path).unwrap()).unwrap();
        (0..zip.len())
            .map(|i| {
                let mut f = zip.by_index(i).unwrap();
                let name = f.name().unwrap().into_owned();
                let mut bytes = Vec::with_capacity(f.size() as usize);
                f.read_to_end(&mut bytes).unwrap();
                (name, bytes)
            })
            .collect()
    })
}

/// The name of the pickle entry (`<archive>/data.pkl`) of the real checkpoint.
fn real_pickle() -> (&'static str, &'static [u8]) {
    let (name, bytes) = real_entries()
        .iter()
        .find(|(n, _)| n.ends_with("/data.pkl"))
        .expect("the real checkpoint has a data.pkl");
    (name, bytes)
}

/// A folder holding the real weights as model.safetensors (made by `convert`).
fn model_folder() -> &'static Path {
    // In a static, the folder lives as long as the program.
    static DIR: OnceLock<TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("model");
        mcstereo::checkpoint::convert::convert(&checkpoint(), &dir, &Config::default())
            .unwrap_or_else(|e| panic!("convert must accept the real checkpoint: {e}"));
        dir
    })
}

/// A model folder with the real weights (hard-linked) and `config` as config.json.
fn folder_with_config(tag: &str, config: &str) -> TempDir {
    let dir = scratch(tag);
    let weights = model_folder().join(WEIGHTS_FILE);
    if std::fs::hard_link(&weights, dir.join(WEIGHTS_FILE)).is_err() {
        std::fs::copy(&weights, dir.join(WEIGHTS_FILE)).unwrap();
    }
    std::fs::write(dir.join(CONFIG_FILE), config).unwrap();
    dir
}

/// Asserts `result` is an error that names `path` and contains every one of `says`.
fn err_naming<T>(result: mcstereo::Result<T>, path: &Path, says: &[&str]) -> Error {
    let e = match result {
        Ok(_) => panic!(
            "{} was accepted; expected an error saying {says:?}",
            path.display()
        ),
        Err(e) => e,
    };
    let message = e.to_string();
    assert!(
        message.contains(&path.display().to_string()),
        "the error does not name {}: {message}",
        path.display()
    );
    for s in says {
        assert!(
            message.contains(s),
            "the error does not say '{s}': {message}"
        );
    }
    e
}

fn weights_path(e: &Error) -> &Path {
    match e {
        Error::Weights { path, .. } => path,
        other => panic!("expected Error::Weights, got {other:?}"),
    }
}

fn config_path(e: &Error) -> &Path {
    match e {
        Error::Config { path, .. } => path,
        other => panic!("expected Error::Config, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------
// 1-3: files that are not a usable zip checkpoint
// ---------------------------------------------------------------------------

#[test]
fn truncated_pth_is_refused() {
    let bytes = std::fs::read(checkpoint()).unwrap();
    let dir = scratch("truncated");
    for (tag, len) in [("half", bytes.len() / 2), ("100", 100), ("empty", 0)] {
        let path = dir.join(format!("{tag}.pth"));
        std::fs::write(&path, &bytes[..len]).unwrap();
        let e = err_naming(
            read_state_dict(&path, &Device::Cpu),
            &path,
            &[
                "not a zip-format PyTorch checkpoint",
                "truncated or corrupt",
            ],
        );
        assert_eq!(weights_path(&e), path);
        let e = err_naming(
            MCStereo::builder().load(&path),
            &path,
            &["truncated or corrupt"],
        );
        assert_eq!(weights_path(&e), path);
    }
    // The whole zip directory but a storage cut short: the tensor read fails.
    let path = dir.join("short-storage.pth");
    let (pkl_name, pkl) = real_pickle();
    let mut entries: Vec<(&str, &[u8])> = real_entries()
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    let (victim, data) = entries
        .iter_mut()
        .find(|(n, b)| n.contains("/data/") && b.len() > 1000)
        .unwrap();
    *data = &data[..data.len() / 2];
    let victim = victim.to_owned();
    assert!(pkl_name.ends_with("data.pkl") && !pkl.is_empty());
    write_stored_zip(&path, entries);
    err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &[victim.as_str(), "truncated or corrupt"],
    );
}

#[test]
fn corrupt_storage_bytes_fail_the_crc_check() {
    let original = checkpoint();
    let mut bytes = std::fs::read(&original).unwrap();
    let (victim, at) = {
        let mut zip = ZipArchive::new(File::open(&original).unwrap()).unwrap();
        let names: Vec<String> = zip.file_names().map(|n| n.unwrap().into_owned()).collect();
        let victim = names
            .into_iter()
            .filter(|n| n.contains("/data/"))
            .max_by_key(|n| zip.by_name(n).unwrap().size())
            .unwrap();
        let f = zip.by_name(&victim).unwrap();
        (victim.clone(), f.data_start().unwrap() + f.size() / 2)
    };
    bytes[at as usize] ^= 0x10;
    let dir = scratch("crc");
    let path = dir.join("bitrot.pth");
    std::fs::write(&path, &bytes).unwrap();
    let e = err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &[&format!("cannot read {victim}"), "checksum"],
    );
    assert_eq!(weights_path(&e), path);
}

#[test]
fn legacy_pickle_is_refused_with_advice() {
    let dir = scratch("legacy");
    let path = dir.join("legacy.pth");
    // What torch.save(..., _use_new_zipfile_serialization=False) starts with:
    // the pickled magic number 0x1950a86a20f9469cfc6c.
    let mut bytes = vec![
        0x80, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8,
    ];
    bytes.extend([0x50, 0x19, 0x2e, 0x80, 0x02, 0x4d, 0xe9, 0x03, 0x2e]);
    std::fs::write(&path, &bytes).unwrap();
    let e = err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["legacy (non-zip) PyTorch pickle", "torch.save"],
    );
    assert_eq!(weights_path(&e), path);
    // Not a pickle at all.
    let path = dir.join("text.pth");
    std::fs::write(&path, b"version https://git-lfs.github.com/spec/v1\n").unwrap();
    err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["not a zip-format PyTorch checkpoint"],
    );
}

#[test]
fn torchscript_archive_is_refused() {
    let dir = scratch("torchscript");
    let path = dir.join("scripted.pt");
    let (_, pkl) = real_pickle();
    write_stored_zip(
        &path,
        [
            ("m/data.pkl", pkl),
            ("m/constants.pkl", [0x80u8, 0x02, b')', b'.'].as_slice()),
            (
                "m/code/__torch__/x.py",
                b"class MCStereo(Module):\n  pass\n".as_slice(),
            ),
            ("m/version", b"3\n".as_slice()),
        ],
    );
    // The writer works without the zip crate's default features: it reads back.
    let mut zip = ZipArchive::new(File::open(&path).unwrap()).unwrap();
    assert_eq!(zip.len(), 4);
    assert_eq!(
        zip.by_name("m/data.pkl").unwrap().compression(),
        CompressionMethod::Stored
    );
    drop(zip);
    let e = err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["TorchScript", "state_dict()"],
    );
    assert_eq!(weights_path(&e), path);

    // A zip that is not a checkpoint at all.
    let path = dir.join("other.pth");
    write_stored_zip(&path, [("readme.txt", b"hello".as_slice())]);
    err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["no data.pkl"],
    );
}

// ---------------------------------------------------------------------------
// 4: nested state dicts are accepted
// ---------------------------------------------------------------------------

/// The real checkpoint with its dict nested as `{key: state_dict}`.
fn nested_checkpoint(dir: &Path, key: &str) -> PathBuf {
    let (pkl_name, pkl) = real_pickle();
    assert_eq!(&pkl[..2], &[0x80, 0x02], "protocol 2 pickle");
    assert_eq!(pkl.last(), Some(&b'.'), "pickle ends with STOP");
    let mut nested = Pickle::new();
    nested
        .op(b'}')
        .unicode(key)
        .bytes(&pkl[2..pkl.len() - 1])
        .op(b's');
    let nested = nested.finish();
    let path = dir.join(format!("nested-{key}.pth"));
    write_stored_zip(
        &path,
        real_entries().iter().map(|(n, b)| {
            let bytes = if n == pkl_name { &nested } else { b };
            (n.as_str(), bytes.as_slice())
        }),
    );
    path
}

#[test]
fn nested_state_dicts_are_accepted() {
    let dir = scratch("nested");
    let keys: BTreeSet<&String> = real_state_dict().keys().collect();
    for key in ["state_dict", "model"] {
        let path = nested_checkpoint(&dir, key);
        let sd = read_state_dict(&path, &Device::Cpu)
            .unwrap_or_else(|e| panic!("nested under '{key}' must load: {e}"));
        assert_eq!(
            sd.keys().collect::<BTreeSet<_>>(),
            keys,
            "nested under '{key}'"
        );
        let name = "update_block_0.mask.2.bias";
        if let (Some(a), Some(b)) = (sd.get(name), real_state_dict().get(name)) {
            let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap();
            assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0);
        }
        validate(&path, sd, &Config::default())
            .unwrap_or_else(|e| panic!("nested under '{key}' must validate: {e}"));
    }
    MCStereo::builder()
        .load(dir.join("nested-state_dict.pth"))
        .unwrap_or_else(|e| panic!("the nested checkpoint must load as a model: {e}"));
}

// ---------------------------------------------------------------------------
// 5-6: tensors that do not fit the model
// ---------------------------------------------------------------------------

/// The keys listed after "<count> <what> tensors: " up to " and N more" or ";".
fn listed(message: &str, what: &str) -> Vec<String> {
    let marker = format!(" {what} tensors: ");
    let start = message
        .find(&marker)
        .unwrap_or_else(|| panic!("no '{what}' list in: {message}"))
        + marker.len();
    let rest = &message[start..];
    let end = [rest.find(" and "), rest.find(';'), rest.find(" (")]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(rest.len());
    rest[..end].split(", ").map(str::to_owned).collect()
}

#[test]
fn another_models_checkpoint_lists_missing_and_unexpected_keys() {
    let dir = scratch("other-model");
    // Some renamed, some dropped: 15 renamed + 2 dropped = 17 missing, 15 unexpected.
    let mut names: Vec<&String> = real_state_dict()
        .keys()
        .filter(|k| !k.ends_with("num_batches_tracked") && !k.contains(".norm3."))
        .collect();
    names.sort();
    let mut sd: HashMap<String, Tensor> = real_state_dict().clone();
    for name in names.iter().take(15) {
        let t = sd.remove(*name).unwrap();
        sd.insert(format!("backbone.{name}"), t);
    }
    for name in names.iter().skip(15).take(2) {
        sd.remove(*name);
    }
    let path = dir.join("renamed.safetensors");
    candle_core::safetensors::save(&sd, &path).unwrap();
    let loaded = read_state_dict(&path, &Device::Cpu).unwrap();
    let e = err_naming(
        validate(&path, loaded, &Config::default()),
        &path,
        &[
            "does not match the MC-Stereo model",
            "17 missing tensors: ",
            " and 7 more",
            "15 unexpected tensors: backbone.",
            " and 5 more",
        ],
    );
    assert_eq!(weights_path(&e), path);
    let message = e.to_string();
    let missing = listed(&message, "missing");
    assert_eq!(missing.len(), 10, "lists the first 10 missing: {message}");
    let mut sorted = missing.clone();
    sorted.sort();
    assert_eq!(missing, sorted, "in sorted order: {message}");
    assert_eq!(missing[0], *names[0]);
    assert_eq!(listed(&message, "unexpected").len(), 10, "{message}");
    // The model loader says the same.
    err_naming(
        MCStereo::builder().load(&path),
        &path,
        &["17 missing tensors", "15 unexpected tensors"],
    );

    // A small file of a different network: everything missing, a few unexpected.
    let dev = Device::Cpu;
    let other: HashMap<String, Tensor> = [
        (
            "encoder.conv1.weight",
            Tensor::zeros((8, 3, 3, 3), DType::F32, &dev),
        ),
        ("encoder.conv1.bias", Tensor::zeros(8, DType::F32, &dev)),
        ("head.weight", Tensor::zeros((1, 8), DType::F32, &dev)),
    ]
    .into_iter()
    .map(|(k, t)| (format!("module.{k}"), t.unwrap()))
    .collect();
    let path = dir.join("resnet.safetensors");
    candle_core::safetensors::save(&other, &path).unwrap();
    let expected = expected_tensors(&Config::default()).len();
    let message = err_naming(
        validate(
            &path,
            read_state_dict(&path, &dev).unwrap(),
            &Config::default(),
        ),
        &path,
        &[
            &format!("{expected} missing tensors: "),
            &format!(" and {} more", expected - 10),
            "3 unexpected tensors: encoder.conv1.bias, encoder.conv1.weight, head.weight",
        ],
    )
    .to_string();
    assert!(!message.contains(
        "3 unexpected tensors: encoder.conv1.bias, encoder.conv1.weight, head.weight and"
    ));
}

#[test]
fn wrong_shape_and_dtype_name_the_tensor() {
    let dir = scratch("shape-dtype");
    let expected = expected_tensors(&Config::default());
    let four_d = expected
        .iter()
        .find(|(_, s)| s.rank() == 4)
        .map(|(k, _)| k.clone())
        .unwrap();
    let bias = expected
        .keys()
        .find(|k| k.ends_with(".bias") && *k != &four_d)
        .unwrap()
        .clone();
    let mut sd = real_state_dict().clone();
    let t = sd[&four_d].flatten_all().unwrap();
    let flat = t.dims().to_vec();
    sd.insert(four_d.clone(), t);
    sd.insert(bias.clone(), sd[&bias].to_dtype(DType::F16).unwrap());
    let path = dir.join("reshaped.safetensors");
    candle_core::safetensors::save(&sd, &path).unwrap();
    let e = err_naming(
        validate(
            &path,
            read_state_dict(&path, &Device::Cpu).unwrap(),
            &Config::default(),
        ),
        &path,
        &[
            &format!(
                "{four_d} has shape {flat:?}, expected {:?}",
                expected[&four_d].dims()
            ),
            &format!("{bias} has dtype F16, expected F32"),
        ],
    );
    assert_eq!(weights_path(&e), path);
    let message = e.to_string();
    assert!(
        !message.contains("missing") && !message.contains("unexpected"),
        "{message}"
    );
    err_naming(
        MCStereo::from_pretrained(path.to_str().unwrap(), &Device::Cpu),
        &path,
        &[&four_d, &bias],
    );
}

// ---------------------------------------------------------------------------
// 7: corrupt safetensors
// ---------------------------------------------------------------------------

#[test]
fn corrupt_safetensors_header_is_refused() {
    let dir = scratch("safetensors");
    let mut garbage = 100u64.to_le_bytes().to_vec();
    garbage.extend((0..100u8).map(|i| i.wrapping_mul(37) ^ 0x5a));
    let mut too_long = 1_000_000u64.to_le_bytes().to_vec();
    too_long.extend(b"{\"a\":");
    let mut huge = u64::MAX.to_le_bytes().to_vec();
    huge.extend(b"{}");
    let mut bad_offsets = Vec::new();
    let header = br#"{"w":{"dtype":"F32","shape":[4,4],"data_offsets":[0,64]}}"#;
    bad_offsets.extend((header.len() as u64).to_le_bytes());
    bad_offsets.extend(header);
    bad_offsets.extend([0u8; 16]);
    let cases: [(&str, &[u8]); 5] = [
        ("garbage", &garbage),
        ("too-long", &too_long),
        ("huge", &huge),
        ("short", &[1, 2, 3]),
        ("bad-offsets", &bad_offsets),
    ];
    for (tag, bytes) in cases {
        let path = dir.join(format!("{tag}.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let e = err_naming(
            read_state_dict(&path, &Device::Cpu),
            &path,
            &["not a valid safetensors file"],
        );
        assert_eq!(weights_path(&e), path, "{tag}");
        err_naming(
            MCStereo::from_pretrained(path.to_str().unwrap(), &Device::Cpu),
            &path,
            &["not a valid safetensors file"],
        );
    }
}

// ---------------------------------------------------------------------------
// 8-9: model folders
// ---------------------------------------------------------------------------

fn default_json() -> serde_json::Value {
    serde_json::to_value(Config::default()).unwrap()
}

/// The released config.json with `changes` made.
fn with(changes: &[(&str, serde_json::Value)]) -> serde_json::Value {
    let mut json = default_json();
    for (key, value) in changes {
        json[*key] = value.clone();
    }
    json
}

#[test]
fn bad_config_json_is_refused_naming_it() {
    let text = |v: serde_json::Value| serde_json::to_string_pretty(&v).unwrap();
    let mut unknown = default_json();
    unknown["dropout"] = 0.1.into();
    let mut missing = default_json();
    missing.as_object_mut().unwrap().remove("schedule");
    let mut peaks = default_json();
    peaks["peaks"] = 2.into();
    // Found by the config fuzz (numbers seeds 11, 82): Config::validate computed
    // `max_disp >> n_downsample`, which panics past 63 in debug builds.
    let mut downsample = default_json();
    downsample["n_downsample"] = 64.into();
    let mut negative = default_json();
    negative["max_disp"] = (-192).into();
    let cases = [
        (
            "invalid",
            "{\"max_disp\": 192,".to_owned(),
            vec!["invalid JSON"],
        ),
        ("empty", String::new(), vec!["invalid JSON"]),
        ("unknown", text(unknown), vec!["unknown field `dropout`"]),
        ("missing", text(missing), vec!["missing field `schedule`"]),
        ("negative", text(negative), vec!["invalid JSON", "-192"]),
        (
            "downsample",
            text(downsample),
            vec!["n_downsample = 64 (only 2 is supported"],
        ),
        ("peaks", text(peaks), vec!["invalid config", "2 peaks"]),
        // Sizes from the issue: a panic (capacity overflow), a 1.9 PB
        // allocation and an unbounded build, before the ranges.
        (
            "max-disp-u64",
            text(with(&[("max_disp", u64::MAX.into())])),
            vec!["max_disp = 18446744073709551615 is outside 4..=1024"],
        ),
        (
            "max-disp-huge",
            text(with(&[("max_disp", 1_000_000_000_000u64.into())])),
            vec!["max_disp = 1000000000000 is outside 4..=1024"],
        ),
        (
            "depths",
            text(with(&[(
                "backbone_depths",
                serde_json::json!([1_000_000_000, 3]),
            )])),
            vec!["backbone_depths[0] = 1000000000 is outside 1..=64"],
        ),
    ];
    for (tag, json, says) in cases {
        let dir = folder_with_config(&format!("config-{tag}"), &json);
        let config = dir.join(CONFIG_FILE);
        let e = err_naming(read_config(&config), &config, &says);
        assert_eq!(config_path(&e), config, "{tag}");
        let e = err_naming(
            MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu),
            &config,
            &says,
        );
        assert_eq!(config_path(&e), config, "{tag}");
    }
}

#[test]
fn config_that_disagrees_with_the_weights_is_named() {
    // Valid configs, consistent schedules, other shapes.
    let mut radius = Config::default();
    radius.update_blocks[2].radius = 3;
    radius.schedule[3].radius = 3;
    let mut peaks = Config {
        peaks: 2,
        ..Config::default()
    };
    peaks.update_blocks[0].peaks = 2;
    peaks.update_blocks[1].peaks = 2;
    peaks.schedule[0].peaks_kept = 2;
    peaks.schedule[1].peaks_kept = 2;
    let hidden = Config {
        hidden_dims: [96, 128, 128],
        ..Config::default()
    };
    for (tag, cfg) in [("radius", radius), ("peaks", peaks), ("hidden", hidden)] {
        cfg.validate().unwrap_or_else(|e| panic!("{tag}: {e}"));
        let dir = folder_with_config(
            &format!("disagree-{tag}"),
            &serde_json::to_string_pretty(&cfg).unwrap(),
        );
        let (config, weights) = (dir.join(CONFIG_FILE), dir.join(WEIGHTS_FILE));
        let e = err_naming(
            MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu),
            &config,
            &[
                "does not match the MC-Stereo model",
                "has shape",
                "does it belong to these weights",
            ],
        );
        assert_eq!(weights_path(&e), weights, "{tag}");
        assert!(
            e.to_string().contains(&weights.display().to_string()),
            "{e}"
        );
    }
    // Found by the config fuzz (numbers seed 51): a zero width used to validate
    // and then fail inside the model as an untyped tensor error naming no file.
    let zero = Config {
        backbone_dims: [128, 0],
        ..Config::default()
    };
    let says = "backbone_dims[1] = 0 is outside 1..=1024";
    assert!(zero.validate().unwrap_err().to_string().contains(says));
    let dir = folder_with_config("disagree-zero", &serde_json::to_string(&zero).unwrap());
    let (config, weights) = (dir.join(CONFIG_FILE), dir.join(WEIGHTS_FILE));
    err_naming(
        MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu),
        &config,
        &[says],
    );
    let e = MCStereo::builder()
        .config(zero.clone())
        .load(&weights)
        .expect_err("refused");
    assert!(e.to_string().contains(says), "{e}");
    // The config it was converted with loads.
    let dir = model_folder();
    MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu)
        .unwrap_or_else(|e| panic!("the converted folder must load: {e}"));
}

#[test]
fn missing_files_are_named() {
    let dir = scratch("missing");
    let path = dir.join("nothing-here.pth");
    let e = err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["does not exist"],
    );
    assert_eq!(
        e.io_error().map(std::io::Error::kind),
        Some(std::io::ErrorKind::NotFound)
    );
    assert_eq!(e.path(), Some(path.as_path()));
    err_naming(
        MCStereo::from_pretrained(path.to_str().unwrap(), &Device::Cpu),
        &path,
        &["does not exist"],
    );
    err_naming(MCStereo::builder().load(&path), &path, &["does not exist"]);
    err_naming(
        mcstereo::checkpoint::convert::convert(&path, &dir.join("out"), &Config::default()),
        &path,
        &["does not exist"],
    );
    assert!(
        !dir.join("out").exists(),
        "convert wrote into out/ for a missing input"
    );
    // A folder is not a checkpoint file.
    err_naming(
        read_state_dict(&dir, &Device::Cpu),
        &dir,
        &["is not a file"],
    );
    let config = dir.join(CONFIG_FILE);
    let e = err_naming(read_config(&config), &config, &[]);
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
    // A folder with a config.json but no model.safetensors.
    std::fs::write(&config, serde_json::to_string(&Config::default()).unwrap()).unwrap();
    let weights = dir.join(WEIGHTS_FILE);
    let e = err_naming(
        MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu),
        &weights,
        &["missing", "mcstereo convert"],
    );
    assert_eq!(weights_path(&e), weights);
    // An unknown extension.
    let path = dir.join("weights.onnx");
    std::fs::write(&path, b"onnx").unwrap();
    err_naming(
        read_state_dict(&path, &Device::Cpu),
        &path,
        &["unknown extension"],
    );
}

// ---------------------------------------------------------------------------
// Crafted pickles: each of these once crashed or could crash the loader
// ---------------------------------------------------------------------------

#[test]
fn crafted_pickles_give_errors() {
    let dir = scratch("crafted");
    let storage: Vec<u8> = (0..6u32).flat_map(|i| (i as f32).to_le_bytes()).collect();
    // The well-formed one loads: the writer is right.
    let path = dir.join("ok.pth");
    write_pth(&path, &crafted_pickle(&Crafted::default()), &storage);
    let sd = read_state_dict(&path, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(sd["w"].dims(), &[2, 3]);
    assert_eq!(
        sd["w"].flatten_all().unwrap().to_vec1::<f32>().unwrap()[5],
        5.0
    );

    let huge = 1 << 20;
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        // 2^40 float32 elements: allocating them aborts the process.
        (
            "huge-shape",
            crafted_pickle(&Crafted {
                shape: &[huge, huge],
                stride: &[huge, 1],
                ..Crafted::default()
            }),
            &["module.w", "bytes"],
        ),
        // Larger than the storage entry.
        (
            "shape-past-storage",
            crafted_pickle(&Crafted {
                shape: &[4, 3],
                stride: &[3, 1],
                ..Crafted::default()
            }),
            &["module.w", "bytes"],
        ),
        // An element count that overflows usize.
        (
            "overflowing-shape",
            crafted_pickle(&Crafted {
                shape: &[i32::MAX as i64; 3],
                stride: &[1, 1, 1],
                ..Crafted::default()
            }),
            &["module.w"],
        ),
        // Shape and stride of different ranks.
        (
            "stride-rank",
            crafted_pickle(&Crafted {
                stride: &[1],
                ..Crafted::default()
            }),
            &["module.w"],
        ),
        // A storage entry the zip does not have.
        (
            "no-storage",
            crafted_pickle(&Crafted {
                storage_key: "7",
                ..Crafted::default()
            }),
            &["module.w", "archive/data/7"],
        ),
        // _rebuild_tensor_v2 with too few arguments (candle indexes them blindly).
        (
            "short-rebuild-args",
            crafted_pickle(&Crafted {
                rebuild_len: 3,
                ..Crafted::default()
            }),
            &["corrupt pickle", "_rebuild_tensor_v2", "3 arguments"],
        ),
        // A persistent id tuple with too few fields.
        (
            "short-persistent-id",
            crafted_pickle(&Crafted {
                persistent_len: 3,
                ..Crafted::default()
            }),
            &["corrupt pickle", "persistent id"],
        ),
        // A storage type candle has no dtype for (int8).
        (
            "char-storage",
            crafted_pickle(&Crafted {
                storage_class: "CharStorage",
                ..Crafted::default()
            }),
            &["module.w", "CharStorage"],
        ),
        // A storage class torch does not have.
        (
            "made-up-storage",
            crafted_pickle(&Crafted {
                storage_class: "EvilStorage",
                ..Crafted::default()
            }),
            &["torch.EvilStorage", "weights_only"],
        ),
        // A LONG1 of 40 bytes (candle shifts past 64 bits) as the root.
        (
            "long1",
            Pickle::new().op(0x8a).op(40).bytes(&[0xff; 40]).finish(),
            &[],
        ),
        // A string length far past the end.
        (
            "long-string",
            Pickle::new()
                .op(b'}')
                .bytes(b"X\xff\xff\xff\x7fabc")
                .finish(),
            &["corrupt pickle"],
        ),
        // Stack underflow, unknown opcode, no STOP.
        (
            "underflow",
            Pickle::new().op(b's').finish(),
            &["corrupt pickle"],
        ),
        (
            "opcode",
            Pickle::new().op(0xfe).finish(),
            &["corrupt pickle"],
        ),
        ("no-stop", vec![0x80, 0x02, b'}'], &["corrupt pickle"]),
        // A dict of non-tensors.
        (
            "no-tensors",
            Pickle::new()
                .op(b'}')
                .unicode("epoch")
                .int(3)
                .op(b's')
                .finish(),
            &["holds no tensors"],
        ),
        // `state_dict` that is not a dict.
        (
            "nested-not-dict",
            Pickle::new()
                .op(b'}')
                .unicode("state_dict")
                .int(3)
                .op(b's')
                .finish(),
            &[],
        ),
    ];
    let mut failures = Vec::new();
    for (tag, pickle, says) in cases {
        let path = dir.join(format!("{tag}.pth"));
        write_pth(&path, &pickle, &storage);
        match catch_unwind(AssertUnwindSafe(|| read_state_dict(&path, &Device::Cpu))) {
            Err(panic) => failures.push(format!("{tag}: panicked: {}", panic_message(&panic))),
            Ok(Ok(_)) => failures.push(format!("{tag}: accepted")),
            Ok(Err(e)) => {
                let message = e.to_string();
                let named = message.contains(&path.display().to_string());
                if !named || !matches!(e, Error::Weights { .. }) {
                    failures.push(format!(
                        "{tag}: not a weights error naming the file: {message}"
                    ));
                }
                for s in says {
                    if !message.contains(s) {
                        failures.push(format!("{tag}: does not say '{s}': {message}"));
                    }
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "crafted pickles:\n{}",
        failures.join("\n")
    );
}

// ---------------------------------------------------------------------------
// 10: generated inputs never panic
// ---------------------------------------------------------------------------

/// Applies one to three random mutations to `bytes`; returns what was done.
fn mutate(bytes: &mut Vec<u8>, rng: &mut Rng) -> String {
    let mut done = Vec::new();
    for _ in 0..1 + rng.below(3) {
        let at = rng.below(bytes.len());
        match rng.below(6) {
            0 | 1 => {
                let bit = rng.below(8);
                if let Some(b) = bytes.get_mut(at) {
                    *b ^= 1 << bit;
                }
                done.push(format!("flip bit {bit} of byte {at}"));
            }
            2 => {
                bytes.truncate(at);
                done.push(format!("truncate to {at}"));
            }
            3 => {
                let n = 1 + rng.below(8);
                let inserted: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                done.push(format!("insert {inserted:?} at {at}"));
                bytes.splice(at..at, inserted);
            }
            4 => {
                let end = (at + 1 + rng.below(16)).min(bytes.len());
                bytes.drain(at..end);
                done.push(format!("delete {at}..{end}"));
            }
            _ => {
                let value = [0u32, u32::MAX, 0x7fff_ffff, 0x8000_0000, 1 << 20][rng.below(5)];
                let end = (at + 4).min(bytes.len());
                let le = value.to_le_bytes();
                bytes[at..end].copy_from_slice(&le[..end - at]);
                done.push(format!("write {value:#x} at {at}"));
            }
        }
    }
    done.join(", ")
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(non-string panic)".into())
}

/// Runs `cases` mutations of `original`, calling `check` on each; fails listing
/// every seed that panicked or returned an error not naming the file.
fn fuzz(
    what: &str,
    original: &[u8],
    cases: u64,
    mutator: fn(&mut Vec<u8>, &mut Rng) -> String,
    mut check: impl FnMut(u64, &[u8]) -> Result<&'static str, String>,
) {
    let start = Instant::now();
    let mut failures = Vec::new();
    let mut outcomes = std::collections::BTreeMap::new();
    for seed in 0..cases {
        let mut rng = Rng::new(seed ^ 0x5eed);
        let mut bytes = original.to_vec();
        let how = mutator(&mut bytes, &mut rng);
        match catch_unwind(AssertUnwindSafe(|| check(seed, &bytes))) {
            Ok(Ok(outcome)) => *outcomes.entry(outcome).or_insert(0) += 1,
            Ok(Err(why)) => failures.push(format!("seed {seed} ({how}): {why}")),
            Err(panic) => failures.push(format!(
                "seed {seed} ({how}): panicked: {}",
                panic_message(&panic)
            )),
        }
    }
    eprintln!(
        "{what}: {cases} mutations in {:.1} s: {outcomes:?}",
        start.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "{what}: {} of {cases} mutations failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// An error must be typed and name the file; Ok is fine. `stage` labels where
/// the input was refused, for the tally.
fn names_file<T>(
    result: mcstereo::Result<T>,
    path: &Path,
    stage: &'static str,
) -> Result<&'static str, String> {
    match result {
        Ok(_) => Ok("accepted"),
        Err(e @ (Error::Weights { .. } | Error::Config { .. } | Error::Io { .. })) => {
            let message = e.to_string();
            if message.contains(&path.display().to_string()) {
                Ok(stage)
            } else {
                Err(format!("error does not name the file: {message}"))
            }
        }
        Err(e) => Err(format!("untyped error: {e:?}")),
    }
}

#[test]
fn mutated_safetensors_never_panic() {
    let dev = Device::Cpu;
    let small: HashMap<String, Tensor> = [
        (
            "module.fnet.conv1.weight",
            Tensor::ones((2, 3, 3, 3), DType::F32, &dev),
        ),
        ("module.fnet.conv1.bias", Tensor::ones(2, DType::F16, &dev)),
        (
            "module.cnet.norm1.num_batches_tracked",
            Tensor::zeros((), DType::I64, &dev),
        ),
        (
            "module.update_block_0.mask.0.weight",
            Tensor::ones((4, 2), DType::BF16, &dev),
        ),
    ]
    .into_iter()
    .map(|(k, t)| (k.to_owned(), t.unwrap()))
    .collect();
    let dir = scratch("fuzz-safetensors");
    let original_path = dir.join("original.safetensors");
    candle_core::safetensors::save(&small, &original_path).unwrap();
    let original = std::fs::read(&original_path).unwrap();
    assert_eq!(read_state_dict(&original_path, &dev).unwrap().len(), 4);
    let path = dir.join("mutated.safetensors");
    fuzz("safetensors", &original, 300, mutate, |_, bytes| {
        std::fs::write(&path, bytes).unwrap();
        match read_state_dict(&path, &dev) {
            Ok(sd) => names_file(
                validate(&path, sd, &Config::default()),
                &path,
                "refused by validate",
            ),
            Err(e) => names_file(Err::<(), _>(e), &path, "refused on read"),
        }
    });
}

/// A stored zip written by hand so that the 98 MB of storages are written once:
/// each case truncates the file to the storages and appends data.pkl and the
/// central directory.
struct TailZip {
    file: File,
    /// (name, crc, size, local header offset) of every entry but data.pkl.
    entries: Vec<(String, u32, u32, u32)>,
    prefix: u64,
}

fn local_header(name: &str, crc: u32, size: u32) -> Vec<u8> {
    let mut h = Vec::with_capacity(30 + name.len());
    h.extend(0x0403_4b50u32.to_le_bytes());
    h.extend(20u16.to_le_bytes()); // version needed
    h.extend(0u16.to_le_bytes()); // flags
    h.extend(0u16.to_le_bytes()); // stored
    h.extend(0u16.to_le_bytes()); // time
    h.extend(0x21u16.to_le_bytes()); // date: 1980-01-01
    h.extend(crc.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend((name.len() as u16).to_le_bytes());
    h.extend(0u16.to_le_bytes());
    h.extend(name.as_bytes());
    h
}

fn central_header(name: &str, crc: u32, size: u32, offset: u32) -> Vec<u8> {
    let mut h = Vec::with_capacity(46 + name.len());
    h.extend(0x0201_4b50u32.to_le_bytes());
    h.extend(20u16.to_le_bytes()); // made by
    h.extend(20u16.to_le_bytes()); // needed
    h.extend([0u8; 4]); // flags, stored
    h.extend(0u16.to_le_bytes());
    h.extend(0x21u16.to_le_bytes());
    h.extend(crc.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend((name.len() as u16).to_le_bytes());
    h.extend([0u8; 8]); // extra, comment, disk, internal attributes
    h.extend(0u32.to_le_bytes()); // external attributes
    h.extend(offset.to_le_bytes());
    h.extend(name.as_bytes());
    h
}

impl TailZip {
    fn new(path: &Path, entries: &[(String, Vec<u8>)]) -> Self {
        let mut file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .unwrap();
        let mut index = Vec::new();
        let mut offset = 0u64;
        for (name, bytes) in entries {
            let crc = crc32(bytes);
            let header = local_header(name, crc, bytes.len() as u32);
            file.write_all(&header).unwrap();
            file.write_all(bytes).unwrap();
            index.push((name.clone(), crc, bytes.len() as u32, offset as u32));
            offset += (header.len() + bytes.len()) as u64;
        }
        TailZip {
            file,
            entries: index,
            prefix: offset,
        }
    }

    fn set_last(&mut self, name: &str, bytes: &[u8]) {
        self.file.set_len(self.prefix).unwrap();
        self.file.seek(SeekFrom::Start(self.prefix)).unwrap();
        let crc = crc32(bytes);
        let mut tail = local_header(name, crc, bytes.len() as u32);
        tail.extend(bytes);
        let cd_start = self.prefix + tail.len() as u64;
        let mut cd = Vec::new();
        for (n, c, s, o) in &self.entries {
            cd.extend(central_header(n, *c, *s, *o));
        }
        cd.extend(central_header(
            name,
            crc,
            bytes.len() as u32,
            self.prefix as u32,
        ));
        let count = (self.entries.len() + 1) as u16;
        let mut end = Vec::new();
        end.extend(0x0605_4b50u32.to_le_bytes());
        end.extend([0u8; 4]);
        end.extend(count.to_le_bytes());
        end.extend(count.to_le_bytes());
        end.extend((cd.len() as u32).to_le_bytes());
        end.extend((cd_start as u32).to_le_bytes());
        end.extend(0u16.to_le_bytes());
        tail.extend(cd);
        tail.extend(end);
        self.file.write_all(&tail).unwrap();
        self.file.flush().unwrap();
    }
}

#[test]
fn mutated_checkpoint_pickles_never_panic() {
    let dir = scratch("fuzz-pickle");
    let (pkl_name, pkl) = real_pickle();
    let others: Vec<(String, Vec<u8>)> = real_entries()
        .iter()
        .filter(|(n, _)| n != pkl_name)
        .cloned()
        .collect();
    let path = dir.join("mutated.pth");
    let mut zip = TailZip::new(&path, &others);
    // Unmutated, the hand-written zip loads like the original.
    zip.set_last(pkl_name, pkl);
    let sd = read_state_dict(&path, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(sd.len(), real_state_dict().len());
    fuzz("data.pkl", pkl, 200, mutate, |_, bytes| {
        zip.set_last(pkl_name, bytes);
        match read_state_dict(&path, &Device::Cpu) {
            Ok(sd) => names_file(
                validate(&path, sd, &Config::default()),
                &path,
                "refused by validate",
            ),
            Err(e) => names_file(Err::<(), _>(e), &path, "refused on read"),
        }
    });
}

/// Seed 187 of the fuzz above: deleting 7 bytes of the real data.pkl leaves a
/// persistent id tuple of 4 fields, on which candle's reader panicked
/// (`removal index (is 4) should be < len (is 4)`); ours names the tuple.
#[test]
fn pickle_with_short_persistent_id_regression() {
    let dir = scratch("regression-187");
    let (pkl_name, pkl) = real_pickle();
    let mut mutated = pkl.to_vec();
    mutated.drain(4901..4908);
    let path = dir.join("seed-187.pth");
    write_stored_zip(
        &path,
        real_entries().iter().map(|(n, b)| {
            let bytes = if n == pkl_name { &mutated } else { b };
            (n.as_str(), bytes.as_slice())
        }),
    );
    let result = catch_unwind(AssertUnwindSafe(|| read_state_dict(&path, &Device::Cpu)))
        .unwrap_or_else(|p| panic!("read_state_dict panicked: {}", panic_message(&p)));
    let e = err_naming(result, &path, &["corrupt pickle", "persistent id is not"]);
    assert_eq!(weights_path(&e), path);
}

#[test]
fn mutated_config_json_never_panics() {
    let dir = scratch("fuzz-config");
    let path = dir.join(CONFIG_FILE);
    let original = serde_json::to_string_pretty(&Config::default()).unwrap();
    let sd = real_state_dict();
    let weights = checkpoint();
    let mut check = |_, bytes: &[u8]| {
        std::fs::write(&path, bytes).unwrap();
        match read_config(&path) {
            // A config that validates is checked against the real weights.
            Ok(cfg) => names_file(
                validate(&weights, sd.clone(), &cfg),
                &weights,
                "valid config refused by validate",
            ),
            Err(e) => names_file(Err::<(), _>(e), &path, "refused by read_config"),
        }
    };
    fuzz(
        "config.json bytes",
        original.as_bytes(),
        300,
        mutate,
        &mut check,
    );
    fuzz(
        "config.json numbers",
        original.as_bytes(),
        150,
        mutate_numbers,
        &mut check,
    );
}

/// Sets one to three numbers of a JSON document to small or odd values (the model
/// is built for every config that validates, so values stay below ~1000).
fn mutate_numbers(bytes: &mut Vec<u8>, rng: &mut Rng) -> String {
    fn numbers<'a>(v: &'a mut serde_json::Value, out: &mut Vec<&'a mut serde_json::Value>) {
        match v {
            serde_json::Value::Number(_) => out.push(v),
            serde_json::Value::Array(a) => a.iter_mut().for_each(|v| numbers(v, out)),
            serde_json::Value::Object(o) => o.values_mut().for_each(|v| numbers(v, out)),
            _ => {}
        }
    }
    let mut doc: serde_json::Value = serde_json::from_slice(bytes).unwrap();
    let mut done = Vec::new();
    for _ in 0..1 + rng.below(3) {
        let mut all = Vec::new();
        numbers(&mut doc, &mut all);
        let n = all.len();
        let at = rng.below(n);
        let value = [
            0u64, 1, 2, 3, 4, 5, 6, 7, 8, 16, 31, 64, 100, 129, 255, 1000,
        ][rng.below(16)];
        *all.swap_remove(at) = value.into();
        done.push(format!("number {at} := {value}"));
    }
    *bytes = serde_json::to_vec_pretty(&doc).unwrap();
    done.join(", ")
}

#[cfg(unix)]
#[test]
fn config_json_that_is_not_a_regular_file_is_an_error_not_a_default() {
    let released = serde_json::to_string(&Config::default()).unwrap();
    let dir = folder_with_config("config-kinds", &released);
    let config = dir.join(CONFIG_FILE);
    let from_folder = || MCStereo::from_pretrained(dir.to_str().unwrap(), &Device::Cpu);
    std::fs::remove_file(&config).unwrap();
    // Missing: README and `convert` say a model folder holds both files.
    err_naming(from_folder(), &config, &["missing", "mcstereo convert"]);
    // A folder named config.json.
    std::fs::create_dir(&config).unwrap();
    err_naming(from_folder(), &config, &["is a folder, not a regular file"]);
    std::fs::remove_dir(&config).unwrap();
    // A link to /dev/zero (endless, size 0).
    std::os::unix::fs::symlink("/dev/zero", &config).unwrap();
    err_naming(from_folder(), &config, &["is a device, not a regular file"]);
    std::fs::remove_file(&config).unwrap();
    // A FIFO: opening it would wait for a writer for ever.
    let made = std::process::Command::new("mkfifo")
        .arg(&config)
        .status()
        .unwrap();
    assert!(made.success());
    err_naming(from_folder(), &config, &["is a FIFO"]);
    std::fs::remove_file(&config).unwrap();
    // Over the text cap: refused from its size, without reading it.
    let file = std::fs::File::create(&config).unwrap();
    file.set_len(mcstereo::io::MAX_TEXT_BYTES + 1).unwrap();
    err_naming(from_folder(), &config, &["over the limit", "64 MiB"]);
    std::fs::write(&config, &released).unwrap();
    from_folder().unwrap_or_else(|e| panic!("the released config must load: {e}"));
}

/// A sparse 2 GiB .safetensors whose header is garbage is refused from its
/// first bytes: the file is memory-mapped and the header checked before any
/// tensor is read (reading it whole took seconds and 2.1 GB of memory).
#[test]
fn huge_safetensors_with_a_bad_header_is_refused_without_reading_it() {
    let dir = scratch("sparse-safetensors");
    let cases: [(&str, &[u8]); 2] = [
        ("garbage", b"\x10\0\0\0\0\0\0\0not json at all!"),
        // A header that claims far more than the file holds.
        ("claims-more", b"\xff\xff\xff\xff\0\0\0\0{"),
    ];
    for (tag, head) in cases {
        let path = dir.join(format!("{tag}.safetensors"));
        let mut file = std::fs::File::create(&path).unwrap();
        std::io::Write::write_all(&mut file, head).unwrap();
        file.set_len(2 << 30).unwrap();
        drop(file);
        let started = std::time::Instant::now();
        err_naming(
            read_state_dict(&path, &Device::Cpu),
            &path,
            &["not a valid safetensors file"],
        );
        let took = started.elapsed();
        assert!(took.as_secs_f64() < 1.0, "{tag}: took {took:?}");
    }
}
