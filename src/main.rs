//! The `mcstereo` command line: inference, conversion, evaluation, benchmarks
//! and stage-by-stage verification against dumps of the original model.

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
    let args = cli::Cli::parse();
    match cli::run(args) {
        // A message lost on the way is a failure, even in a run that went well.
        Ok(_) if cli::stderr::lost() => ExitCode::FAILURE,
        Ok(code) => code,
        // The reader of stdout has seen enough (`mcstereo eval ... | head -1`).
        Err(e) if e.is::<cli::StdoutClosed>() => ExitCode::SUCCESS,
        Err(e) => fail(e),
    }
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
