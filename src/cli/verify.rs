//! `mcstereo verify --dumps DIR --weights W`.

use std::path::PathBuf;
use std::process::ExitCode;

use super::stdout::outln;
use anyhow::Result;
use mcstereo::verify::{dumped_iterations, end_to_end, verify, Dump, STAGE_TOLERANCE};

use super::ModelArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A dump folder written by convert/dump_reference.py (or shared/parity/case-a).
    #[arg(long)]
    dumps: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
}

/// Prints one row per stage and the free-running comparison; exits 1 when any
/// of them fails the rules of `mcstereo::verify`.
pub fn run(args: Args) -> Result<ExitCode> {
    args.model.check()?;
    let dump = Dump::open(&args.dumps)?;
    let model = args.model.load()?;
    let rows = verify(&model, &dump)?;
    outln!("{:<24} {:>12} {:>12}", "stage", "rel L2", "max abs")?;
    let mut failed = 0;
    for r in &rows {
        let flag = match (r.passes(), r.exact) {
            (true, _) => String::new(),
            (false, true) => "  <-- picks differ".into(),
            (false, false) => format!("  <-- above {STAGE_TOLERANCE:.0e}"),
        };
        failed += usize::from(!r.passes());
        outln!(
            "{:<24} {:>12.3e} {:>12.3e}{flag}",
            r.stage,
            r.rel_l2,
            r.max_abs
        )?;
    }
    let iters = dumped_iterations(&dump);
    if iters > 0 {
        let e2e = end_to_end(&model, &dump, iters)?;
        let differing = e2e.hypotheses_differing.iter().filter(|&&n| n > 0).count();
        outln!(
            "end to end ({iters} iterations): max diff {:.3e} px, median {:.3e} px, {:.3}% within 0.01 px, {differing} iterations with other hypotheses{}",
            e2e.max_abs,
            e2e.median_abs,
            e2e.within_0_01 * 100.0,
            if e2e.passes() { "" } else { "  <-- fails" }
        )?;
        failed += usize::from(!e2e.passes());
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
