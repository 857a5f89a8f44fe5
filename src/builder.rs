//! [`Builder`]: how a model is loaded with options, from a folder, a file, a
//! hub id or a VarBuilder. Every option is checked before a weight is read.

use std::path::Path;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;

use crate::checkpoint::pretrained::{read_config, resolve};
use crate::checkpoint::weights::{inferred_model_tensors, model_tensors, StateDict};
use crate::error::{Error, Result};
use crate::model::config::{Config, Precision};
use crate::model::{check_threads, Network};
use crate::stereo::MCStereo;
use mcstereo_kernels::isa::{self, Isa, Tier};

/// Options for loading an [`MCStereo`]; made by [`MCStereo::builder`].
///
/// ```no_run
/// # fn main() -> mcstereo::Result<()> {
/// use mcstereo::Isa;
/// use mcstereo::{MCStereo, Precision};
/// let model = MCStereo::builder()
///     .threads(4)
///     .precision(Precision::F32)
///     .isa(Isa::Avx2)
///     .load("sceneflow.pth")?;
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct Builder {
    device: Device,
    threads: Option<usize>,
    precision: Option<Precision>,
    isa: Option<Isa>,
    config: Option<Config>,
    allow_nonfinite: bool,
    max_pixels: Option<usize>,
}

impl Default for Builder {
    fn default() -> Self {
        Self {
            device: Device::Cpu,
            threads: None,
            precision: None,
            isa: None,
            config: None,
            allow_nonfinite: false,
            max_pixels: None,
        }
    }
}

impl Builder {
    /// The device the weights are loaded on and the model runs on.
    pub fn device(mut self, device: &Device) -> Self {
        self.device = device.clone();
        self
    }

    /// Loads and runs the model on a pool of `threads` threads of its own:
    /// the weight transforms, and every kernel, GEMM and element-wise op of a
    /// forward pass. Without it the model loads and runs
    /// on the caller's rayon pool (rayon's global pool: one thread per logical
    /// CPU, or `RAYON_NUM_THREADS`). No environment variable is read or set.
    /// The count must be between 1 and [`crate::max_threads`].
    pub fn threads(mut self, threads: usize) -> Self {
        self.threads = Some(threads);
        self
    }

    /// The precision of the feature encoder and the volume, whatever the
    /// folder's config.json says (see [`Precision`]).
    pub fn precision(mut self, precision: Precision) -> Self {
        self.precision = Some(precision);
        self
    }

    /// The SIMD tier of the CPU kernels: an error if this CPU lacks it,
    /// capped by `MCSTEREO_ISA` (default: the cap, else the CPU's widest).
    /// The result is [`MCStereo::isa`].
    pub fn isa(mut self, isa: Isa) -> Self {
        self.isa = Some(isa);
        self
    }

    /// The architecture a single weights file is checked against, instead of
    /// the one read off its keys and shapes (the original's
    /// `--feature_extractor`, `--n_gru_layers` and `--hidden_dims`; the rest
    /// as released). A folder's config.json is its own: giving both is an error.
    pub fn config(mut self, config: Config) -> Self {
        self.config = Some(config);
        self
    }

    /// Loads weights that hold NaN or infinite values, which are refused by
    /// default: one such value in an early layer gives wrong disparities
    /// without any error.
    pub fn allow_nonfinite(mut self, allow: bool) -> Self {
        self.allow_nonfinite = allow;
        self
    }

    /// Refuses pairs whose padded size exceeds `max_pixels` pixels, instead
    /// of those whose estimated peak memory exceeds what the process may take
    /// (the default: see [`MCStereo::check_fits`]).
    pub fn max_pixels(mut self, max_pixels: usize) -> Self {
        self.max_pixels = Some(max_pixels);
        self
    }

