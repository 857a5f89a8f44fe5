//! All or nothing per pair: a pair's outputs are written to temporary files
//! beside them and renamed only once every one is written. A failure removes
//! the pair's temporaries; so does SIGINT or SIGTERM, which then exits with
//! 128 + the signal (130, 143).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

use anyhow::{Context, Result};

/// The temporaries being written. A stage holds the lock while it writes, so
/// the signal handler waits for a stage to commit or clean up, then exits.
static IN_FLIGHT: Mutex<()> = Mutex::new(());

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// One pair's outputs on their way to their final names.
pub struct Stage {
    /// (temporary, final), in the order staged.
    files: Vec<(PathBuf, PathBuf)>,
    _writing: MutexGuard<'static, ()>,
}

impl Stage {
    pub fn begin() -> Self {
        Stage {
            files: Vec::new(),
            _writing: IN_FLIGHT.lock().unwrap_or_else(PoisonError::into_inner),
        }
    }

    /// Where to write `path` for now: `.mcstereo-PID-N.EXT` in its folder,
    /// short whatever the output's name (NAME_MAX is 255 bytes), with the
    /// extension that picks the format.
    pub fn temp(&mut self, path: &Path) -> PathBuf {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .filter(|e| e.len() <= 16)
            .map_or(String::new(), |e| format!(".{e}"));
        let name = format!(".mcstereo-{}-{n}{ext}", std::process::id());
        let tmp = path.with_file_name(name);
        self.files.push((tmp.clone(), path.to_path_buf()));
        tmp
    }

    /// Renames every temporary to its final name.
    pub fn commit(mut self) -> Result<()> {
        // A failed rename leaves the rest in `files`, for drop to remove.
        while let Some((tmp, path)) = self.files.first() {
            std::fs::rename(tmp, path)
                .with_context(|| format!("{}: cannot rename it into place", path.display()))?;
            self.files.remove(0);
        }
        Ok(())
    }
}

impl Drop for Stage {
    fn drop(&mut self) {
        for (tmp, _) in &self.files {
            // Best effort: a temporary that was never created is not an error.
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// On SIGINT or SIGTERM: wait for the stage being written (which commits or
/// removes its temporaries), then exit with 128 + the signal.
pub fn exit_cleanly_on_signals() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .context("cannot install the SIGINT/SIGTERM handler")?;
    std::thread::spawn(move || {
        if let Some(signal) = signals.forever().next() {
            let _writing = IN_FLIGHT.lock().unwrap_or_else(PoisonError::into_inner);
            std::process::exit(128 + signal);
        }
    });
    Ok(())
}
