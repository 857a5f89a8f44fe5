//! Every architecture the original's own flags build (`--feature_extractor`,
//! `--n_gru_layers`, `--hidden_dims`) loads from the `.pth` the original
//! writes and from a converted folder, with its architecture read off the
//! keys, and matches the original stage by stage and end to end on every
//! kernel tier. The fixtures (tests/fixtures/variants, README there) were
//! dumped by the original with seeded weights that tests/common/seeded.rs
//! draws again: their checkpoints are too large to commit.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use common::seeded::{listing, write_pth};
use mcstereo::candle::{DType, Device, Tensor};
use mcstereo::checkpoint::weights::{expected_tensors, inferred_model_tensors};
use mcstereo::verify::{end_to_end, verify, Dump, END_TO_END_MAX_PX};
use mcstereo::{Config, FeatureExtractor, MCStereo};
use mcstereo_kernels::isa::{self, Isa, Tier};

/// The seed `convert/dump_reference.py --random-seed` drew the weights from.
const SEED: u64 = 40;
/// Iterations of every dump: all three update blocks (from 0, 6 and 16)
/// and the drop to one hypothesis at 15.
const ITERS: usize = 17;
/// Iterations whose every stage was dumped: the first of blocks 0 and 2.
const DUMPED: [usize; 2] = [0, 16];

/// A fixture folder, and the architecture the original was built with there
/// (hidden widths from 1/4 on: the original's `--hidden_dims` reversed).
struct Variant {
    name: &'static str,
    extractor: FeatureExtractor,
    levels: usize,
    hidden_dims: [usize; 3],
}

const fn variant(
    name: &'static str,
    extractor: FeatureExtractor,
    levels: usize,
    hidden_dims: [usize; 3],
) -> Variant {
    Variant {
        name,
        extractor,
        levels,
        hidden_dims,
    }
}

impl Variant {
    /// Its config: the flags, the rest as released.
    fn config(&self) -> Config {
        Config {
            feature_extractor: self.extractor,
            n_gru_layers: self.levels,
            hidden_dims: self.hidden_dims,
            ..Config::default()
        }
    }
}

const VARIANTS: [Variant; 4] = [
    variant("resnet-3", FeatureExtractor::ResNet, 3, [128; 3]),
    variant("convnext-2", FeatureExtractor::ConvNext, 2, [128; 3]),
    variant("convnext-1", FeatureExtractor::ConvNext, 1, [128; 3]),
    variant("resnet-2-h64", FeatureExtractor::ResNet, 2, [128, 64, 128]),
];

fn fixture(variant: &Variant) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/variants");
    dir.join(variant.name)
}

/// The variant's checkpoint as the original writes it, made once per test
/// binary in one folder under the target dir that every run rewrites. (A
/// scratch folder held in a static is never dropped: each run left its 312 MB
/// of checkpoints in the temp dir.) Written under a name of this process and
/// renamed, so that a run beside this one never reads half a file.
fn checkpoint(variant: &Variant) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("variants");
    let path = dir.join(format!("{}.pth", variant.name));
    static WRITTEN: std::sync::Mutex<Vec<&str>> = std::sync::Mutex::new(Vec::new());
    let mut written = WRITTEN.lock().unwrap_or_else(|e| e.into_inner());
    if !written.contains(&variant.name) {
        let text = std::fs::read_to_string(fixture(variant).join("state_dict.txt")).unwrap();
        std::fs::create_dir_all(&dir).unwrap();
        let partial = dir.join(format!("{}.pth.{}", variant.name, std::process::id()));
        write_pth(&partial, &listing(&text), SEED);
        std::fs::rename(&partial, &path).unwrap();
        written.push(variant.name);
    }
    path
}

fn assert_architecture(variant: &Variant, cfg: &Config) {
    assert_eq!(cfg.feature_extractor, variant.extractor, "{}", variant.name);
    assert_eq!(cfg.n_gru_layers, variant.levels, "{}", variant.name);
    assert_eq!(cfg.hidden_dims, variant.hidden_dims, "{}", variant.name);
    assert_eq!(
        *cfg,
        variant.config(),
        "{}: the rest as released",
        variant.name
    );
}

