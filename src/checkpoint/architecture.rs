//! The architecture of a state dict, read off its keys and shapes: which of
//! the original's flags (`--feature_extractor`, `--n_gru_layers`,
//! `--hidden_dims`) built the model that saved it. The rest of the config is
//! what the original fixes (the released [`Config::default`]), save the
//! ConvNeXt widths and depths, which are read off too.

use candle_core::Tensor;

use super::weights::StateDict;
use crate::model::config::{Config, FeatureExtractor, GRU_LEVELS_RANGE};

/// The config of the model that saved `tensors`, or the first key or shape
/// that tells no architecture of the original (a reason to put after the
/// file's name).
pub fn infer(tensors: &StateDict) -> std::result::Result<Config, String> {
    let feature_extractor = extractor(tensors)?;
    let n_gru_layers = gru_levels(tensors)?;
    let mut cfg = Config {
        feature_extractor,
        n_gru_layers,
        hidden_dims: hidden_dims(tensors)?,
        ..Config::default()
    };
    if feature_extractor == FeatureExtractor::ConvNext {
        convnext_backbone(tensors, &mut cfg)?;
    }
    Ok(cfg)
}

/// ConvNeXt's `fnet` starts with the patchify stem, the ResNet's with a 7x7 conv.
fn extractor(tensors: &StateDict) -> std::result::Result<FeatureExtractor, String> {
    const CONVNEXT: &str = "fnet.backbone.stem_0.weight";
    const RESNET: &str = "fnet.conv1.weight";
    match (tensors.contains_key(CONVNEXT), tensors.contains_key(RESNET)) {
        (true, false) => Ok(FeatureExtractor::ConvNext),
        (false, true) => Ok(FeatureExtractor::ResNet),
        (true, true) => Err(format!(
            "holds both {CONVNEXT} (ConvNeXt) and {RESNET} (ResNet)"
        )),
        (false, false) => Err(format!(
            "has no fnet of the original: neither {CONVNEXT} (ConvNeXt) nor {RESNET} (ResNet)"
        )),
    }
}

/// One `context_zqr_convs.{l}` per GRU level.
fn gru_levels(tensors: &StateDict) -> std::result::Result<usize, String> {
    let key = |l: usize| format!("context_zqr_convs.{l}.weight");
    let levels = (0..).take_while(|&l| tensors.contains_key(&key(l))).count();
    if levels == 0 {
        return Err(format!("has no {}", key(0)));
    }
    if !GRU_LEVELS_RANGE.contains(&levels) {
        return Err(format!(
            "holds {}: the original has at most {} GRU levels",
            key(levels - 1),
            GRU_LEVELS_RANGE.end()
        ));
    }
    Ok(levels)
}

/// The hidden widths at 1/4, 1/8 and 1/16: the output channels of gru08,
/// gru16 and gru32, which the original builds at every number of levels.
fn hidden_dims(tensors: &StateDict) -> std::result::Result<[usize; 3], String> {
    let mut dims = [0; 3];
    for (dim, gru) in dims.iter_mut().zip(["gru08", "gru16", "gru32"]) {
        *dim = leading_dim(tensors, &format!("update_block_0.{gru}.convz.weight"))?;
    }
    Ok(dims)
}

/// Stage widths from the convolutions that set them, depths by counting blocks.
fn convnext_backbone(tensors: &StateDict, cfg: &mut Config) -> std::result::Result<(), String> {
    let backbone = "fnet.backbone";
    cfg.backbone_dims = [
        leading_dim(tensors, &format!("{backbone}.stem_0.weight"))?,
        leading_dim(tensors, &format!("{backbone}.stages_1.downsample.1.weight"))?,
    ];
    for (stage, depth) in cfg.backbone_depths.iter_mut().enumerate() {
        let key = |i: usize| format!("{backbone}.stages_{stage}.blocks.{i}.gamma");
        *depth = (0..).take_while(|&i| tensors.contains_key(&key(i))).count();
    }
    Ok(())
}

/// The first dimension of the tensor `key`.
fn leading_dim(tensors: &StateDict, key: &str) -> std::result::Result<usize, String> {
    match tensors.get(key).map(Tensor::dims) {
        Some([first, ..]) => Ok(*first),
        Some(_) => Err(format!("{key} is a scalar")),
        None => Err(format!("has no {key}")),
    }
}
