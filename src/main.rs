//! The `mcstereo` command line: inference, conversion, evaluation, benchmarks
//! and stage-by-stage verification against dumps of the original model.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    cli::malloc::tune();
    cli::notes::install();
    if let Err(e) = cli::exit_cleanly_on_signals() {
        eprintln!("error: {e:#}");
        return ExitCode::FAILURE;
    }
    // A usage error prints clap's whole message (what is wrong, the usage,
    // its tips) and exits with 2; only our own errors are cut to one line.
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        // The reader of stdout has seen enough (`mcstereo eval ... | head -1`).
        Err(e) if e.is::<cli::StdoutClosed>() => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the error and its causes, no backtrace.
            let causes: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            eprintln!("error: {}", causes.join(": "));
            ExitCode::FAILURE
        }
    }
}
