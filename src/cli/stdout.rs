//! Printing results to stdout when stdout may be closed early
//! (`mcstereo eval ... | head -1`): a closed pipe is the reader saying it has
//! seen enough, so the program stops quietly with exit code 0 instead of
//! panicking as `println!` does.

use std::fmt;
use std::io::{self, Write};

/// stdout was closed by its reader; `main` turns this into a quiet exit 0.
#[derive(Debug)]
pub struct Closed;

impl fmt::Display for Closed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("stdout closed")
    }
}

impl std::error::Error for Closed {}

/// Writes one line to stdout and flushes it (so a reader sees it at once).
pub fn line(args: fmt::Arguments) -> anyhow::Result<()> {
    let mut out = io::stdout().lock();
    let written = out
        .write_fmt(args)
        .and_then(|()| out.write_all(b"\n"))
        .and_then(|()| out.flush());
    match written {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Err(Closed.into()),
        other => Ok(other?),
    }
}

/// `println!` through [`line`]: `outln!("{x}")?`.
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::stdout::line(format_args!($($arg)*))
    };
}
pub(crate) use outln;
