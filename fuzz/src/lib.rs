//! The fuzz targets' bodies (`readers`, `cli_files`) and what they share
//! (`support`); each binary in `fuzz_targets/` hands its input to one of them.

#![deny(unsafe_code)]

pub mod support;

pub mod readers;

pub mod cli_files;

/// `outln!` and `errln!` name their modules as `$crate::cli::stdout` and
/// `$crate::cli::stderr`, as in the binary.
mod cli {
    pub(crate) use super::cli_files::{stderr, stdout};
}
