//! The binary's `log` sink: the library reports what it worked around (a nested
//! state dict, say) through the `log` facade, and the binary shows each as a
//! `note:` line on stderr.

use log::{Level, LevelFilter, Log, Metadata, Record};

struct StderrNotes;

impl Log for StderrNotes {
    fn enabled(&self, metadata: &Metadata) -> bool {
        metadata.level() <= Level::Warn
    }

    fn log(&self, record: &Record) {
        if self.enabled(record.metadata()) {
            // `log` gives no way to return the failure; stderr::lost() keeps
            // it for main's exit code.
            let _ = super::stderr::line(format_args!("note: {}", record.args()));
        }
    }

    fn flush(&self) {}
}

static NOTES: StderrNotes = StderrNotes;

/// Routes the library's warnings to stderr. Called once, before any work.
pub fn install() {
    // Fails only if a logger is already set, which then keeps the notes.
    if log::set_logger(&NOTES).is_ok() {
        log::set_max_level(LevelFilter::Warn);
    }
}
