//! Reading checkpoints (`.pth` zip pickles and `.safetensors`) strictly.
//!
//! The released files are `nn.DataParallel` state dicts: every key starts with
//! `module.`, BatchNorm layers carry an int64 `num_batches_tracked`, and each
//! ResidualBlock with a projection stores its norm twice (`norm3` and
//! `downsample.1` are the same module). Everything else in a file must be a tensor
//! the model reads, with the shape and dtype it expects.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use candle_core::safetensors::Load;
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::{SimpleBackend, VarBuilder};
use rayon::prelude::*;

pub use super::schema::expected_tensors;
use crate::error::{Error, Result};
use crate::message::cut_list;
use crate::model::config::Config;

/// The tensors of a checkpoint, keyed without the `module.` prefix.
pub type StateDict = HashMap<String, Tensor>;

/// Reads every tensor of a `.pth` or `.safetensors` file onto `device`.
pub fn read_state_dict(path: &Path, device: &Device) -> Result<StateDict> {
    if !path.exists() {
        return Err(missing(path));
    }
    if !path.is_file() {
        return Err(Error::weights(path, "is not a file"));
    }
    let tensors = match WeightFormat::from_path(path)? {
        WeightFormat::Safetensors => read_safetensors(path, device)?,
        WeightFormat::Pth => crate::checkpoint::pth::read_pth(path, device)?,
    };
    Ok(without_module_prefix(tensors))
}

/// [`read_state_dict`] of a checkpoint's bytes, a `.pth` or a
/// `.safetensors` told apart by their first bytes
/// ([`WeightFormat::from_bytes`]); `source` names them in errors (a file
/// name, or `<bytes>`).
pub fn decode_state_dict(
    bytes: &[u8],
    source: impl AsRef<Path>,
    device: &Device,
) -> Result<StateDict> {
    let path = source.as_ref();
    let tensors = match WeightFormat::from_bytes(bytes) {
        WeightFormat::Safetensors => decode_safetensors(bytes, path, device)?,
        WeightFormat::Pth => {
            crate::checkpoint::pth::decode_pth(std::io::Cursor::new(bytes), path, device)?
        }
    };
    Ok(without_module_prefix(tensors))
}

/// The tensors keyed without `nn.DataParallel`'s `module.` prefix.
fn without_module_prefix(tensors: Vec<(String, Tensor)>) -> StateDict {
    tensors
        .into_iter()
        .map(|(k, t)| (k.strip_prefix("module.").map(str::to_owned).unwrap_or(k), t))
        .collect()
}

/// A checkpoint that is not there: an [`std::io::ErrorKind::NotFound`] error
/// on its path, which callers tell by its kind.
pub(crate) fn missing(path: &Path) -> Error {
    let error = std::io::Error::new(std::io::ErrorKind::NotFound, "does not exist");
    Error::io(path, error)
}

/// A checkpoint's file format, told by its extension: the one place that
/// maps a weights path to its reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightFormat {
    /// A PyTorch zip pickle, as `torch.save` writes it.
    Pth,
    /// A safetensors file.
    Safetensors,
}

impl WeightFormat {
    /// Every extension with its format (lower case, no dot); PyTorch files
    /// go by several names.
    pub const EXTENSIONS: [(&'static str, WeightFormat); 5] = [
        ("pth", WeightFormat::Pth),
        ("pt", WeightFormat::Pth),
        ("bin", WeightFormat::Pth),
        ("ckpt", WeightFormat::Pth),
        ("safetensors", WeightFormat::Safetensors),
    ];

    /// The format an extension names (case-insensitive, no dot).
    pub fn from_extension(ext: &str) -> Option<WeightFormat> {
        let ext = ext.to_ascii_lowercase();
        Self::EXTENSIONS
            .into_iter()
            .find(|(e, _)| *e == ext)
            .map(|(_, f)| f)
    }

    /// The format of a checkpoint's bytes: a safetensors file starts with
    /// its header's length and then its JSON object (`{`), a zip with `PK`;
    /// anything else is read as a `.pth`, whose reader then says what it is.
    pub fn from_bytes(bytes: &[u8]) -> WeightFormat {
        match bytes.get(8) {
            Some(b'{') => WeightFormat::Safetensors,
            _ => WeightFormat::Pth,
        }
    }

    /// The format of `path`; a [`Error::Weights`] naming it and the known
    /// extensions if its extension is missing or another.
    pub fn from_path(path: &Path) -> Result<WeightFormat> {
        let ext = path.extension().map(|e| e.to_string_lossy());
        ext.as_deref()
            .and_then(Self::from_extension)
            .ok_or_else(|| {
                let known: Vec<String> = Self::EXTENSIONS
                    .iter()
                    .map(|(e, _)| format!(".{e}"))
                    .collect();
                let what = match &ext {
                    Some(ext) => format!("unknown extension '.{ext}'"),
                    None => "no extension".to_string(),
                };
                Error::weights(path, format!("{what}: expected {}", known.join(", ")))
            })
    }
}

/// Checks the header (its length, its JSON, that the tensors it lists fill
/// the file exactly) from the first bytes alone, then memory-maps the file,
/// as candle does, and reads the tensors: a huge file with a bad header is
/// refused without reading or mapping it.
fn read_safetensors(path: &Path, device: &Device) -> Result<Vec<(String, Tensor)>> {
    let (mut file, len) = crate::bounded_read::open_regular_file(path)?;
    check_safetensors_header(&mut file, len)
        .map_err(|m| Error::weights(path, format!("not a valid safetensors file: {m}")))?;
    // The crate's one unsafe call for files: mapping is what lets a large
    // checkpoint be read without a copy of it in memory.
    #[allow(unsafe_code)]
    // SAFETY: the map is only read, and dropped before this returns (the
    // tensors are copied out). The one hazard is another process truncating
    // the file while it is mapped (SIGBUS), as with candle's own loader.
    let bytes = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    decode_safetensors(&bytes, path, device)
}

/// The tensors of a `.safetensors` file's bytes, its header checked first.
fn decode_safetensors(bytes: &[u8], path: &Path, device: &Device) -> Result<Vec<(String, Tensor)>> {
    let invalid = |e: &dyn std::fmt::Display| {
        Error::weights(path, format!("not a valid safetensors file: {e}"))
    };
    check_safetensors_header(&mut &bytes[..], bytes.len() as u64).map_err(|m| invalid(&m))?;
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| invalid(&e))?;
    // Copied out in parallel: the copy into fresh pages is most of the read.
    st.tensors()
        .into_par_iter()
        .map(|(name, view)| Ok((name, view.load(device).map_err(|e| invalid(&e))?)))
        .collect()
}

