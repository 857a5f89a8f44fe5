//! The tensors a checkpoint must hold for a [`Config`]: names as the original's
//! modules spell them (`fnet.backbone.stages_1.downsample.0.weight`), shapes from
//! the config. Worked out from the config alone, so checking a file costs no
//! model construction (building one just to record what it asks for spent a
//! third of the load time transforming weights). A test builds the model with a
//! recording VarBuilder and checks that it asks for exactly these tensors, but
//! for those the original builds and never runs with fewer than 3 GRU levels
//! (gru16, gru32, the ResNet `cnet`'s deeper layers), which a checkpoint holds.

use std::collections::BTreeMap;

use candle_core::Shape;

use crate::model::config::{Config, FeatureExtractor, UpdateBlockConfig};
use crate::model::resnet::{self, FEATURE_WIDTH, LAYER_WIDTHS, STEM_WIDTH};
use crate::model::update::gru_inputs;

/// Widths the original fixes in `core/update.py` rather than deriving from its
/// arguments (mirrored in `model::update`).
const CORR_HIDDEN: usize = 32;
const MOTION_HIDDEN: usize = 64;
const MOTION_OUT: usize = 128;
const HEAD_HIDDEN: usize = 256;
/// The depthwise kernel of a ConvNeXt block and the 4x4 patchify stem.
const DW_KERNEL: usize = 7;
const STEM_KERNEL: usize = 4;

/// Every tensor the model built from `cfg` reads, with its shape (all float32).
pub fn expected_tensors(cfg: &Config) -> BTreeMap<String, Shape> {
    let mut tensors = BTreeMap::new();
    let mut s = Schema {
        tensors: &mut tensors,
        prefix: String::new(),
    };
    match cfg.feature_extractor {
        FeatureExtractor::ConvNext => {
            s.sub("fnet", |s| fnet(s, cfg));
            s.sub("cnet", |s| cnet(s, cfg));
        }
        FeatureExtractor::ResNet => {
            s.sub("fnet", basic_encoder);
            s.sub("cnet", |s| multi_basic_encoder(s, cfg));
        }
    }
    for (l, &h) in cfg.hidden_dims[..cfg.n_gru_layers].iter().enumerate() {
        s.sub(&format!("context_zqr_convs.{l}"), |s| {
            s.conv(h, 3 * h, 3, true)
        });
    }
    for (i, &block) in cfg.update_blocks.iter().enumerate() {
        s.sub(&format!("update_block_{i}"), |s| {
            update_block(s, cfg, block)
        });
    }
    tensors
}

/// Where new tensors go: the map being filled, under one module path.
struct Schema<'a> {
    tensors: &'a mut BTreeMap<String, Shape>,
    prefix: String,
}

impl Schema<'_> {
    /// Runs `f` on the submodule at `path` (`"mask.0"`).
    fn sub(&mut self, path: &str, f: impl FnOnce(&mut Schema)) {
        let prefix = match self.prefix.as_str() {
            "" => path.to_owned(),
            p => format!("{p}.{path}"),
        };
        f(&mut Schema {
            tensors: &mut *self.tensors,
            prefix,
        });
    }

    fn tensor(&mut self, name: &str, shape: impl Into<Shape>) {
        self.tensors
            .insert(format!("{}.{name}", self.prefix), shape.into());
    }

    fn conv(&mut self, c_in: usize, c_out: usize, k: usize, bias: bool) {
        self.tensor("weight", (c_out, c_in, k, k));
        if bias {
            self.tensor("bias", c_out);
        }
    }

    /// LayerNorm: a scale and a shift per channel.
    fn norm(&mut self, c: usize) {
        self.tensor("weight", c);
        self.tensor("bias", c);
    }

    fn batch_norm(&mut self, c: usize) {
        self.norm(c);
        self.tensor("running_mean", c);
        self.tensor("running_var", c);
    }

    fn linear(&mut self, c_in: usize, c_out: usize) {
        self.tensor("weight", (c_out, c_in));
        self.tensor("bias", c_out);
    }
}

