//! What the fuzz targets share with the test that replays their inputs
//! (`tests/fuzz_replay.rs` includes this file by path).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The name the byte readers are given for a fuzz input: every error must
/// name it, as a file reader's names the file.
pub const SOURCE: &str = "<fuzz input>";

/// The folder the targets that read folders write their inputs to:
/// `$MCSTEREO_FUZZ_SCRATCH` (set by `fuzz/run`, which removes it afterwards,
/// and by the replay test), else a folder of this process in /dev/shm (RAM:
/// millions of writes must not touch a disk).
pub fn scratch_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = std::env::var_os("MCSTEREO_FUZZ_SCRATCH")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                let shm = Path::new("/dev/shm");
                let root = if shm.is_dir() {
                    shm.to_path_buf()
                } else {
                    std::env::temp_dir()
                };
                root.join("mcstereo-fuzz")
            });
        let dir = base.join(std::process::id().to_string());
        std::fs::create_dir_all(&dir)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
        dir
    })
}

/// Writes `bytes` to `name` (a relative path) in the scratch folder.
pub fn write_input(name: &str, bytes: &[u8]) -> PathBuf {
    let path = scratch_dir().join(name);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", parent.display()));
    }
    std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    path
}

/// Users rely on every error naming what it is about: one that does not is
/// a finding too (the fuzzer reports the panic as a crash).
pub fn assert_names(error: &impl std::fmt::Display, source: impl AsRef<Path>) {
    let message = error.to_string();
    let source = source.as_ref().display().to_string();
    assert!(
        message.contains(&source),
        "the error does not name {source}: {message}"
    );
}
