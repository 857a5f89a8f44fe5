//! Messages to stderr that cannot panic: `eprintln!` panics when stderr
//! fails (`2>/dev/full`). A failed message is an error, and is remembered, so
//! that the run ends with exit 1 even where the failure could not be returned
//! (the library's notes).

use std::fmt;
use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

use mcstereo::message::Escaped;

/// stderr could not take a message; `main` exits 1 without trying again.
#[derive(Debug)]
pub struct Lost;

impl fmt::Display for Lost {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("cannot write to stderr")
    }
}

impl std::error::Error for Lost {}

static LOST: AtomicBool = AtomicBool::new(false);

/// Whether any message was lost in this run.
pub fn lost() -> bool {
    LOST.load(Ordering::Relaxed)
}

/// Writes one line to stderr with its control characters escaped.
pub fn line(args: fmt::Arguments) -> anyhow::Result<()> {
    static CLOSED_AT_START: OnceLock<bool> = OnceLock::new();
    let closed = *CLOSED_AT_START.get_or_init(|| super::stdout::closed_at_start(2));
    let mut err = io::stderr().lock();
    if closed || writeln!(err, "{}", Escaped(args)).is_err() {
        LOST.store(true, Ordering::Relaxed);
        return Err(Lost.into());
    }
    Ok(())
}

/// `eprintln!` through [`line`]: `errln!("{x}")?`.
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::cli::stderr::line(format_args!($($arg)*))
    };
}
pub(crate) use errln;
