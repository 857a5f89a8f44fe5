//! `mcstereo convert IN.pth OUT_DIR`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use mcstereo::Config;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The checkpoint to convert (.pth or .safetensors).
    input: PathBuf,
    /// Folder to write model.safetensors and config.json into (created if needed).
    out_dir: PathBuf,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let s = mcstereo::checkpoint::convert::convert(&args.input, &args.out_dir, &Config::default())?;
    println!("wrote {} and {}", s.weights.display(), s.config.display());
    println!("tensors:    {}", s.tensors);
    println!("parameters: {}", s.parameters);
    println!("bytes:      {}", s.bytes);
    println!("sha256:     {}", s.sha256);
    Ok(ExitCode::SUCCESS)
}