#[test]
fn every_variant_loads_from_its_pth_and_from_a_converted_folder() {
    let _alone = common::exclusive();
    for variant in &VARIANTS {
        let pth = checkpoint(variant);
        let model = MCStereo::builder().load(&pth).unwrap();
        assert_architecture(variant, model.config());
        let out = common::bin::scratch(&format!("convert-{}", variant.name));
        let folder = out.join("model");
        mcstereo::checkpoint::convert::convert_with(&pth, &folder, None, false).unwrap();
        let json = std::fs::read_to_string(folder.join("config.json")).unwrap();
        let written: Config = serde_json::from_str(&json).unwrap();
        assert_architecture(variant, &written);
        let from_folder = MCStereo::builder().load(&folder).unwrap();
        assert_architecture(variant, from_folder.config());
        let dump = Dump::open(&fixture(variant)).unwrap();
        let (a, b) = (
            end_to_end(&model, &dump, 3).unwrap(),
            end_to_end(&from_folder, &dump, 3).unwrap(),
        );
        assert_eq!(a.max_abs, b.max_abs, "{}: same weights", variant.name);
    }
}

/// The variant's model on `isa`.
fn model_on(variant: &Variant, isa: Isa) -> MCStereo {
    MCStereo::builder()
        .isa(isa)
        .device(&common::test_device())
        .load(checkpoint(variant))
        .unwrap_or_else(|e| panic!("{}: {e}", variant.name))
}

/// Runs `f` on every variant's model on every kernel tier this CPU has (up
/// to the `MCSTEREO_ISA` cap), checking that every tiered kernel that ran
/// ran on that tier (the ResNet encoders call fewer kernels than ConvNeXt's:
/// tests/parity.rs checks that all of them run).
fn for_each_variant_and_tier(mut f: impl FnMut(&Variant, &MCStereo)) {
    let _alone = common::exclusive();
    let cap = Tier::detect().unwrap_or_else(|e| panic!("{e}")).isa();
    let tiers: Vec<Isa> = match common::test_device().is_cpu() {
        true => Isa::available()
            .into_iter()
            .filter(|&i| i.narrower(cap) == i)
            .collect(),
        false => vec![Isa::Portable],
    };
    for variant in &VARIANTS {
        for &isa in &tiers {
            println!("== {} on kernel tier {isa}", variant.name);
            let model = model_on(variant, isa);
            isa::take_tally();
            f(variant, &model);
            let tally = isa::take_tally();
            let elsewhere: Vec<_> = tally.iter().filter(|(_, at, _)| *at != isa).collect();
            assert!(
                elsewhere.is_empty(),
                "{isa}: kernels ran elsewhere: {elsewhere:?}"
            );
            assert!(!tally.is_empty() || !common::test_device().is_cpu());
        }
    }
}

#[test]
fn every_stage_of_every_variant_matches_the_original() {
    for_each_variant_and_tier(|variant, model| {
        let rows = verify(model, &Dump::open(&fixture(variant)).unwrap()).unwrap();
        for r in &rows {
            println!(
                "{:<24} rel L2 {:.3e}  max abs {:.3e}",
                r.stage, r.rel_l2, r.max_abs
            );
        }
        let failing: Vec<&str> = rows
            .iter()
            .filter(|r| !r.passes())
            .map(|r| r.stage.as_str())
            .collect();
        assert!(
            failing.is_empty(),
            "{}: stages off: {failing:?}",
            variant.name
        );
        let mut expected: Vec<String> = ["fnet left", "fnet right", "correlation volume"]
            .map(String::from)
            .to_vec();
        expected.push("initial top-k".into());
        for l in 0..variant.levels {
            expected.extend((0..2).map(|j| format!("cnet_{l}_{j}")));
        }
        for i in DUMPED {
            let levels = (0..variant.levels).map(|l| format!("net{l}"));
            let stages = ["lookup", "delta cost", "mask", "upsampled", "next top-k"]
                .map(String::from)
                .into_iter()
                .chain(levels)
                .filter(|s| i + 1 < ITERS || s != "next top-k");
            expected.extend(stages.map(|s| format!("it{i:02}_{s}")));
        }
        let mut seen: Vec<&str> = rows.iter().map(|r| r.stage.as_str()).collect();
        let mut expected: Vec<&str> = expected.iter().map(String::as_str).collect();
        seen.sort_unstable();
        expected.sort_unstable();
        assert_eq!(seen, expected, "{}", variant.name);
    });
}

