//! The staging folders and temporaries of `mcstereo` processes that died
//! (SIGKILL, a power cut) before removing them: `.mcstereo-PID-N` (a staging
//! folder, or a temporary of older versions) and `..mcstereo-PID-N.EXT.tmp-…`
//! (a temporary of a temporary). The next run into the folder removes those
//! whose PID is no longer alive; a live process's are left alone.

use std::fs;
use std::path::Path;

/// Removes the dead processes' leftovers in `folder`, quietly: a leftover
/// that cannot be removed harms nothing but the listing.
pub fn remove_dead(folder: &Path) {
    let Ok(entries) = fs::read_dir(folder) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(owner_pid) else {
            continue;
        };
        if alive(pid) {
            continue;
        }
        let path = entry.path();
        let _ = match entry.file_type() {
            Ok(t) if t.is_dir() => fs::remove_dir_all(&path),
            _ => fs::remove_file(&path),
        };
    }
}

/// The PID in a leftover's name, None for any other name.
fn owner_pid(name: &str) -> Option<u32> {
    let rest = name
        .strip_prefix("..mcstereo-")
        .or_else(|| name.strip_prefix(".mcstereo-"))?;
    let rest = rest.strip_prefix("probe-").unwrap_or(rest);
    let digits = rest.split(['-', '.']).next()?;
    digits.parse().ok()
}

/// Whether process `pid` runs now. This process counts as dead: it has
/// staged nothing yet when it cleans up, so a leftover with its PID is an
/// earlier process's. Where `/proc` is missing every other process counts
/// as alive, and nothing is removed.
fn alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return false;
    }
    !Path::new("/proc/self").exists() || Path::new(&format!("/proc/{pid}")).exists()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owner_pid_reads_only_mcstereo_leftovers() {
        assert_eq!(owner_pid(".mcstereo-123-4"), Some(123));
        assert_eq!(owner_pid(".mcstereo-123-4.npy"), Some(123));
        assert_eq!(owner_pid("..mcstereo-77-0.npy.tmp-77-1"), Some(77));
        assert_eq!(owner_pid(".mcstereo-probe-9"), Some(9));
        for other in ["mcstereo-1-2", ".mcstereo-x-1", ".other-1-2", "a.npy"] {
            assert_eq!(owner_pid(other), None, "{other}");
        }
    }
}