fn fnet(s: &mut Schema, cfg: &Config) {
    let [d0, d1] = cfg.backbone_dims;
    s.sub("backbone", |s| backbone(s, cfg));
    s.sub("deconv8_4.0", |s| s.tensor("weight", (d1, d0, 4, 4)));
    s.sub("conv1.0", |s| s.conv(2 * d0, d1, 3, false));
}

/// The first two stages of timm's `convnext_base`.
fn backbone(s: &mut Schema, cfg: &Config) {
    let [d0, d1] = cfg.backbone_dims;
    s.sub("stem_0", |s| s.conv(3, d0, STEM_KERNEL, true));
    s.sub("stem_1", |s| s.norm(d0));
    s.sub("stages_1.downsample.0", |s| s.norm(d0));
    s.sub("stages_1.downsample.1", |s| s.conv(d0, d1, 2, true));
    for (stage, (&dim, &depth)) in cfg
        .backbone_dims
        .iter()
        .zip(&cfg.backbone_depths)
        .enumerate()
    {
        for i in 0..depth {
            s.sub(&format!("stages_{stage}.blocks.{i}"), |s| {
                convnext_block(s, dim)
            });
        }
    }
}

fn convnext_block(s: &mut Schema, dim: usize) {
    s.tensor("gamma", dim);
    s.sub("conv_dw", |s| {
        s.tensor("weight", (dim, 1, DW_KERNEL, DW_KERNEL));
        s.tensor("bias", dim);
    });
    s.sub("norm", |s| s.norm(dim));
    s.sub("mlp.fc1", |s| s.linear(dim, 4 * dim));
    s.sub("mlp.fc2", |s| s.linear(4 * dim, dim));
}

fn cnet(s: &mut Schema, cfg: &Config) {
    let [_, d1] = cfg.backbone_dims;
    let [h0, h1, h2] = cfg.hidden_dims;
    s.sub("backbone", |s| backbone(s, cfg));
    s.sub("conv1", |s| s.conv(d1, h1, 3, true));
    s.sub("layer.0", |s| residual_block(s, (d1, h2, 2), true));
    s.sub("layer.1", |s| residual_block(s, (h2, h2, 1), true));
    output_heads(s, "outputs04", (h0, h0), true);
    output_heads(s, "outputs08", (h1, h1), true);
    output_heads(s, "outputs16", (h2, h2), false);
}

/// `{name}.{0,1}`: a batch-norm ResidualBlock (`c_in` wide) when
/// `with_block`, then a 3x3 conv to `c_out`.
fn output_heads(s: &mut Schema, name: &str, (c_in, c_out): (usize, usize), with_block: bool) {
    for j in 0..2 {
        if with_block {
            s.sub(&format!("{name}.{j}.0"), |s| {
                residual_block(s, (c_in, c_in, 1), true)
            });
            s.sub(&format!("{name}.{j}.1"), |s| s.conv(c_in, c_out, 3, true));
        } else {
            s.sub(&format!("{name}.{j}"), |s| s.conv(c_in, c_out, 3, true));
        }
    }
}

/// RAFT's ResidualBlock, with batch norm (`batch`) or with instance norm,
/// which has no tensors; a projection when the shape changes. Its `norm3` is
/// stored again as `downsample.1` and is not listed here.
fn residual_block(s: &mut Schema, (c_in, c_out, stride): (usize, usize, usize), batch: bool) {
    let norm = |s: &mut Schema, name: &str| {
        if batch {
            s.sub(name, |s| s.batch_norm(c_out));
        }
    };
    s.sub("conv1", |s| s.conv(c_in, c_out, 3, true));
    norm(s, "norm1");
    s.sub("conv2", |s| s.conv(c_out, c_out, 3, true));
    norm(s, "norm2");
    if c_in != c_out || stride != 1 {
        s.sub("downsample.0", |s| s.conv(c_in, c_out, 1, true));
        norm(s, "downsample.1");
    }
}

