//! `mcstereo verify --dumps DIR --weights W`.

use std::path::PathBuf;
use std::process::ExitCode;

use super::stdout::outln;
use anyhow::Result;
use mcstereo::verify::{dumped_iterations, end_to_end, verify, Dump};

use super::ModelArgs;

/// Relative L2 error a stage may show and still be float32 noise.
const STAGE_TOLERANCE: f64 = 1e-4;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A dump folder written by convert/dump_reference.py (or shared/parity/case-a).
    #[arg(long)]
    dumps: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let dump = Dump::open(&args.dumps)?;
    let model = args.model.load()?;
    let rows = verify(&model, &dump)?;
    outln!("{:<24} {:>12} {:>12}", "stage", "rel L2", "max abs")?;
    let mut failed = 0;
    for r in &rows {
        let flag = if r.rel_l2 > STAGE_TOLERANCE {
            "  <-- above 1e-4"
        } else {
            ""
        };
        failed += usize::from(!flag.is_empty());
        outln!(
            "{:<24} {:>12.3e} {:>12.3e}{flag}",
            r.stage,
            r.rel_l2,
            r.max_abs
        )?;
    }
    let iters = dumped_iterations(&dump);
    if iters > 0 {
        let (within, max) = end_to_end(&model, &dump, iters, 0.01)?;
        outln!("end to end ({iters} iterations): {:.3}% of pixels within 0.01 px, max diff {max:.3e} px", within * 100.0)?;
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