    /// Loads the weights of `source`: a model folder, a `.pth` or
    /// `.safetensors` file, or a hub id (see [`MCStereo::from_pretrained`]).
    pub fn load(self, source: impl AsRef<Path>) -> Result<MCStereo> {
        self.check_options()?;
        let (weights, config_file) = resolve(source.as_ref())?;
        let cfg = match (&config_file, &self.config) {
            (Some(path), Some(_)) => {
                return Err(Error::config(
                    path,
                    "a model folder has its own config.json; a config was also given",
                ))
            }
            (Some(path), None) => Some(read_config(path)?),
            (None, cfg) => cfg.clone(),
        };
        self.load_file(&weights, cfg)
            .map_err(|e| blame_config(e, config_file.as_deref()))
    }

    /// Loads the weights of a checkpoint's bytes (say, from the network): a
    /// `.pth` or a `.safetensors`, told apart by their first bytes, checked
    /// against the config given with [`Builder::config`], else the one read
    /// off them, as a single weights file is. `source` names them in errors
    /// (a file name, or `<bytes>`).
    pub fn load_bytes(self, bytes: &[u8], source: impl AsRef<Path>) -> Result<MCStereo> {
        self.check_options()?;
        let source = source.as_ref();
        self.load_tensors(source, self.config.clone(), || {
            crate::checkpoint::weights::decode_state_dict(bytes, source, &self.device)
        })
    }

    /// Builds the model from a VarBuilder whose paths spell the checkpoint
    /// keys without `module.` (for example [`crate::checkpoint::weights::random`]).
    pub fn build(self, vb: VarBuilder) -> Result<MCStereo> {
        self.check_options()?;
        let cfg = self.with_precision(self.config.clone().unwrap_or_default());
        self.finish(&cfg, vb)
    }

    fn load_file(&self, weights: &Path, cfg: Option<Config>) -> Result<MCStereo> {
        self.load_tensors(weights, cfg, || {
            crate::checkpoint::weights::read_state_dict(weights, &self.device)
        })
    }

    /// The model of `cfg`, or of the architecture the tensors show without
    /// one, with the tensors `read` gives, of `source`.
    fn load_tensors(
        &self,
        source: &Path,
        cfg: Option<Config>,
        read: impl FnOnce() -> Result<StateDict>,
    ) -> Result<MCStereo> {
        let (cfg, tensors) = match cfg {
            Some(cfg) => {
                // Before the weights: a config that describes no model has no schema to check.
                cfg.validate()?;
                let tensors = model_tensors(source, read()?, &cfg, self.allow_nonfinite)?;
                (cfg, tensors)
            }
            None => inferred_model_tensors(source, read()?, self.allow_nonfinite)?,
        };
        let cfg = self.with_precision(cfg);
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &self.device);
        self.finish(&cfg, vb)
    }

    fn finish(&self, cfg: &Config, vb: VarBuilder) -> Result<MCStereo> {
        let net = match self.threads {
            Some(threads) => Network::new_on_threads(cfg, self.tier()?, vb, threads),
            None => Network::new(cfg, self.tier()?, vb),
        };
        Ok(MCStereo::from_network(net?, self.max_pixels))
    }

    fn check_options(&self) -> Result<()> {
        self.tier()?;
        self.threads.map_or(Ok(()), check_threads)
    }

    fn tier(&self) -> Result<Tier> {
        isa::resolve(self.isa).map_err(|e| Error::input(e.to_string()))
    }

    fn with_precision(&self, cfg: Config) -> Config {
        match self.precision {
            Some(feature_precision) => Config {
                feature_precision,
                ..cfg
            },
            None => cfg,
        }
    }
}

/// A folder's weights that do not fit its config.json: the error names both.
fn blame_config(e: Error, config_file: Option<&Path>) -> Error {
    match (config_file, e) {
        (Some(config), Error::Weights { path, message }) => Error::weights(
            path,
            format!(
                "{message} (the model was built from {}: does it belong to these weights?)",
                config.display()
            ),
        ),
        (_, e) => e,
    }
}
