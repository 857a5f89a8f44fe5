//! Printing results to stdout when stdout may be closed early
//! (`mcstereo eval ... | head -1`): a closed pipe is the reader saying it has
//! seen enough, so the program stops quietly with exit code 0 instead of
//! panicking as `println!` does. Any other failure, and a stdout closed
//! before the start (`>&-`), is an error: results that cannot be written are
//! not a success.

use std::fmt;
use std::io::{self, Write};
use std::sync::OnceLock;

use anyhow::{bail, Context};
use mcstereo::message::Escaped;

/// stdout was closed by its reader; `main` turns this into a quiet exit 0.
#[derive(Debug)]
pub struct Closed;

impl fmt::Display for Closed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("stdout closed")
    }
}

impl std::error::Error for Closed {}

/// Writes one line to stdout, control characters escaped, and flushes it
/// (so a reader sees it at once).
pub fn line(args: fmt::Arguments) -> anyhow::Result<()> {
    ensure_open()?;
    let mut out = io::stdout().lock();
    let written = writeln!(out, "{}", Escaped(args)).and_then(|()| out.flush());
    match written {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Err(Closed.into()),
        other => other.context("cannot write the results to stdout"),
    }
}

/// Refuses a stdout closed from the start, before a command spends its time
/// on results that could not be written.
pub fn ensure_open() -> anyhow::Result<()> {
    static CLOSED_AT_START: OnceLock<bool> = OnceLock::new();
    if *CLOSED_AT_START.get_or_init(|| closed_at_start(1)) {
        bail!("stdout is closed: the results cannot be written");
    }
    Ok(())
}

/// Whether standard stream `fd` (1 or 2) was closed when the program started.
/// Rust's runtime opens /dev/null read-write in place of a closed 0, 1 or 2
/// before `main` (so no file opened later takes the number), and writes to
/// it succeed unseen; a shell's `>/dev/null` opens it write-only, so a
/// read-write /dev/null on 1 or 2 is the runtime's. Linux only (`/proc`).
pub fn closed_at_start(fd: u32) -> bool {
    let is_null = std::fs::read_link(format!("/proc/self/fd/{fd}"))
        .is_ok_and(|target| target == std::path::Path::new("/dev/null"));
    let flags = std::fs::read_to_string(format!("/proc/self/fdinfo/{fd}"))
        .ok()
        .and_then(|info| {
            let flags = info.lines().find_map(|l| l.strip_prefix("flags:"))?;
            u32::from_str_radix(flags.trim(), 8).ok()
        });
    const ACCESS_MODE: u32 = 0o3;
    const READ_WRITE: u32 = 0o2;
    is_null && flags.is_some_and(|f| f & ACCESS_MODE == READ_WRITE)
}

/// `println!` through [`line`]: `outln!("{x}")?`.
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::stdout::line(format_args!($($arg)*))
    };
}
pub(crate) use outln;
