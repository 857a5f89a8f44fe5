//! The crate's error type: every failure names the file or argument it concerns.
//!
//! Each message is whole in its `Display` (an I/O error shows the path and the
//! reason), and no variant repeats it through `source()`, so a printed chain
//! says each thing once. `Io` keeps the `std::io::Error` in a field for callers
//! that match on its kind. Paths and messages (which quote names and values
//! read from files) are shown with their control characters escaped
//! ([`Escaped`]), so a message cannot rewrite the terminal it is shown on.

use std::path::{Path, PathBuf};

use crate::message::Escaped;

/// Everything that can go wrong in `mcstereo`, from reading files to running the model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{}: {error}", Escaped(path.display()))]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// An input image is missing, unreadable or unusable.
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
        let e = Error::input("--left x\ry");
        assert_eq!(e.to_string(), "--left x\\ry");
    }
}
