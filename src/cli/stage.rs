//! All or nothing per pair. A pair's outputs are written into a hidden
//! staging folder, `.mcstereo-PID-N`, inside each output folder (so every
//! rename stays on one filesystem), then committed:
//!
//! 1. each output that exists already is moved aside into the staging folder,
//!    the disparity first;
//! 2. each new file is renamed into place, the disparity last.
//!
//! So from the first rename to the last the pair has no disparity, and
//! `--skip-existing` (which wants every output) redoes a pair cut there by
//! SIGKILL. A rename that fails rolls back the ones before it: the previous
//! files come back, new ones without a previous file are removed. A failure
//! before the commit removes the staging folders; so does SIGINT or SIGTERM,
//! which waits for the pair in flight and then exits with 128 + the signal
//! (130, 143). The staging folders a killed process leaves are removed by the
//! next run into that folder ([`super::leftovers`]).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

use anyhow::{Context, Result};

use super::fault;

/// The pair being written. A stage holds the lock while it writes, so the
/// signal handler waits for a stage to commit or clean up, then exits.
static IN_FLIGHT: Mutex<()> = Mutex::new(());

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// One pair's outputs on their way to their final names.
pub struct Stage {
    /// (output folder, its staging folder), created on first use.
    folders: Vec<(PathBuf, PathBuf)>,
    /// (staged, final), the disparity first.
    files: Vec<(PathBuf, PathBuf)>,
    _writing: MutexGuard<'static, ()>,
}

/// A commit step done, undone in reverse order on failure.
enum Done {
    /// The previous `0` moved to `1`.
    Aside(PathBuf, PathBuf),
    /// The new file moved from `0` (staged) to `1` (final).
    Placed(PathBuf, PathBuf),
}

impl Stage {
    pub fn begin() -> Self {
        Stage {
            folders: Vec::new(),
            files: Vec::new(),
            _writing: IN_FLIGHT.lock().unwrap_or_else(PoisonError::into_inner),
        }
    }

    /// Where to write `path` for now: `K.EXT` in the staging folder beside it,
    /// short whatever the output's name, with the extension that picks the
    /// format. The first output staged is the pair's disparity.
    pub fn temp(&mut self, path: &Path) -> Result<PathBuf> {
        let staging = self.staging_for(path)?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .filter(|e| e.len() <= 16)
            .map_or(String::new(), |e| format!(".{e}"));
        let tmp = staging.join(format!("{}{ext}", self.files.len()));
        self.files.push((tmp.clone(), path.to_path_buf()));
        Ok(tmp)
    }

    fn staging_for(&mut self, path: &Path) -> Result<PathBuf> {
        let folder = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if let Some((_, staging)) = self.folders.iter().find(|(f, _)| *f == folder) {
            return Ok(staging.clone());
        }
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let staging = folder.join(format!(".mcstereo-{}-{n}", std::process::id()));
        fs::create_dir(&staging).with_context(|| {
            format!(
                "{}: cannot create a staging folder in {}",
                path.display(),
                folder.display()
            )
        })?;
        self.folders.push((folder, staging.clone()));
        Ok(staging)
    }

    /// An error of a writer, naming the output instead of its staged file.
    pub fn name_output(&self, error: anyhow::Error) -> anyhow::Error {
        use mcstereo::Error;
        let final_of = |p: &Path| {
            let (_, path) = self.files.iter().find(|(tmp, _)| tmp == p)?;
            Some(path.clone())
        };
        match error.downcast::<Error>() {
            Ok(Error::Io { path, error }) => Error::Io {
                path: final_of(&path).unwrap_or(path),
                error,
            }
            .into(),
            Ok(Error::Format { path, message }) => Error::Format {
                path: final_of(&path).unwrap_or(path),
                message,
            }
            .into(),
            Ok(other) => other.into(),
            Err(other) => other,
        }
    }

    /// Moves the previous outputs aside, then the new ones into place (see
    /// the module's comment); a failure rolls back what was done.
    pub fn commit(mut self) -> Result<()> {
        fault::step();
        let mut done = Vec::new();
        let result = self.renames(&mut done);
        if result.is_err() && !roll_back(&done) {
            // The previous files that did not go back wait in the staging
            // folders, which are kept for the user to rescue them.
            let kept: Vec<String> = self
                .folders
                .drain(..)
                .map(|(_, s)| s.display().to_string())
                .collect();
            let kept = kept.join(", ");
            return result.with_context(|| format!("rolling back failed too: the previous files are in {kept}; move them back before the next run into this folder removes them"));
        }
        result
    }

    fn renames(&self, done: &mut Vec<Done>) -> Result<()> {
        for (i, (_, path)) in self.files.iter().enumerate() {
            if fs::symlink_metadata(path).is_ok() {
                let backup = self.backup(i);
                fault::rename(path, &backup).with_context(|| {
                    format!(
                        "{}: cannot move the previous file aside to replace it",
                        path.display()
                    )
                })?;
                done.push(Done::Aside(path.clone(), backup));
            }
        }
        for (tmp, path) in self.files.iter().rev() {
            fault::rename(tmp, path)
                .with_context(|| format!("{}: cannot rename it into place", path.display()))?;
            done.push(Done::Placed(tmp.clone(), path.clone()));
        }
        Ok(())
    }

    /// Where the previous file of the `i`-th output waits during the commit.
    fn backup(&self, i: usize) -> PathBuf {
        let (tmp, _) = &self.files[i];
        tmp.with_file_name(format!("{i}.previous"))
    }
}

/// Undoes `done` in reverse order; false if a rename back failed.
fn roll_back(done: &[Done]) -> bool {
    let undo = |step: &Done| match step {
        Done::Aside(from, to) | Done::Placed(from, to) => fs::rename(to, from),
    };
    done.iter()
        .rev()
        .map(undo)
        .fold(true, |ok, r| ok & r.is_ok())
}

impl Drop for Stage {
    fn drop(&mut self) {
        for (_, staging) in &self.folders {
            // Best effort: the error that ended the pair is the one to report,
            // and the next run removes what is left.
            let _ = fs::remove_dir_all(staging);
        }
    }
}

/// Set by a run that stops by itself on a signal, finishing its output
/// first (`infer --bag`): the handler then only records the signal.
static DEFERRED: AtomicBool = AtomicBool::new(false);
static RECEIVED: AtomicI32 = AtomicI32::new(0);

/// From now on SIGINT and SIGTERM are recorded for [`signal_received`]
/// instead of exiting; a second signal still exits at once.
pub fn defer_signals() {
    DEFERRED.store(true, Ordering::SeqCst);
}

/// The signal received since [`defer_signals`], if any.
pub fn signal_received() -> Option<i32> {
    Some(RECEIVED.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

/// On SIGINT or SIGTERM: wait for the stage being written (which commits or
/// removes its staging folders), then exit with 128 + the signal.
pub fn exit_cleanly_on_signals() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .context("cannot install the SIGINT/SIGTERM handler")?;
    std::thread::spawn(move || {
        for signal in signals.forever() {
            if DEFERRED.load(Ordering::SeqCst) && signal_received().is_none() {
                RECEIVED.store(signal, Ordering::SeqCst);
                continue;
            }
            let _writing = IN_FLIGHT.lock().unwrap_or_else(PoisonError::into_inner);
            std::process::exit(128 + signal);
        }
    });
    Ok(())
}
