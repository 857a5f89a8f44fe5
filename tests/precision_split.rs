//! The per-layer precision split of `fnet` (docs/parity.md, "Precision
//! split, layer by layer"): a split that names every layer, each by its
//! checkpoint name, gives the float64 model's bits; the empty split gives the
//! float32 model's; `split:volume` gives `mixed`'s; and each layer named alone
//! changes the features, so every name reaches its layer.

mod common;

use common::{fixture_path, load};
use mcstereo::candle::Tensor;
use mcstereo::verify::{end_to_end, END_TO_END_MAX_PX};
use mcstereo::{Config, FnetLayer, MCStereo, Precision};

fn model(precision: &str) -> MCStereo {
    let cfg = Config {
        feature_precision: precision.parse().unwrap(),
        ..Config::default()
    };
    let path = fixture_path("case-a", "checkpoint.pth");
    MCStereo::builder().config(cfg).load(&path).unwrap()
}

fn bits(t: &Tensor) -> Vec<u64> {
    let t = t
        .flatten_all()
        .unwrap()
        .to_dtype(mcstereo::candle::DType::F64);
    let values: Vec<f64> = t.unwrap().to_vec1().unwrap();
    values.into_iter().map(f64::to_bits).collect()
}

/// The left image's features and the disparity of case-b after 3 iterations.
fn outputs(model: &MCStereo) -> (Vec<u64>, Vec<u64>) {
    let (left, right) = (load("case-b", "image_left"), load("case-b", "image_right"));
    let features = model.features(&left).unwrap();
    (
        bits(&features),
        bits(&model.disparity(&left, &right, 3).unwrap()),
    )
}

fn every_layer() -> Vec<FnetLayer> {
    FnetLayer::all(Config::default().backbone_depths)
}

#[test]
fn splits_of_all_and_of_no_layers_are_f64_and_f32_bit_for_bit() {
    let _alone = common::exclusive();
    let names: Vec<String> = every_layer().iter().map(|l| l.name()).collect();
    let all = format!("split:{}", names.join(","));
    assert_eq!(names.len(), 11, "{all}");
    for (split, same_as) in [
        (all.as_str(), "f64"),
        ("split:", "f32"),
        ("split:volume", "mixed"),
    ] {
        let (ours, theirs) = (model(split), model(same_as));
        assert_eq!(ours.feature_dtype(), theirs.feature_dtype(), "{split}");
        assert!(
            outputs(&ours) == outputs(&theirs),
            "{split} is not {same_as}"
        );
    }
}

#[test]
fn each_layer_named_alone_changes_the_features() {
    let _alone = common::exclusive();
    let (f32_features, _) = outputs(&model("f32"));
    for layer in every_layer() {
        if layer == FnetLayer::Volume {
            continue;
        }
        let split = format!("split:{}", layer.name());
        let (features, _) = outputs(&model(&split));
        assert!(features != f32_features, "{split} gave f32's features");
    }
}

#[test]
fn a_split_names_itself_and_refuses_blocks_the_encoder_lacks() {
    let p: Precision = "split:stages_1.blocks.2,conv1,stem".parse().unwrap();
    assert_eq!(p.name(), "split:stem,stages_1.blocks.2,conv1");
    assert_eq!(serde_json::to_value(p).unwrap(), p.name());
    let cfg = Config {
        feature_precision: "split:stages_1.blocks.3".parse().unwrap(),
        ..Config::default()
    };
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("names stages_1.blocks.3"), "{e}");
    let e = "split:stem_0".parse::<Precision>().unwrap_err().to_string();
    assert!(e.contains("unknown fnet layer 'stem_0'"), "{e}");
}

/// tests/parity.rs holds the default precision to the original on every
/// tier; f64, which stays selectable, must keep every pick there too.
#[test]
fn f64_keeps_every_pick_of_both_cases_on_every_tier() {
    let _alone = common::exclusive();
    let path = fixture_path("case-a", "checkpoint.pth");
    for isa in mcstereo::Isa::available() {
        let builder = MCStereo::builder().isa(isa).precision(Precision::F64);
        let model = builder.load(&path).unwrap();
        for (case, iters) in [("case-a", 32), ("case-b", 10)] {
            let e2e = end_to_end(&model, &common::dump(case), iters).unwrap();
            let differing = &e2e.hypotheses_differing;
            assert!(
                differing.iter().all(|&n| n == 0),
                "{isa} {case}: {differing:?}"
            );
            assert!(
                e2e.max_abs <= END_TO_END_MAX_PX,
                "{isa} {case}: {}",
                e2e.max_abs
            );
            assert!(e2e.passes(), "{isa} {case}");
        }
    }
}
