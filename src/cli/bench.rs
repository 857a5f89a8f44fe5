//! `mcstereo bench`: forward-pass timing after a warm-up.

use std::process::ExitCode;
use std::time::Instant;

use super::stdout::outln;
use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use mcstereo::{Config, MCStereo, Precision};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Checkpoint to time (any source `infer` takes).
    #[arg(long, conflicts_with = "random_weights")]
    weights: Option<String>,
    /// Time random weights of the released shapes instead of a checkpoint.
    #[arg(long)]
    random_weights: bool,
    #[arg(long, default_value_t = 128)]
    height: usize,
    #[arg(long, default_value_t = 256)]
    width: usize,
    #[arg(long, default_value_t = 32)]
    iters: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Feature precision, f64 (default) or f32.
    #[arg(long, value_name = "f32|f64")]
    precision: Option<Precision>,
    /// Timed runs after one warm-up run.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print one JSON line instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<ExitCode> {
    if args.repeats == 0 || args.iters == 0 || args.height == 0 || args.width == 0 {
        bail!("--repeats, --iters, --height and --width must be at least 1");
    }
    let device = Device::Cpu;
    let model = match (&args.weights, args.random_weights) {
        (Some(w), false) => MCStereo::from_pretrained_with(w, &device, args.precision)?,
        (None, true) => {
            let cfg = Config {
                feature_precision: args.precision.unwrap_or_default(),
                ..Config::default()
            };
            MCStereo::new(&cfg, mcstereo::checkpoint::weights::random(&device))?
        }
        _ => bail!("give --weights FILE or --random-weights"),
    };
    let model = super::with_threads(model, args.threads)?;
    let image = |seed: f64| -> Result<Tensor> {
        let t = Tensor::rand(0f32, 255f32, (1, 3, args.height, args.width), &device)?;
        Ok((t + seed)?.clamp(0f32, 255f32)?)
    };
    let (left, right) = (image(0.0)?, image(3.0)?);
    model.disparity(&left, &right, args.iters)?;
    let mut times = Vec::with_capacity(args.repeats);
    for _ in 0..args.repeats {
        let start = Instant::now();
        model.disparity(&left, &right, args.iters)?;
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let (min, max) = (times[0], times[times.len() - 1]);
    let rss = peak_rss_bytes();
    let threads = model.threads();
    let isa = mcstereo::kernels::isa::current().name();
    let matmul_isa = mcstereo::kernels::isa::matmul_isa().name();
    if args.json {
        outln!(
            "{}",
            serde_json::json!({
                "height": args.height, "width": args.width, "iters": args.iters,
                "threads": threads, "repeats": args.repeats, "isa": isa, "matmul_isa": matmul_isa,
                "precision": model.config.feature_precision,
                "median_s": median, "min_s": min, "max_s": max, "peak_rss_bytes": rss,
            })
        )?;
    } else {
        outln!(
            "{}x{}, {} iterations, {threads} threads, {} runs, {isa} kernels, {matmul_isa} matmuls",
            args.height,
            args.width,
            args.iters,
            args.repeats
        )?;
        outln!("median {median:.3} s, min {min:.3} s, max {max:.3} s")?;
        if let Some(rss) = rss {
            outln!("peak RSS {:.1} MiB", rss as f64 / (1 << 20) as f64)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// VmHWM from /proc/self/status (Linux).
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
}