/// The stem and `layer1..layer3` that both ResNet encoders start with.
fn resnet_trunk(s: &mut Schema, batch: bool) {
    s.sub("conv1", |s| {
        s.conv(3, STEM_WIDTH, resnet::STEM_KERNEL, true)
    });
    if batch {
        s.sub("norm1", |s| s.batch_norm(STEM_WIDTH));
    }
    let mut c_in = STEM_WIDTH;
    for (i, &dim) in LAYER_WIDTHS.iter().enumerate() {
        let stride = resnet::layer_stride(i);
        s.sub(&format!("layer{}.0", i + 1), |s| {
            residual_block(s, (c_in, dim, stride), batch)
        });
        s.sub(&format!("layer{}.1", i + 1), |s| {
            residual_block(s, (dim, dim, 1), batch)
        });
        c_in = dim;
    }
}

/// The ResNet `fnet`: `BasicEncoder` with instance norm.
fn basic_encoder(s: &mut Schema) {
    resnet_trunk(s, false);
    s.sub("conv2", |s| s.conv(LAYER_WIDTHS[2], FEATURE_WIDTH, 1, true));
}

/// The ResNet `cnet`: `MultiBasicEncoder` with batch norm, every layer and
/// head the original builds (it runs those of the first `n_gru_layers` levels).
fn multi_basic_encoder(s: &mut Schema, cfg: &Config) {
    let width = LAYER_WIDTHS[2];
    let [h0, h1, h2] = cfg.hidden_dims;
    resnet_trunk(s, true);
    for layer in ["layer4", "layer5"] {
        s.sub(&format!("{layer}.0"), |s| {
            residual_block(s, (width, width, 2), true)
        });
        s.sub(&format!("{layer}.1"), |s| {
            residual_block(s, (width, width, 1), true)
        });
    }
    output_heads(s, "outputs08", (width, h0), true);
    output_heads(s, "outputs16", (width, h1), true);
    output_heads(s, "outputs32", (width, h2), false);
}

