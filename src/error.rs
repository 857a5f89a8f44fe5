//! The crate's error type: every failure names the file or argument it
//! concerns, and has a [`ErrorKind`] that callers match on.
//!
//! Each message is whole in its `Display` (an I/O error shows the path and the
//! reason), and no variant repeats it through `source()`, so a printed chain
//! says each thing once. `Io` keeps the `std::io::Error` in a field for callers
//! that match on its kind ([`Error::io_error`]). Paths and messages (which quote
//! names and values read from files) are shown with their control characters
//! escaped ([`Escaped`]), so a message cannot rewrite the terminal it is shown on.
//! No message names a command-line flag: the `mcstereo` binary adds its own
//! advice from the kind.

use std::path::{Path, PathBuf};

use crate::message::Escaped;

/// What went wrong, in the few classes a caller acts on differently.
///
/// ```
/// use mcstereo::{Error, ErrorKind};
/// let e = Error::input("the iteration count must be at least 1, got 0");
/// assert_eq!(e.kind(), ErrorKind::Parameter);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// A file or folder could not be read or written: missing, unreadable,
    /// a full disk. [`Error::io_error`] gives the `std::io::Error`, and
    /// [`Error::path`] the path.
    Io,
    /// An image or data file (npy, pfm, disparity png, dataset layout,
    /// calibration) is malformed, or holds what is not read.
    Decoding,
    /// A checkpoint or its config.json does not describe a model this crate
    /// can run, or its weights do not fit the model.
    Weights,
    /// An argument or input value is out of range or inconsistent with
    /// another: an iteration count of 0, images of two sizes, a thread count
    /// over the cap.
    Parameter,
    /// A pair too large for the memory this process may take, or for the
    /// caller's cap on the pixels.
    Limits,
    /// A tensor operation failed on the device.
    Tensor,
    /// The caller's progress callback stopped the run.
    Cancelled,
    /// An internal invariant does not hold: a bug in mcstereo, whatever the input.
    Bug,
}

/// Everything that can go wrong in `mcstereo`, from reading files to running
/// the model. Match on [`Error::kind`]; the variants may grow.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{}: {error}", Escaped(path.display()))]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// An input image is unreadable or unusable.
    #[error("image {}: {}", Escaped(path.display()), Escaped(message))]
    Image { path: PathBuf, message: String },
    /// A checkpoint does not hold what the model needs.
    #[error("weights {}: {}", Escaped(path.display()), Escaped(message))]
    Weights { path: PathBuf, message: String },
    /// A config.json is invalid or disagrees with the weights.
    #[error("config {}: {}", Escaped(path.display()), Escaped(message))]
    Config { path: PathBuf, message: String },
    /// A data file (npy, pfm, png disparity, dataset layout) is malformed.
    #[error("{}: {}", Escaped(path.display()), Escaped(message))]
    Format { path: PathBuf, message: String },
    /// An argument or input value is out of range.
    #[error("{}", Escaped(.0))]
    Input(String),
    /// A pair too large for the memory this process may take, or for the
    /// caller's cap on the pixels; the message gives the estimate and the
    /// limit that binds.
    #[error("{0}")]
    Memory(String),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// The progress callback returned this error, which stopped the run; it
    /// is kept whole for the caller to take back ([`Error::into_cancel_reason`]).
    #[error("stopped: {0}")]
    Cancelled(Box<dyn std::error::Error + Send + Sync>),
    /// An internal invariant does not hold.
    #[error("a bug in mcstereo: {0} (please report it)")]
    Bug(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn io(path: impl AsRef<Path>, error: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            error,
        }
    }
    pub fn image(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Image {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
    pub fn weights(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Weights {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
    pub fn config(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Config {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
    pub fn format(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
    pub fn input(message: impl Into<String>) -> Self {
        Error::Input(message.into())
    }
    /// A run stopped by its progress callback, for `reason`.
    pub fn cancelled(reason: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        Error::Cancelled(reason.into())
    }
    /// An internal invariant that does not hold; `what` says which.
    pub fn bug(what: impl Into<String>) -> Self {
        Error::Bug(what.into())
    }

    /// The class of this error, for callers that act on it.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Io { .. } => ErrorKind::Io,
            Error::Image { .. } | Error::Format { .. } => ErrorKind::Decoding,
            Error::Weights { .. } | Error::Config { .. } => ErrorKind::Weights,
            Error::Input(_) => ErrorKind::Parameter,
            Error::Memory(_) => ErrorKind::Limits,
            Error::Candle(_) => ErrorKind::Tensor,
            Error::Cancelled(_) => ErrorKind::Cancelled,
            Error::Bug(_) => ErrorKind::Bug,
        }
    }

    /// The file or folder the error concerns, where there is one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Error::Io { path, .. }
            | Error::Image { path, .. }
            | Error::Weights { path, .. }
            | Error::Config { path, .. }
            | Error::Format { path, .. } => Some(path),
            _ => None,
        }
    }

    /// The operating system's error of an [`ErrorKind::Io`] error.
    pub fn io_error(&self) -> Option<&std::io::Error> {
        match self {
            Error::Io { error, .. } => Some(error),
            _ => None,
        }
    }

    /// The error a progress callback stopped the run with, given back whole;
    /// any other error is returned as it is.
    pub fn into_cancel_reason(self) -> Result<Box<dyn std::error::Error + Send + Sync>, Self> {
        match self {
            Error::Cancelled(reason) => Ok(reason),
            e => Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A name read from a file, quoted in a message, is escaped too.
    #[test]
    fn paths_and_messages_are_shown_with_control_characters_escaped() {
        let e = Error::format("dir/a\x1b[2J.txt", "key 'b\nc' is given twice");
        assert_eq!(
            e.to_string(),
            "dir/a\\033[2J.txt: key 'b\\nc' is given twice"
        );
        let e = Error::input("left x\ry");
        assert_eq!(e.to_string(), "left x\\ry");
    }
}
