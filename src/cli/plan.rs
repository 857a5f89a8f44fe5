//! Every file a run reads and writes, checked as a whole before any work: no
//! output is one of the run's inputs, no two outputs are one file, and every
//! output folder can be written. A typo in a path then costs a refusal, not
//! a user's photo or minutes of computing.

use std::collections::HashMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::target;

/// The inputs and outputs of one run.
#[derive(Default)]
pub struct Plan {
    /// (what it is, as the user would name it; path).
    inputs: Vec<(String, PathBuf)>,
    outputs: Vec<Output>,
    /// A folder the run creates (`--output-dir`), as given and resolved; it
    /// is probed through its nearest existing ancestor.
    creates: Option<(PathBuf, PathBuf)>,
}

struct Output {
    flag: String,
    path: PathBuf,
    /// The pair that writes it, for the collision message.
    pair: String,
}

impl Plan {
    pub fn input(&mut self, what: impl Into<String>, path: &Path) {
        self.inputs.push((what.into(), path.to_path_buf()));
    }

    /// The two images of a pair as inputs; the pair's name for the outputs'
    /// collision messages.
    pub fn pair(&mut self, left: &Path, right: &Path) -> String {
        let pair = left.display().to_string();
        self.input(format!("the left image of {pair}"), left);
        self.input(format!("the right image of {pair}"), right);
        pair
    }

    /// `--weights`: a file, or the files of a folder from `mcstereo convert`
    /// (a hub id names no local file).
    pub fn weights(&mut self, weights: Option<&str>) {
        let Some(w) = weights.map(Path::new) else {
            return;
        };
        let files = match std::fs::read_dir(w) {
            Ok(entries) => entries.filter_map(|e| Some(e.ok()?.path())).collect(),
            Err(_) => vec![w.to_path_buf()],
        };
        for f in files {
            self.input("the --weights", &f);
        }
    }

    pub fn output(&mut self, flag: &str, path: &Path, pair: impl Into<String>) {
        self.outputs.push(Output {
            flag: flag.to_string(),
            path: path.to_path_buf(),
            pair: pair.into(),
        });
    }

    /// The run creates `folder` once the plan is checked.
    pub fn creates(&mut self, folder: &Path) {
        self.creates = Some((folder.to_path_buf(), resolve(folder)));
    }

    /// Refuses an output that is an input, two outputs on one file, an output
    /// that [`target`] refuses, and an output folder that cannot be written.
    pub fn check(&self) -> Result<()> {
        if let Some((dir, _)) = &self.creates {
            if let Some(problem) = target::blocked(dir) {
                bail!("--output-dir {}: {problem}", dir.display());
            }
        }
        let inputs: HashMap<PathBuf, &str> = self
            .inputs
            .iter()
            .map(|(what, p)| (resolve(p), what.as_str()))
            .collect();
        let mut by_path: HashMap<PathBuf, Vec<&Output>> = HashMap::new();
        for out in &self.outputs {
            let resolved = resolve(&out.path);
            if let Some(what) = inputs.get(&resolved) {
                bail!(
                    "{} {}: this is {what}, an input of this run: refusing to overwrite it",
                    out.flag,
                    out.path.display()
                );
            }
            target::check_output(&out.flag, &out.path)?;
            by_path.entry(resolved).or_default().push(out);
        }
        let mut collisions: Vec<_> = by_path.iter().filter(|(_, outs)| outs.len() > 1).collect();
        collisions.sort_by(|a, b| a.0.cmp(b.0));
        if let Some((path, outs)) = collisions.first() {
            bail!("{}", collision_message(path, outs, collisions.len() - 1));
        }
        let mut folders: Vec<(PathBuf, &Output)> = by_path
            .iter()
            .map(|(p, outs)| (folder_of(p), outs[0]))
            .collect();
        folders.sort_by(|a, b| a.0.cmp(&b.0));
        folders.dedup_by(|a, b| a.0 == b.0);
        let mut uid = None;
        for (folder, out) in folders {
            let probed = self.probe(&folder);
            uid = Some(probed.with_context(|| format!("{} {}", out.flag, out.path.display()))?);
        }
        if let Some(uid) = uid {
            for out in &self.outputs {
                target::check_replaceable(&out.flag, &out.path, uid)?;
            }
        }
        Ok(())
    }

    /// Creates and removes a file in `folder` (or, for the folder the run
    /// creates, in its nearest existing ancestor), and returns the file's
    /// owner: the user this run writes as.
    fn probe(&self, folder: &Path) -> Result<u32> {
        let mut existing = folder;
        if !folder.is_dir() {
            let created = self
                .creates
                .as_ref()
                .is_some_and(|(_, c)| folder.starts_with(c));
            if !created {
                bail!("{}", target::folder_problem(folder));
            }
            while !existing.is_dir() {
                existing = existing.parent().unwrap_or(Path::new("/"));
            }
        }
        let probe = existing.join(format!(".mcstereo-probe-{}", std::process::id()));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&probe)
            .with_context(|| format!("cannot write in the folder {}", existing.display()))?;
        let owner = file.metadata().map(|m| m.uid());
        std::fs::remove_file(&probe)
            .with_context(|| format!("cannot remove the probe file {}", probe.display()))?;
        owner.with_context(|| format!("cannot read the probe file {}", probe.display()))
    }
}

/// Names the writers of one file and how to tell them apart.
fn collision_message(path: &Path, outs: &[&Output], more: usize) -> String {
    let writers: Vec<String> = outs
        .iter()
        .map(|o| format!("{} of {}", o.flag, o.pair))
        .collect();
    let across_pairs = outs.iter().any(|o| o.pair != outs[0].pair);
    let hint = if across_pairs {
        "; with --output-dir, --name-from-path keeps each left image's path in its output's name"
    } else {
        ""
    };
    let more = match more {
        0 => String::new(),
        n => format!(" ({n} more files collide)"),
    };
    format!(
        "{} outputs are the same file {} ({}){more}: give each its own name{hint}",
        outs.len(),
        path.display(),
        writers.join(", ")
    )
}

fn folder_of(path: &Path) -> PathBuf {
    path.parent().unwrap_or(Path::new("/")).to_path_buf()
}

/// `path` made absolute with `..` and symlinks resolved as far as it exists:
/// each existing prefix is canonicalized, the rest (an output not yet
/// written, a folder not yet created) appended as written.
pub fn resolve(path: &Path) -> PathBuf {
    let mut resolved = std::env::current_dir().unwrap_or_default();
    for part in path.components() {
        match part {
            Component::Prefix(_) | Component::RootDir => {
                resolved = PathBuf::from(part.as_os_str());
            }
            Component::CurDir => {}
            Component::ParentDir => {
                resolved.pop();
            }
            Component::Normal(name) => {
                resolved.push(name);
                if let Ok(real) = resolved.canonicalize() {
                    resolved = real;
                }
            }
        }
    }
    resolved
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolve_follows_dotdot_and_symlinks_and_keeps_missing_tails() {
        let dir = std::env::temp_dir().join(format!("mcstereo-plan-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("real")).unwrap();
        std::fs::write(dir.join("real/a.png"), b"x").unwrap();
        std::os::unix::fs::symlink(dir.join("real"), dir.join("link")).unwrap();
        let real = dir.join("real/a.png").canonicalize().unwrap();
        assert_eq!(resolve(&dir.join("link/a.png")), real);
        assert_eq!(resolve(&dir.join("real/../link/./a.png")), real);
        let missing = resolve(&dir.join("link/new/../b.npy"));
        assert_eq!(missing, real.with_file_name("b.npy"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