fn update_block(s: &mut Schema, cfg: &Config, block: UpdateBlockConfig) {
    let [h0, h1, h2] = cfg.hidden_dims;
    let window = (2 * block.radius + 1) * block.peaks;
    let [gru08_in, gru16_in, gru32_in] = gru_inputs(cfg);
    s.sub("encoder", |s| {
        s.sub("convc1", |s| {
            s.conv(cfg.corr_levels * window, CORR_HIDDEN, 1, true)
        });
        s.sub("convc2", |s| s.conv(CORR_HIDDEN, MOTION_HIDDEN, 3, true));
        s.sub("convd1", |s| s.conv(block.peaks, MOTION_HIDDEN, 7, true));
        s.sub("convd2", |s| s.conv(MOTION_HIDDEN, MOTION_HIDDEN, 3, true));
        s.sub("conv", |s| {
            s.conv(2 * MOTION_HIDDEN, MOTION_OUT - block.peaks, 3, true)
        });
    });
    for (name, hidden, input) in [
        ("gru08", h0, gru08_in),
        ("gru16", h1, gru16_in),
        ("gru32", h2, gru32_in),
    ] {
        for gate in ["convz", "convr", "convq"] {
            s.sub(&format!("{name}.{gate}"), |s| {
                s.conv(hidden + input, hidden, 3, true)
            });
        }
    }
    s.sub("local_cost_head.conv1", |s| {
        s.conv(h0, HEAD_HIDDEN, 3, true)
    });
    s.sub("local_cost_head.conv2", |s| {
        s.conv(HEAD_HIDDEN, window, 3, true)
    });
    let mask_channels = 9 * cfg.factor() * cfg.factor();
    s.sub("mask.0", |s| s.conv(h0, HEAD_HIDDEN, 3, true));
    s.sub("mask.2", |s| s.conv(HEAD_HIDDEN, mask_channels, 1, true));
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use candle_core::{DType, Device, Tensor};
    use candle_nn::var_builder::{SimpleBackend, VarBuilder};

    use super::*;
    use crate::model::config::Stage;
    use crate::model::Network;

    /// A VarBuilder backend that notes every tensor the model asks for.
    #[derive(Clone, Default)]
    struct Recorder(Arc<Mutex<BTreeMap<String, Shape>>>);

    impl SimpleBackend for Recorder {
        fn get(
            &self,
            s: Shape,
            name: &str,
            _: candle_nn::Init,
            dtype: DType,
            dev: &Device,
        ) -> candle_core::Result<Tensor> {
            self.0.lock().unwrap().insert(name.to_owned(), s.clone());
            Tensor::zeros(s, dtype, dev)
        }

        fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
            candle_core::bail!("{name}: the model must ask for tensors with a shape")
        }

        fn contains_tensor(&self, _: &str) -> bool {
            true
        }
    }

    fn asked_for(cfg: &Config) -> BTreeMap<String, Shape> {
        let recorder = Recorder::default();
        let vb = VarBuilder::from_backend(Box::new(recorder.clone()), DType::F32, Device::Cpu);
        Network::new(cfg, mcstereo_kernels::isa::Tier::PORTABLE, vb).unwrap();
        let seen = recorder.0.lock().unwrap().clone();
        seen
    }

    #[test]
    fn schema_is_what_the_model_reads() {
        assert_eq!(
            expected_tensors(&Config::default()),
            asked_for(&Config::default())
        );
    }

    /// With fewer GRU levels, or the ResNet encoders, the model reads what
    /// the schema lists but for the modules the original builds and never
    /// runs: gru16 and gru32 past the levels, and the ResNet `cnet`'s deeper
    /// layers and heads.
    #[test]
    fn the_model_reads_the_schema_but_the_modules_the_original_never_runs() {
        use crate::model::config::FeatureExtractor::{ConvNext, ResNet};
        let unused = |extractor, levels: usize| -> Vec<&str> {
            let mut unused = Vec::new();
            if levels < 3 {
                unused.push(".gru32.");
                unused.push(match extractor {
                    ResNet => "cnet.layer5.",
                    ConvNext => "cnet.layer.",
                });
                unused.push(match extractor {
                    ResNet => "cnet.outputs32.",
                    ConvNext => "cnet.outputs16.",
                });
            }
            if levels < 2 {
                unused.push(".gru16.");
                unused.push(match extractor {
                    ResNet => "cnet.layer4.",
                    ConvNext => "cnet.conv1.",
                });
                unused.push(match extractor {
                    ResNet => "cnet.outputs16.",
                    ConvNext => "cnet.outputs08.",
                });
            }
            unused
        };
        for extractor in [ConvNext, ResNet] {
            for levels in 1..=3 {
                let cfg = Config {
                    feature_extractor: extractor,
                    n_gru_layers: levels,
                    hidden_dims: [128, 64, 128],
                    ..Config::default()
                };
                let mut schema = expected_tensors(&cfg);
                let prefixes = unused(extractor, levels);
                schema.retain(|k, _| !prefixes.iter().any(|p| format!(".{k}").contains(p)));
                assert_eq!(schema, asked_for(&cfg), "{extractor:?}, {levels} levels");
            }
        }
    }

    #[test]
    fn schema_follows_a_non_default_config() {
        let cfg = Config {
            hidden_dims: [64, 96, 32],
            backbone_dims: [32, 48],
            backbone_depths: [1, 2],
            peaks: 2,
            update_blocks: vec![UpdateBlockConfig {
                radius: 3,
                peaks: 2,
            }],
            schedule: vec![Stage {
                first_iteration: 0,
                radius: 3,
                peaks_kept: 2,
                update_block: 0,
            }],
            ..Config::default()
        };
        let schema = expected_tensors(&cfg);
        assert_eq!(schema, asked_for(&cfg));
        assert_eq!(
            schema["update_block_0.encoder.convc1.weight"].dims(),
            &[32, 2 * 7 * 2, 1, 1]
        );
    }
}
