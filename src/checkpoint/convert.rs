//! `.pth` -> HuggingFace layout (`model.safetensors` + `config.json`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use sha2::{Digest, Sha256};

use crate::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use crate::checkpoint::weights::{read_state_dict, validate};
use crate::error::{Error, Result};
use crate::io::write_atomic;
use crate::model::config::Config;

/// What `convert` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ConvertSummary {
    pub weights: PathBuf,
    pub config: PathBuf,
    pub tensors: usize,
    pub parameters: usize,
    pub bytes: u64,
    /// SHA-256 of model.safetensors, hex.
    pub sha256: String,
}

/// Validates `input` strictly against `cfg`, then writes `out_dir/model.safetensors`
/// (only the tensors the model reads, keys without `module.`) and `out_dir/config.json`.
pub fn convert(input: &Path, out_dir: &Path, cfg: &Config) -> Result<ConvertSummary> {
    cfg.validate()?;
    let tensors = validate(input, read_state_dict(input, &Device::Cpu)?, cfg)?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let sorted: BTreeMap<String, Tensor> = tensors.into_iter().collect();
    let bytes = safetensors::tensor::serialize(sorted.iter(), None)
        .map_err(|e| Error::weights(input, format!("cannot serialise: {e}")))?;
    let weights = out_dir.join(WEIGHTS_FILE);
    write_atomic(&weights, |w| {
        std::io::Write::write_all(w, &bytes).map_err(|e| Error::io(&weights, e))
    })?;
    let config = out_dir.join(CONFIG_FILE);
    let json =
        serde_json::to_string_pretty(cfg).map_err(|e| Error::config(&config, e.to_string()))?;
    write_atomic(&config, |w| {
        std::io::Write::write_all(w, json.as_bytes()).map_err(|e| Error::io(&config, e))
    })?;
    Ok(ConvertSummary {
        tensors: sorted.len(),
        parameters: sorted.values().map(Tensor::elem_count).sum(),
        bytes: bytes.len() as u64,
        sha256: hex(&Sha256::digest(&bytes)),
        weights,
        config,
    })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
