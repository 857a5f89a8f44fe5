//! What the plan ([`super::plan`]) checks about each output path before any
//! work, so that a pair's commit cannot fail on a name, a folder or a file
//! it could have seen: a name over NAME_MAX, a folder that is a file or a
//! symbolic link loop, an output that is a folder, a file that another user
//! owns in a sticky folder.

use std::fs;
use std::io;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::Path;

use anyhow::{bail, Result};

/// NAME_MAX on Linux and the BSDs: bytes in one name of a path.
const NAME_MAX: usize = 255;

/// Refuses a path with a name over NAME_MAX bytes, and an existing output
/// that is not a file. (A NUL byte cannot reach here: no argument can hold
/// one, and `--pairs` refuses control characters as it reads the list.)
pub fn check_output(flag: &str, path: &Path) -> Result<()> {
    for part in path.components() {
        let len = part.as_os_str().len();
        if len > NAME_MAX {
            bail!(
                "{flag} {}: a name in this path is {len} bytes, over the {NAME_MAX} a file system allows: shorten it",
                path.display()
            );
        }
    }
    match fs::metadata(path) {
        Ok(m) if m.is_dir() => bail!(
            "{flag} {}: this is a folder, not a file: name a file in it",
            path.display()
        ),
        Ok(m) if !m.is_file() => bail!(
            "{flag} {}: this exists and is not a regular file (a FIFO, device or socket): refusing to replace it",
            path.display()
        ),
        _ => Ok(()),
    }
}

/// Why `folder` is no folder to write in: it does not exist, or the first
/// part of it that exists is a file or a symbolic link that cannot be followed.
pub fn folder_problem(folder: &Path) -> String {
    blocked(folder).unwrap_or_else(|| format!("the folder {} does not exist", folder.display()))
}

/// Why `folder` cannot be created (or None): the first part of it that
/// exists is a file, or a symbolic link that cannot be followed.
pub fn blocked(folder: &Path) -> Option<String> {
    let mut existing = folder;
    while fs::symlink_metadata(existing).is_err() {
        existing = existing.parent().filter(|p| !p.as_os_str().is_empty())?;
    }
    match fs::metadata(existing) {
        Ok(m) if m.is_dir() => None,
        Ok(_) => Some(format!("{} is a file, not a folder", existing.display())),
        Err(e) => Some(link_problem(existing, &e)),
    }
}

/// A symbolic link whose target cannot be reached, with the system's reason.
fn link_problem(link: &Path, error: &io::Error) -> String {
    if error.kind() == io::ErrorKind::NotFound {
        return format!(
            "{} is a symbolic link to something that does not exist",
            link.display()
        );
    }
    // ELOOP's text ("Too many levels of symbolic links") says it is a loop.
    format!(
        "{} is a symbolic link that cannot be followed: {error}",
        link.display()
    )
}

/// Refuses an existing output that user `uid` may not replace: in a sticky
/// folder (like /tmp) only the file's owner, the folder's owner and root may.
pub fn check_replaceable(flag: &str, path: &Path, uid: u32) -> Result<()> {
    let (Ok(file), Some(folder)) = (fs::symlink_metadata(path), path.parent()) else {
        return Ok(());
    };
    let folder = if folder.as_os_str().is_empty() {
        Path::new(".")
    } else {
        folder
    };
    let Ok(dir) = fs::metadata(folder) else {
        return Ok(());
    };
    let sticky = dir.permissions().mode() & 0o1000 != 0;
    if sticky && uid != 0 && file.uid() != uid && dir.uid() != uid {
        bail!(
            "{flag} {}: another user owns this file in the sticky folder {}: it cannot be replaced; name another output",
            path.display(),
            folder.display()
        );
    }
    Ok(())
}
