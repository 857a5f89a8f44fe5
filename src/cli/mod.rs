//! Subcommands of the `mcstereo` binary.

mod bag;
mod bag_read;
mod bench;
mod convert;
mod eval;
mod extras;
mod fault;
mod frames;
mod infer;
mod leftovers;
pub mod malloc;
mod memory;
pub mod notes;
mod output;
mod pair_outputs;
mod pairs;
mod plan;
mod rectify;
mod report;
mod rig;
mod shard;
mod stage;
pub mod stderr;
mod stdout;
mod target;
mod verify;

pub use stage::exit_cleanly_on_signals;
pub use stdout::Closed as StdoutClosed;

use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use mcstereo::{ErrorKind, MCStereo, Precision};

/// Where the released checkpoints are, for error messages.
pub const WHERE_TO_GET_WEIGHTS: &str = "download a released MC-Stereo checkpoint (sceneflow.pth, kitti.pth or eth3d.pth) \
     from the links in github.com/MiaoJieF/MC-Stereo's README (see weights/README.md), then pass --weights FILE.pth";

/// A failed load with the command line's advice: where to get weights when
/// the file is not there, and [`with_nonfinite_advice`].
pub fn with_weights_advice(e: mcstereo::Error) -> anyhow::Error {
    match e.io_error().map(std::io::Error::kind) {
        Some(std::io::ErrorKind::NotFound) => anyhow::anyhow!("{e}; {WHERE_TO_GET_WEIGHTS}"),
        _ => with_nonfinite_advice(e),
    }
}

/// Weights refused for holding NaN or inf, with the flag that loads them.
pub fn with_nonfinite_advice(e: mcstereo::Error) -> anyhow::Error {
    match e.kind() == ErrorKind::Weights && e.to_string().contains("non-finite weights") {
        true => anyhow::anyhow!("{e}; pass --allow-nonfinite to load them anyway"),
        false => e.into(),
    }
}

/// MC-Stereo stereo matching (multi-peak lookup, cascade search range) on the CPU.
#[derive(Debug, Parser)]
#[command(name = "mcstereo", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Disparity maps for one stereo pair or many.
    Infer(Box<infer::Args>),
    /// Rectify raw stereo pairs with their rig's calibration, as OpenCV does.
    Rectify(Box<rectify::Args>),
    /// Convert a released .pth checkpoint to OUT_DIR/model.safetensors + config.json.
    Convert(convert::Args),
    /// Metrics (EPE, bad-N, D1) on Middlebury, KITTI 2015 or ETH3D.
    Eval(eval::Args),
    /// Forward-pass timing after a warm-up.
    Bench(bench::Args),
    /// Stage-by-stage relative errors against a dump of the original model.
    Verify(verify::Args),
}

pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Infer(a) => infer::run(*a),
        Command::Rectify(a) => rectify::run(*a),
        Command::Convert(a) => convert::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Verify(a) => verify::run(a),
    }
}

/// Options every model-running command shares.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// Checkpoint: a released .pth, a .safetensors, a folder from `mcstereo convert`,
    /// or a hub id (with the `hub` feature).
    #[arg(long, value_name = "FILE|DIR")]
    pub weights: Option<String>,
    /// Refinement iterations (the released models were evaluated with 32).
    #[arg(long, default_value_t = 32, value_parser = parse_iters)]
    pub iters: usize,
    /// Worker threads, 1 to 16 per logical CPU (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Feature precision: f64 (matches the original), f32 (faster), mixed
    /// (f32 features, f64 volume) or split:LAYER,... (the fnet layers named in
    /// f64, see docs/parity.md) [default: the checkpoint config's, split:conv1 for a .pth].
    #[arg(long, value_name = "f64|f32|mixed|split:LAYER,...")]
    pub precision: Option<Precision>,
    /// Where the model runs: cpu, or cuda / cuda:N with the `cuda` feature.
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    pub device: DeviceArg,
    #[command(flatten)]
    pub finite: FiniteArg,
}

/// `--allow-nonfinite`, on every command that loads weights.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct FiniteArg {
    /// Accept weights that hold NaN or infinite values instead of refusing
    /// them (they give wrong disparities without an error).
    #[arg(long)]
    pub allow_nonfinite: bool,
}

/// A `--device` value, opened when the model loads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceArg {
    Cpu,
    Cuda(usize),
}

impl DeviceArg {
    /// Opens the device; a CUDA device needs a build with `--features cuda`.
    pub fn open(self) -> Result<mcstereo::candle::Device> {
        match self {
            DeviceArg::Cpu => Ok(mcstereo::candle::Device::Cpu),
            DeviceArg::Cuda(_) if !cfg!(feature = "cuda") => {
                bail!("--device cuda: this mcstereo was built without CUDA (build it with `--features cuda`)")
            }
            DeviceArg::Cuda(n) => mcstereo::candle::Device::new_cuda(n)
                .with_context(|| format!("--device cuda:{n}: cannot open the GPU")),
        }
    }
}

fn parse_device(s: &str) -> Result<DeviceArg, String> {
    let bad = || format!("'{s}' is not a device: use cpu, cuda or cuda:N");
    match s.split_once(':') {
        None if s == "cpu" => Ok(DeviceArg::Cpu),
        None if s == "cuda" => Ok(DeviceArg::Cuda(0)),
        Some(("cuda", n)) => n.parse().map(DeviceArg::Cuda).map_err(|_| bad()),
        _ => Err(bad()),
    }
}

/// `--iters`: a whole number the library takes ([`mcstereo::check_iters`]).
fn parse_iters(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("'{s}' is not a whole number"))?;
    mcstereo::check_iters(n).map_err(|e| e.to_string())?;
    Ok(n)
}

/// A count that must be at least 1 (`--max-pixels`).
fn parse_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("'{s}' is not a whole number >= 1")),
    }
}

impl ModelArgs {
    /// Refuses a bad `--threads` before anything is read or started.
    pub fn check(&self) -> Result<()> {
        check_threads(self.threads)
    }

    /// Loads the model on `--threads` threads, saying where to get weights if none are given.
    pub fn load(&self) -> Result<MCStereo> {
        let weights = self
            .weights
            .as_deref()
            .with_context(|| format!("no checkpoint given: {WHERE_TO_GET_WEIGHTS}"))?;
        self.check()?;
        let device = self.device.open()?;
        builder(self.threads, self.precision)
            .allow_nonfinite(self.finite.allow_nonfinite)
            .device(&device)
            .load(weights)
            .map_err(with_weights_advice)
    }
}

/// A builder with `--threads` and `--precision` when given.
pub fn builder(threads: Option<usize>, precision: Option<Precision>) -> mcstereo::Builder {
    let builder = MCStereo::builder();
    let builder = match threads {
        Some(n) => builder.threads(n),
        None => builder,
    };
    match precision {
        Some(p) => builder.precision(p),
        None => builder,
    }
}

/// Refuses `--threads` 0 or over the cap ([`mcstereo::max_threads`]).
pub fn check_threads(threads: Option<usize>) -> Result<()> {
    match threads {
        Some(n) => mcstereo::check_threads(n).context("--threads"),
        None => Ok(()),
    }
}
