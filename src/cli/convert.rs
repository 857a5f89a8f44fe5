//! `mcstereo convert IN.pth OUT_DIR`: the architecture is read off the
//! checkpoint (ConvNeXt or ResNet, 1 to 3 GRU levels, hidden widths) and
//! written into config.json.

use std::path::PathBuf;
use std::process::ExitCode;

use super::stdout::outln;
use anyhow::Result;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The checkpoint to convert (.pth or .safetensors).
    input: PathBuf,
    /// Folder to write model.safetensors and config.json into (created if
    /// needed, in an existing folder); both files appear or neither does.
    out_dir: PathBuf,
    #[command(flatten)]
    finite: super::FiniteArg,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let s = mcstereo::checkpoint::convert::convert_with(
        &args.input,
        &args.out_dir,
        None,
        args.finite.allow_nonfinite,
    )
    .map_err(super::with_nonfinite_advice)?;
    outln!("wrote {} and {}", s.weights.display(), s.config.display())?;
    outln!("tensors:    {}", s.tensors)?;
    outln!("parameters: {}", s.parameters)?;
    outln!("bytes:      {}", s.bytes)?;
    outln!("sha256:     {}", s.sha256)?;
    Ok(ExitCode::SUCCESS)
}