#[test]
fn every_variant_runs_end_to_end_as_the_original() {
    for_each_variant_and_tier(|variant, model| {
        let e2e = end_to_end(model, &Dump::open(&fixture(variant)).unwrap(), ITERS).unwrap();
        println!(
            "{}: max diff {:.3e} px, median {:.3e} px, {:.4}% within 0.01 px",
            variant.name,
            e2e.max_abs,
            e2e.median_abs,
            e2e.within_0_01 * 100.0
        );
        assert_eq!(e2e.hypotheses_differing.len(), ITERS);
        assert!(
            e2e.hypotheses_differing.iter().all(|&n| n == 0),
            "{}: picks differ: {:?}",
            variant.name,
            e2e.hypotheses_differing
        );
        assert!(e2e.within_0_01 >= 0.999, "{}", variant.name);
        assert!(
            e2e.max_abs <= END_TO_END_MAX_PX,
            "{}: {:.3e} px",
            variant.name,
            e2e.max_abs
        );
    });
}

/// The original's state dict of `variant`, keyed without `module.`: every
/// float tensor of the listing it wrote, zeros.
fn zeros_of(variant: &Variant) -> HashMap<String, Tensor> {
    let text = std::fs::read_to_string(fixture(variant).join("state_dict.txt")).unwrap();
    listing(&text)
        .into_iter()
        .filter(|e| e.float)
        .map(|e| {
            let key = e.key.strip_prefix("module.").unwrap().to_owned();
            (
                key,
                Tensor::zeros(e.shape, DType::F32, &Device::Cpu).unwrap(),
            )
        })
        .collect()
}

/// The schema of every variant's architecture is the original's state dict:
/// every key and shape of the listing the original wrote, but for
/// `num_batches_tracked` and the `norm3` aliases the loader accepts beside it.
#[test]
fn the_schema_of_every_variant_is_the_original_state_dict() {
    for variant in &VARIANTS {
        let schema: BTreeMap<String, Vec<usize>> = expected_tensors(&variant.config())
            .into_iter()
            .map(|(k, s)| (k, s.dims().to_vec()))
            .collect();
        let original: BTreeMap<String, Vec<usize>> = zeros_of(variant)
            .into_iter()
            .filter(|(k, _)| !k.contains(".norm3."))
            .map(|(k, t)| (k, t.dims().to_vec()))
            .collect();
        assert_eq!(schema, original, "{}", variant.name);
    }
}

/// The reason a state dict is refused when its architecture is read off it:
/// one short line, whether no architecture fits or one does but for a tensor.
fn refusal(tensors: HashMap<String, Tensor>) -> String {
    let e = inferred_model_tensors(Path::new("x.pth"), tensors, false).unwrap_err();
    let message = e.to_string();
    assert!(!message.contains('\n'), "one line: {message}");
    assert!(
        message.len() < 300,
        "short: {} chars: {message}",
        message.len()
    );
    message
}

#[test]
fn a_state_dict_that_fits_no_architecture_is_refused_naming_the_key() {
    let base = zeros_of(&VARIANTS[3]);
    let zeros = |shape: &[usize]| Tensor::zeros(shape, DType::F32, &Device::Cpu).unwrap();
    let mut no_fnet = base.clone();
    no_fnet.retain(|k, _| !k.starts_with("fnet."));
    let says = refusal(no_fnet);
    assert!(
        says.contains("matches no architecture of MC-Stereo"),
        "{says}"
    );
    assert!(
        says.contains(
            "neither fnet.backbone.stem_0.weight (ConvNeXt) nor fnet.conv1.weight (ResNet)"
        ),
        "{says}"
    );
    let mut shape = base.clone();
    shape.insert("fnet.layer2.0.conv1.weight".into(), zeros(&[96, 65, 3, 3]));
    let says = refusal(shape);
    assert!(
        says.contains(
            "fnet.layer2.0.conv1.weight has shape [96, 65, 3, 3], expected [96, 64, 3, 3]"
        ),
        "{says}"
    );
    assert!(
        says.contains("does not match the MC-Stereo model it reads as (resnet, 2 GRU levels, hidden dims 128/64/128)"),
        "{says}"
    );
    let mut missing = base.clone();
    missing.remove("cnet.layer4.1.norm2.running_var");
    let says = refusal(missing);
    assert!(
        says.contains("1 missing tensors: cnet.layer4.1.norm2.running_var"),
        "{says}"
    );
    let mut extra = base.clone();
    extra.insert("head.weight".into(), zeros(&[1, 8]));
    assert!(refusal(extra).contains("1 unexpected tensors: head.weight"));
    let mut four = base.clone();
    for l in [2, 3] {
        four.insert(
            format!("context_zqr_convs.{l}.weight"),
            zeros(&[384, 128, 3, 3]),
        );
    }
    let says = refusal(four);
    assert!(
        says.contains("it holds context_zqr_convs.3.weight: the original has at most 3 GRU levels"),
        "{says}"
    );
}

