//! `.pth` -> HuggingFace layout (`model.safetensors` + `config.json`).
//!
//! Both files are written into a staging folder on the destination's
//! filesystem and only then renamed into place, so a failure (a full disk, a
//! file that cannot be replaced) leaves the destination as it was: no new
//! weights beside an old config, and no folder that convert created.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{Device, Tensor};
use sha2::{Digest, Sha256};

use crate::atomic::{in_place, write_atomic};
use crate::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use crate::checkpoint::weights::{inferred_model_tensors, read_model_tensors, read_state_dict};
use crate::error::{Error, Result};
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
/// (the tensors of the original's modules, keys without `module.`) and
/// `out_dir/config.json`, both or neither. NaN or infinite weights are refused.
pub fn convert(input: &Path, out_dir: &Path, cfg: &Config) -> Result<ConvertSummary> {
    convert_with(input, out_dir, Some(cfg), false)
}

/// [`convert`] against `cfg`, or without one against the architecture read
/// off the checkpoint's keys and shapes, which config.json then holds;
/// copies NaN or infinite weights when `allow_nonfinite`.
pub fn convert_with(
    input: &Path,
    out_dir: &Path,
    cfg: Option<&Config>,
    allow_nonfinite: bool,
) -> Result<ConvertSummary> {
    if let Some(cfg) = cfg {
        cfg.validate()?;
    }
    refuse_overwriting_input(input, out_dir)?;
    let (cfg, tensors) = match cfg {
        Some(cfg) => {
            let tensors = read_model_tensors(input, cfg, &Device::Cpu, allow_nonfinite)?;
            (cfg.clone(), tensors)
        }
        None => {
            let tensors = read_state_dict(input, &Device::Cpu)?;
            inferred_model_tensors(input, tensors, allow_nonfinite)?
        }
    };
    let sorted: BTreeMap<String, Tensor> = tensors.into_iter().collect();
    let bytes = safetensors::tensor::serialize(sorted.iter(), None)
        .map_err(|e| Error::weights(input, format!("cannot serialise: {e}")))?;
    let json = serde_json::to_string_pretty(&cfg)
        .map_err(|e| Error::config(out_dir.join(CONFIG_FILE), e.to_string()))?;
    let files = [
        (WEIGHTS_FILE, bytes.as_slice()),
        (CONFIG_FILE, json.as_bytes()),
    ];
    publish(out_dir, &files)?;
    Ok(ConvertSummary {
        tensors: sorted.len(),
        parameters: sorted.values().map(Tensor::elem_count).sum(),
        bytes: bytes.len() as u64,
        sha256: hex(&Sha256::digest(&bytes)),
        weights: out_dir.join(WEIGHTS_FILE),
        config: out_dir.join(CONFIG_FILE),
    })
}

/// Refuses an `out_dir` that is the input file, or that would replace the
/// input with one of the files convert writes.
fn refuse_overwriting_input(input: &Path, out_dir: &Path) -> Result<()> {
    // An input that cannot be resolved is the reader's to report.
    let Ok(input_real) = fs::canonicalize(input) else {
        return Ok(());
    };
    let same = |p: &Path| fs::canonicalize(p).is_ok_and(|p| p == input_real);
    let clash = if same(out_dir) {
        Some("is the input file")
    } else if [WEIGHTS_FILE, CONFIG_FILE]
        .iter()
        .any(|f| same(&out_dir.join(f)))
    {
        Some("holds the input file, which convert would overwrite")
    } else {
        None
    };
    match clash {
        Some(why) => Err(Error::input(format!(
            "convert: the output folder {} {why} ({}); choose another folder",
            out_dir.display(),
            input.display()
        ))),
        None => Ok(()),
    }
}