/// The safetensors crate's own cap on the header length.
const MAX_SAFETENSORS_HEADER: u64 = 100_000_000;

/// Reads the 8-byte length and the JSON header of a `.safetensors` file of
/// `len` bytes and checks them against the file's size.
fn check_safetensors_header(file: &mut impl Read, len: u64) -> std::result::Result<(), String> {
    let mut n = [0u8; 8];
    file.read_exact(&mut n)
        .map_err(|_| format!("{len} bytes is too short for a header"))?;
    let n = u64::from_le_bytes(n);
    if n > MAX_SAFETENSORS_HEADER || n > len.saturating_sub(8) {
        return Err(format!(
            "the header claims {n} bytes, more than the file's {len} or the {MAX_SAFETENSORS_HEADER} allowed"
        ));
    }
    let mut header = Vec::with_capacity(n as usize);
    file.take(n)
        .read_to_end(&mut header)
        .map_err(|e| format!("cannot read the header: {e}"))?;
    let metadata: safetensors::tensor::Metadata =
        serde_json::from_slice(&header).map_err(|e| format!("bad header: {e}"))?;
    let data = len.saturating_sub(8 + n);
    if metadata.data_len() as u64 != data {
        return Err(format!(
            "the header lists {} bytes of tensor data, the file holds {data}",
            metadata.data_len()
        ));
    }
    Ok(())
}

/// The architecture of `tensors` (read off its keys and shapes) and the
/// tensors its model reads, validated as [`validate`] does (its error names
/// the architecture read), and checked to be finite unless
/// `allow_nonfinite`. A state dict that shows no architecture of the
/// original is refused in one line naming the first key or shape that does not fit.
pub fn inferred_model_tensors(
    source: &Path,
    tensors: StateDict,
    allow_nonfinite: bool,
) -> Result<(Config, StateDict)> {
    let refuse = |reason: String| {
        Error::weights(
            source,
            format!("matches no architecture of MC-Stereo: it {reason}"),
        )
    };
    let cfg = super::architecture::infer(&tensors).map_err(refuse)?;
    cfg.validate()
        .map_err(|e| refuse(format!("reads as {e}")))?;
    let model = format!(
        "the MC-Stereo model it reads as ({})",
        describe_architecture(&cfg)
    );
    let tensors = validate_as(source, tensors, &cfg, &model)?;
    if !allow_nonfinite {
        super::finite::check_finite(source, &tensors)?;
    }
    Ok((cfg, tensors))
}

/// "resnet, 2 GRU levels, hidden dims 128/64/128" (1/4 level first).
pub fn describe_architecture(cfg: &Config) -> String {
    let [h0, h1, h2] = cfg.hidden_dims;
    format!(
        "{}, {} GRU levels, hidden dims {h0}/{h1}/{h2}",
        cfg.feature_extractor.name(),
        cfg.n_gru_layers
    )
}

/// Checks `tensors` against what the model needs and drops the known extras.
/// The error lists every problem: missing, unexpected, wrong shape, wrong dtype.
pub fn validate(path: &Path, tensors: StateDict, cfg: &Config) -> Result<StateDict> {
    validate_as(path, tensors, cfg, "the MC-Stereo model")
}

