//! Where a model's files are: a HuggingFace-style folder (config.json +
//! model.safetensors), a single `.pth` / `.safetensors` file, or a hub repo id.

use std::path::{Path, PathBuf};

use crate::bounded_read::{read_text, MAX_TEXT_BYTES};
use crate::error::{Error, Result};
use crate::model::config::Config;

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// Reads and validates a config.json: a regular file of at most
/// [`MAX_TEXT_BYTES`] (a folder, a FIFO or a link to a device is refused).
pub fn read_config(path: &Path) -> Result<Config> {
    decode_config(&read_text(path, MAX_TEXT_BYTES)?, path)
}

/// [`read_config`] of a config.json's text; `source` names it in errors.
pub fn decode_config(text: &str, source: impl AsRef<Path>) -> Result<Config> {
    let path = source.as_ref();
    let cfg: Config = serde_json::from_str(text)
        .map_err(|e| Error::config(path, format!("invalid JSON: {e}")))?;
    cfg.validate()
        .map_err(|e| Error::config(path, e.to_string()))?;
    Ok(cfg)
}

/// The files a source resolves to: weights and, for folders, a config.
pub(crate) fn resolve(path: &Path) -> Result<(PathBuf, Option<PathBuf>)> {
    if path.is_dir() {
        let weights = path.join(WEIGHTS_FILE);
        if !weights.is_file() {
            return Err(Error::weights(
                &weights,
                format!("missing: a model folder holds {WEIGHTS_FILE} and {CONFIG_FILE} (make one with `mcstereo convert`)"),
            ));
        }
        // Never a silent default: a folder's model is what its config says.
        let config = path.join(CONFIG_FILE);
        if !config.exists() {
            return Err(Error::config(
                &config,
                format!("missing: a model folder holds {WEIGHTS_FILE} and {CONFIG_FILE} (make one with `mcstereo convert`)"),
            ));
        }
        return Ok((weights, Some(config)));
    }
    if path.exists() {
        return Ok((path.to_path_buf(), None));
    }
    if let Some(repo) = path.to_str().filter(|s| looks_like_hub_id(s)) {
        return hub::download(repo);
    }
    Err(not_found(path))
}

/// A source that is neither on disk nor a hub id: a `NotFound` I/O error
/// naming it, with what it was taken for.
fn not_found(path: &Path) -> Error {
    let text = path.to_string_lossy();
    if has_model_extension(&text) {
        return super::weights::missing(path);
    }
    let why = if text.starts_with('~') {
        "does not exist (a leading ~ is not expanded: give the full path)"
    } else {
        "does not exist (taken as a path: a hub id is owner/name, of letters, digits, \
         '-', '_' and '.', with no folder named like the owner here)"
    };
    Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, why))
}

/// Whether `source` is a hub id: `owner/name` of the hub's characters, each
/// part starting with a letter, digit or `_` (so `./x` and `../x` are paths),
/// not named like a model file, and whose owner is not a folder here (so that
/// a mistyped `run/convx` beside a `run/` folder is a path).
fn looks_like_hub_id(source: &str) -> bool {
    let [owner, name] = source.split('/').collect::<Vec<_>>()[..] else {
        return false;
    };
    let valid = |part: &str| {
        part.starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_')
            && part
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
    };
    valid(owner) && valid(name) && !has_model_extension(name) && !Path::new(owner).is_dir()
}

/// Whether `name` ends as a weights file or a config does.
fn has_model_extension(name: &str) -> bool {
    Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| {
            e.eq_ignore_ascii_case("json")
                || super::weights::WeightFormat::from_extension(e).is_some()
        })
}

#[cfg(feature = "hub")]
mod hub {
    use super::*;

    /// Fetches config.json and model.safetensors through the HF cache: files
    /// already cached are used without the network; with `HF_HUB_OFFLINE=1`
    /// only the cache is read.
    pub fn download(repo: &str) -> Result<(PathBuf, Option<PathBuf>)> {
        if std::env::var("HF_HUB_OFFLINE").is_ok_and(|v| v == "1") {
            let cached = hf_hub::Cache::from_env().model(repo.to_owned());
            let get = |file: &str| {
                cached.get(file).ok_or_else(|| {
                    Error::weights(
                        repo,
                        format!("HF_HUB_OFFLINE=1 and {file} is not in the HF cache"),
                    )
                })
            };
            return Ok((get(WEIGHTS_FILE)?, Some(get(CONFIG_FILE)?)));
        }
        let fail = |what: &str, e: hf_hub::api::sync::ApiError| {
            Error::weights(
                repo,
                format!("cannot fetch {what} from the hub ({e}); offline? download the folder elsewhere and pass its path"),
            )
        };
        let api = hf_hub::api::sync::ApiBuilder::from_env()
            .build()
            .map_err(|e| fail("the hub client", e))?;
        let repo_api = api.model(repo.to_owned());
        let weights = repo_api
            .get(WEIGHTS_FILE)
            .map_err(|e| fail(WEIGHTS_FILE, e))?;
        let config = repo_api
            .get(CONFIG_FILE)
            .map_err(|e| fail(CONFIG_FILE, e))?;
        Ok((weights, Some(config)))
    }
}

#[cfg(not(feature = "hub"))]
mod hub {
    use super::*;

    pub fn download(repo: &str) -> Result<(PathBuf, Option<PathBuf>)> {
        Err(Error::weights(
            repo,
            "is neither a file nor a folder; hub ids need mcstereo built with its `hub` feature",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hub_ids_are_told_apart_from_paths() {
        assert!(looks_like_hub_id("someone/mc-stereo"));
        assert!(!looks_like_hub_id("weights/sceneflow.pth"));
        assert!(!looks_like_hub_id("a/b/c"));
        assert!(!looks_like_hub_id("model.safetensors"));
        // Every weights extension, in any case, is a file; other dots are not.
        assert!(!looks_like_hub_id("weights/kitti.CKPT"));
        assert!(looks_like_hub_id("someone/mc-stereo-v1.5"));
        for local in [
            "./x",
            "../x",
            "~/x",
            ".hidden/x",
            "someone/config.json",
            "src/convx",
        ] {
            assert!(!looks_like_hub_id(local), "{local}");
        }
    }
}