/// Writes `files` into `out_dir` all at once: into a staging folder first,
/// then by renames (a missing `out_dir` is the staging folder renamed).
fn publish(out_dir: &Path, files: &[(&str, &[u8])]) -> Result<()> {
    let exists = out_dir.is_dir();
    let beside = if exists {
        out_dir.to_path_buf()
    } else {
        parent_folder(out_dir)?
    };
    let staging = Staging::create(&beside)?;
    for (name, bytes) in files {
        staging.write(name, bytes)?;
    }
    if exists {
        staging.rename_into(out_dir, files)
    } else {
        staging.rename_to(out_dir)
    }
}

/// The existing folder `out_dir` goes in; convert creates `out_dir`, never its parents.
fn parent_folder(out_dir: &Path) -> Result<PathBuf> {
    let parent = match out_dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if out_dir.exists() {
        return Err(Error::input(format!(
            "convert: {} exists and is not a folder",
            out_dir.display()
        )));
    }
    if !parent.is_dir() {
        return Err(Error::input(format!(
            "convert: the folder {} (where {} would go) does not exist",
            parent.display(),
            out_dir.display()
        )));
    }
    Ok(parent)
}

/// A hidden folder of new files, removed with whatever is left in it unless
/// it became the output folder.
struct Staging {
    dir: PathBuf,
    keep: bool,
}

impl Staging {
    /// A new folder in `beside`, named after this process and a counter:
    /// two converts, in one process or two, never share one.
    fn create(beside: &Path) -> Result<Staging> {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        loop {
            let n = NEXT.fetch_add(1, Ordering::Relaxed);
            let dir = beside.join(format!(".mcstereo-convert-{}-{n}", std::process::id()));
            match fs::create_dir(&dir) {
                Ok(()) => return Ok(Staging { dir, keep: false }),
                // Left by a dead process whose id this one reuses.
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(Error::io(&dir, e)),
            }
        }
    }

    /// Writes and syncs one file in place (the folder is this run's own), so
    /// that no crash renames an empty one.
    fn write(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.dir.join(name);
        in_place(|| {
            write_atomic(&path, |w| {
                w.write_all(bytes).map_err(|e| Error::io(&path, e))
            })
        })
    }

    fn rename_to(mut self, out_dir: &Path) -> Result<()> {
        fs::rename(&self.dir, out_dir).map_err(|e| Error::io(out_dir, e))?;
        self.keep = true;
        Ok(())
    }

    /// Renames each file over its target; if one rename fails, the targets
    /// already replaced get their old files back (kept as hard links, all
    /// made before the first rename).
    fn rename_into(&self, out_dir: &Path, files: &[(&str, &[u8])]) -> Result<()> {
        let mut plan = Vec::with_capacity(files.len());
        for (name, _) in files {
            let target = out_dir.join(name);
            let old = self.keep_old(&target, name)?;
            plan.push((self.dir.join(name), target, old));
        }
        for (done, (new, target, _)) in plan.iter().enumerate() {
            if let Err(e) = fs::rename(new, target) {
                roll_back(&plan[..done]);
                return Err(Error::io(target, e));
            }
        }
        Ok(())
    }

    /// A hard link to the file `target` replaces, if there is one.
    fn keep_old(&self, target: &Path, name: &str) -> Result<Option<PathBuf>> {
        match fs::symlink_metadata(target) {
            Err(_) => return Ok(None),
            Ok(m) if m.is_dir() => {
                return Err(Error::input(format!(
                    "convert: {} is a folder; convert writes a file there",
                    target.display()
                )))
            }
            Ok(_) => {}
        }
        let old = self.dir.join(format!("{name}.old"));
        fs::hard_link(target, &old).map_err(|e| Error::io(target, e))?;
        Ok(Some(old))
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.keep {
            // Best effort: the error being returned matters more.
            let _ = fs::remove_dir_all(&self.dir);
        }
    }
}

/// Puts back the old files of the replaced targets, or removes new ones.
fn roll_back(replaced: &[(PathBuf, PathBuf, Option<PathBuf>)]) {
    for (_, target, old) in replaced.iter().rev() {
        // Best effort: the rename error is what the caller reports.
        let _ = match old {
            Some(old) => fs::rename(old, target),
            None => fs::remove_file(target),
        };
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