/// [`validate`], its error saying the state dict does not match `model`.
fn validate_as(
    path: &Path,
    mut tensors: StateDict,
    cfg: &Config,
    model: &str,
) -> Result<StateDict> {
    let expected = expected_tensors(cfg);
    let mut problems = Vec::new();
    let missing: Vec<&String> = expected
        .keys()
        .filter(|k| !tensors.contains_key(*k))
        .collect();
    push_keys(&mut problems, "missing", &missing);
    let mut unexpected: Vec<&String> = tensors
        .keys()
        .filter(|k| !expected.contains_key(*k) && !is_known_extra(k, &expected))
        .collect();
    unexpected.sort();
    push_keys(&mut problems, "unexpected", &unexpected);
    let mut wrong = Vec::new();
    for (name, shape) in &expected {
        let Some(t) = tensors.get(name) else { continue };
        if t.dtype() != DType::F32 {
            wrong.push(format!("{name} has dtype {:?}, expected F32", t.dtype()));
        } else if t.shape() != shape {
            wrong.push(format!(
                "{name} has shape {:?}, expected {:?}",
                t.dims(),
                shape.dims()
            ));
        }
    }
    if !wrong.is_empty() {
        problems.push(format!(
            "{} tensors of the wrong dtype or shape: {}",
            wrong.len(),
            cut_list(&wrong, ", ")
        ));
    }
    if !problems.is_empty() {
        return Err(Error::weights(
            path,
            format!("does not match {model}: {}", cut_list(&problems, "; ")),
        ));
    }
    tensors.retain(|k, _| expected.contains_key(k));
    Ok(tensors)
}

fn push_keys<S: AsRef<str>>(problems: &mut Vec<String>, what: &str, keys: &[S]) {
    if keys.is_empty() {
        return;
    }
    let mut sorted: Vec<&str> = keys.iter().map(|k| k.as_ref()).collect();
    sorted.sort_unstable();
    let listed = cut_list(&sorted, ", ");
    problems.push(format!("{} {what} tensors: {listed}", keys.len()));
}

/// `num_batches_tracked` counters and the `norm3` alias of `downsample.1`.
fn is_known_extra(key: &str, expected: &BTreeMap<String, Shape>) -> bool {
    let key = match key.rsplit_once(".norm3.") {
        Some((block, param)) => format!("{block}.downsample.1.{param}"),
        None => key.to_owned(),
    };
    match key.strip_suffix(".num_batches_tracked") {
        Some(layer) => expected.contains_key(&format!("{layer}.running_mean")),
        None => expected.contains_key(&key),
    }
}

/// The tensors of `path` that the model of `cfg` reads, validated, and checked
/// to be finite unless `allow_nonfinite`.
pub fn read_model_tensors(
    path: &Path,
    cfg: &Config,
    device: &Device,
    allow_nonfinite: bool,
) -> Result<StateDict> {
    model_tensors(path, read_state_dict(path, device)?, cfg, allow_nonfinite)
}

/// The tensors of a checkpoint (`source` names it) that the model of `cfg`
/// reads, validated, and checked to be finite unless `allow_nonfinite`.
pub fn model_tensors(
    source: &Path,
    tensors: StateDict,
    cfg: &Config,
    allow_nonfinite: bool,
) -> Result<StateDict> {
    let tensors = validate(source, tensors, cfg)?;
    if !allow_nonfinite {
        super::finite::check_finite(source, &tensors)?;
    }
    Ok(tensors)
}

/// A VarBuilder of random weights with the model's shapes, for benchmarks:
/// small normal weights, unit norm scales, variances of 1.
pub fn random(device: &Device) -> VarBuilder<'static> {
    let backend: Box<dyn SimpleBackend> = Box::new(RandomInit);
    VarBuilder::from_backend(backend, DType::F32, device.clone())
}

struct RandomInit;

impl SimpleBackend for RandomInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let is_scale =
            name.ends_with("running_var") || name.ends_with("gamma") || is_norm_weight(name);
        if is_scale {
            return Tensor::ones(s, dtype, dev);
        }
        let fan_in = s.dims().iter().skip(1).product::<usize>().max(1);
        Tensor::randn(0f32, (1.0 / fan_in as f64).sqrt() as f32, s, dev)?.to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("{name}: the model must ask for tensors with a shape")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

fn is_norm_weight(name: &str) -> bool {
    name.ends_with(".weight")
        && ["norm", "stem_1", "downsample.0", "downsample.1"]
            .iter()
            .any(|n| name.contains(n))
        && !name.contains("stages_1.downsample.1")
        && !name.contains("layer.0.downsample.0")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_format_from_path() {
        for (ext, format) in WeightFormat::EXTENSIONS {
            for name in [
                format!("w.{ext}"),
                format!("W.{}", ext.to_ascii_uppercase()),
            ] {
                assert_eq!(WeightFormat::from_path(Path::new(&name)).unwrap(), format);
            }
        }
        for (name, why) in [
            ("dir.pth/model.onnx", "unknown extension '.onnx'"),
            ("model", "no extension"),
        ] {
            let e = WeightFormat::from_path(Path::new(name)).unwrap_err();
            let text = e.to_string();
            assert!(matches!(e, Error::Weights { .. }), "{e:?}");
            assert!(
                text.contains(name) && text.contains(why) && text.contains(".pth, .pt"),
                "{text}"
            );
        }
    }
}
