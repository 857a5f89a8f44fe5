//! A test seam, not a user option: `MCSTEREO_FAULT` makes a pair's commit
//! ([`super::stage`]) fail or die at a chosen point, so that the tests can
//! prove every point leaves only whole pairs behind.
//!
//! - `rename:N`: the N-th commit rename of the process fails;
//! - `kill:N`: the process kills itself with SIGKILL after its N-th commit
//!   step (step 1: every file of a pair written, before its first rename;
//!   then one step after each rename).
//!
//! Any other value, or none, changes nothing.

use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

enum Fault {
    Rename(u64),
    Kill(u64),
}

fn fault() -> Option<&'static Fault> {
    static FAULT: OnceLock<Option<Fault>> = OnceLock::new();
    FAULT
        .get_or_init(|| {
            let value = std::env::var("MCSTEREO_FAULT").ok()?;
            let (what, n) = value.split_once(':')?;
            let n = n.parse().ok()?;
            match what {
                "rename" => Some(Fault::Rename(n)),
                "kill" => Some(Fault::Kill(n)),
                _ => None,
            }
        })
        .as_ref()
}

static RENAMES: AtomicU64 = AtomicU64::new(0);
static STEPS: AtomicU64 = AtomicU64::new(0);

/// `fs::rename`, failing where `rename:N` says; a step of the commit.
pub fn rename(from: &Path, to: &Path) -> io::Result<()> {
    let n = RENAMES.fetch_add(1, Ordering::Relaxed) + 1;
    if matches!(fault(), Some(Fault::Rename(at)) if *at == n) {
        return Err(io::Error::other("failure injected by MCSTEREO_FAULT"));
    }
    std::fs::rename(from, to)?;
    step();
    Ok(())
}

/// One step of a commit done: dies here where `kill:N` says.
pub fn step() {
    let n = STEPS.fetch_add(1, Ordering::Relaxed) + 1;
    if matches!(fault(), Some(Fault::Kill(at)) if *at == n) {
        let _ = signal_hook::low_level::raise(signal_hook::consts::SIGKILL);
    }
}