/// Through the loader, as a user meets it: one line naming the file and the key.
#[test]
fn the_loader_refuses_another_network_in_one_line() {
    let dir = common::bin::scratch("no-architecture");
    let path = dir.join("other.safetensors");
    let other: HashMap<String, Tensor> = [(
        "module.encoder.conv1.weight".to_owned(),
        Tensor::zeros((8, 3, 3, 3), DType::F32, &Device::Cpu).unwrap(),
    )]
    .into();
    mcstereo::candle::safetensors::save(&other, &path).unwrap();
    let e = MCStereo::builder().load(&path).unwrap_err().to_string();
    assert!(e.contains(&path.display().to_string()), "{e}");
    assert!(e.contains("neither fnet.backbone.stem_0.weight"), "{e}");
    assert!(
        !e.contains('\n') && e.len() < 300 + path.as_os_str().len(),
        "{e}"
    );
}

/// A Middlebury scene folder of case-b's pair with a constant ground truth
/// (PFM: header, then rows of little-endian float32).
fn middlebury_scene(root: &Path) {
    let scene = root.join("Pair");
    std::fs::create_dir_all(&scene).unwrap();
    for (side, name) in [("left", "im0.png"), ("right", "im1.png")] {
        let png = common::fixture_path("case-b", &format!("{side}.png"));
        std::fs::copy(png, scene.join(name)).unwrap();
    }
    let mut pfm = b"Pf\n160 96\n-1.0\n".to_vec();
    pfm.extend((0..96 * 160).flat_map(|_| 20f32.to_le_bytes()));
    std::fs::write(scene.join("disp0GT.pfm"), pfm).unwrap();
}

/// The commands a user runs on a checkpoint of another architecture take it
/// as they take the released one: convert reads its architecture, verify
/// passes it on the original's dump, infer, eval and bench run it.
#[test]
fn the_cli_converts_verifies_and_runs_a_resnet_checkpoint() {
    use common::bin::{assert_ok, mcstereo, s};
    let variant = &VARIANTS[3];
    let pth = checkpoint(variant);
    let dir = common::bin::scratch("cli-resnet");
    let folder = dir.join("model");
    assert_ok(&mcstereo(&["convert", s(&pth), s(&folder)]));
    let written = std::fs::read_to_string(folder.join("config.json")).unwrap();
    assert!(
        written.contains("\"feature_extractor\": \"resnet\""),
        "{written}"
    );
    let dumps = fixture(variant);
    let o = mcstereo(&["verify", "--dumps", s(&dumps), "--weights", s(&folder)]);
    assert_ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("end to end (17 iterations)"), "{stdout}");
    assert_ok(&common::bin::infer_case_b(
        &folder,
        &dir.join("d.npy"),
        "2",
        &[],
    ));
    let root = dir.join("middlebury");
    middlebury_scene(&root);
    let eval = common::bin::eval_middlebury_args(&root, &folder);
    let o = mcstereo(&eval);
    assert_ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("\"images\":1"));
    let bench = [
        "bench",
        "--weights",
        s(&pth),
        "--height",
        "64",
        "--width",
        "96",
    ];
    assert_ok(&mcstereo(
        &[&bench[..], &["--iters", "2", "--repeats", "1"]].concat(),
    ));
}
