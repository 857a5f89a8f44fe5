//! The `mcstereo` command line: inference, conversion, evaluation, benchmarks
//! and stage-by-stage verification against dumps of the original model.

// Only the malloc settings (cli/malloc.rs) are allowed unsafe code.
#![deny(unsafe_code)]

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    cli::malloc::tune();
    cli::notes::install();
    if let Err(e) = cli::exit_cleanly_on_signals() {
        return fail(e);
    }
    // A usage error prints clap's whole message (what is wrong, the usage,
    // its tips) and exits with 2; only our own errors are cut to one line.
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        Err(e) => return usage_error(e),
    };
    match cli::run(args) {
        // A message lost on the way is a failure, even in a run that went well.
        Ok(_) if cli::stderr::lost() => ExitCode::FAILURE,
        Ok(code) => code,
        // The reader of stdout has seen enough (`mcstereo eval ... | head -1`).
        Err(e) if e.is::<cli::StdoutClosed>() => ExitCode::SUCCESS,
        Err(e) => fail(e),
    }
}

/// clap's message and exit code, the message through [`cli::stderr`] so that
/// the control characters of what was typed are escaped (without clap's
/// colours, which are control characters too). Help and version are clap's own.
fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
        e.exit();
    }
    for line in e.render().to_string().lines() {
        if cli::stderr::line(format_args!("{line}")).is_err() {
            break;
        }
    }
    ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(2))
}

/// Exit 1 after one line: the error and its causes, no backtrace.
fn fail(e: anyhow::Error) -> ExitCode {
    if !e.is::<cli::stderr::Lost>() {
        let causes: Vec<String> = e.chain().map(|c| c.to_string()).collect();
        // Where stderr fails too, the exit code is all that is left to say it.
        let _ = cli::stderr::line(format_args!("error: {}", causes.join(": ")));
    }
    ExitCode::FAILURE
}
